"""The drivable areas the DAC needs (Argoverse spec §2.3), from the AV1 map files or from scenes' map features.

AV1 publishes one raster per city (``map_files``); AV2 has a polygon map per scenario (its map JSON, read by
`kemp_data.av2` into `kemp_data.scene.MapFeatures`). Both become the pure metric types of
`kemp_metrics.argoverse.metrics`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from kemp_data.scene import MapFeatures, MapKind
from kemp_metrics.argoverse.metrics import DrivablePolygons, DrivableRaster, DrivableRasters
from kemp_metrics.errors import GroundTruthError

__all__ = ["drivable_polygons", "read_drivable_raster", "read_drivable_rasters"]


def read_drivable_raster(map_dir: str | os.PathLike[str], city: str) -> DrivableRaster:
    """``{CITY}_{ID}_driveable_area_mat_*.npy`` and ``{CITY}_{ID}_npyimage_to_city_se2_*.npy`` from the AV1
    ``map_files`` folder (PIT 10314, MIA 10316)."""
    folder = Path(map_dir)
    found = {}
    for kind in ("driveable_area_mat", "npyimage_to_city_se2"):
        files = sorted(folder.glob(f"{city}_*_{kind}_*.npy"))
        if len(files) != 1:
            raise GroundTruthError(f"{folder}: {len(files)} files {city}_<ID>_{kind}_<date>.npy; expected one "
                                   f"(the AV1 map_files of city {city})")
        try:
            found[kind] = np.load(files[0], allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise GroundTruthError(f"{files[0]}: not a readable .npy file ({exc})") from None
    return DrivableRaster(found["driveable_area_mat"], found["npyimage_to_city_se2"])


def read_drivable_rasters(map_dir: str | os.PathLike[str], cities: Sequence[str]) -> DrivableRasters:
    """Each agent's city raster (``cities``: one per agent), each city read once."""
    names = sorted(set(cities))
    rasters = tuple(read_drivable_raster(map_dir, c) for c in names)
    return DrivableRasters(rasters, np.array([names.index(c) for c in cities], np.int64))


def drivable_polygons(maps: Sequence[MapFeatures], unit_set: np.ndarray | None = None) -> DrivablePolygons:
    """One polygon set per `MapFeatures`: its DRIVABLE_AREA features (x, y). unit_set defaults to agent i ↔ map i."""
    points, rings, sets = [], [0], [0]
    for mf in maps:
        for i in np.flatnonzero(mf.kind == int(MapKind.DRIVABLE_AREA)):
            p = mf.points[mf.point_offsets[i] : mf.point_offsets[i + 1], :2]
            if len(p) >= 2 and np.array_equal(p[0], p[-1]):
                p = p[:-1]  # a repeated closing vertex is not needed (rings are implicitly closed)
            if len(p) < 3:
                continue
            points.append(p)
            rings.append(rings[-1] + len(p))
        sets.append(len(rings) - 1)
    pts = np.concatenate(points) if points else np.zeros((0, 2))
    return DrivablePolygons(pts, np.array(rings, np.int64), np.array(sets, np.int64),
                            np.arange(len(maps)) if unit_set is None else unit_set)
