"""Synthetic Argoverse 1 data in the official formats: forecasting CSVs and city vector-map XMLs.

For tests and benchmarks. Sizes default to the real data's: ~900 rows and ~33 tracks per sequence (the
16 real samples: 259-1452 rows, 10-62 tracks, means 862 and 33; the release averages ~89 kB per CSV),
timestamps jittering around 0.1 s, and a grid city of ~15k lane segments (MIA has 12,574). Written
through the project's own writers (`write_sequence_csv`, `vector_map.write_vector_map`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kemp_data.av1.vector_map import CITY_IDS, LaneSegment, write_vector_map
from kemp_data.io.atomic import write_text

AV_TRACK = "00000000-0000-0000-0000-000000000000"
HEADER = "TIMESTAMP,TRACK_ID,OBJECT_TYPE,X,Y,CITY_NAME"


@dataclass(frozen=True, eq=False)
class CsvRows:
    """The rows of one forecasting CSV, in file order. R rows."""

    timestamp: np.ndarray  # (R,) float64, s
    track_id: Sequence[str]  # (R,)
    object_type: Sequence[str]  # (R,) AGENT | AV | OTHERS
    x: np.ndarray  # (R,) float64, m
    y: np.ndarray  # (R,) float64, m
    city: str


def write_sequence_csv(path: str | os.PathLike[str], rows: CsvRows) -> Path:
    """Write rows in the official column order (atomically), floats at full precision."""
    path = Path(path)
    lines = [HEADER]
    lines += [f"{t!r},{tid},{ot},{x!r},{y!r},{rows.city}" for t, tid, ot, x, y in
              zip(rows.timestamp.tolist(), rows.track_id, rows.object_type, rows.x.tolist(), rows.y.tolist(),
                  strict=True)]
    return write_text(path, "\n".join(lines) + "\n")


def track_uuid(n: int) -> str:
    return f"00000000-0000-0000-0000-{n:012d}"


def synthetic_rows(rng: np.random.Generator, *, num_tracks: int = 33, num_steps: int = 50, city: str = "MIA",
                   center: tuple[float, float] = (0.0, 0.0), shuffle_within_step: bool = True,
                   jitter_s: float = 0.015) -> CsvRows:
    """One sequence: AGENT and AV at every step, OTHERS over random sub-spans; near-constant velocities."""
    dt = 0.1 + rng.uniform(-jitter_s, jitter_s, num_steps - 1)
    times = 315_969_652.7215074 + rng.uniform(0, 1e5) + np.concatenate([[0.0], np.cumsum(dt)])
    ts, ids, types, xs, ys = [], [], [], [], []
    base = 1000 + int(rng.integers(0, 10**6))
    for k in range(num_tracks):
        if k == 0:
            tid, otype, lo, hi = AV_TRACK, "AV", 0, num_steps
        elif k == 1:
            tid, otype, lo, hi = track_uuid(base + k), "AGENT", 0, num_steps
        else:
            tid, otype = track_uuid(base + k), "OTHERS"
            lo = int(rng.integers(0, num_steps - 1))
            hi = int(rng.integers(lo + 1, num_steps + 1))
            if rng.random() < 0.3:
                lo, hi = 0, num_steps
        speed = rng.uniform(0, 15) if rng.random() < 0.7 else 0.0
        ang = rng.uniform(-np.pi, np.pi)
        p0 = np.array(center) + rng.normal(0, 30, 2)
        tt = times[lo:hi] - times[0]
        p = p0 + np.outer(tt, speed * np.array([np.cos(ang), np.sin(ang)])) + rng.normal(0, 0.05, (hi - lo, 2))
        ts.append(times[lo:hi])
        ids += [tid] * (hi - lo)
        types += [otype] * (hi - lo)
        xs.append(p[:, 0])
        ys.append(p[:, 1])
    t_all = np.concatenate(ts)
    step = np.searchsorted(times, t_all)
    within = rng.random(len(t_all)) if shuffle_within_step else np.arange(len(t_all))  # order inside a step
    order = np.lexsort((within, step))
    return CsvRows(t_all[order], [ids[i] for i in order], [types[i] for i in order],
                   np.concatenate(xs)[order], np.concatenate(ys)[order], city)


def grid_city_lanes(*, blocks: int = 30, block_m: float = 100.0, segment_m: float = 25.0,
                    points_per_lane: int = 10, origin: tuple[float, float] = (0.0, 0.0)) -> list[LaneSegment]:
    """A grid city: (blocks + 1) streets each way, one lane per direction, cut into ~segment_m segments.

    Segments of one street direction chain through predecessors/successors; opposite lanes are each
    other's left neighbours; segments crossing a street are intersections with traffic control.
    Default: 31 x 2 streets x 2 directions x 120 segments = 14,880 lanes over 3 km x 3 km.
    """
    lanes: list[LaneSegment] = []
    length = blocks * block_m
    nseg = int(round(length / segment_m))
    s = np.linspace(0.0, length, nseg + 1)
    for axis in (0, 1):
        for street in range(blocks + 1):
            off = street * block_m
            for direction in (1, -1):
                base = 10_000_000 + (axis * (blocks + 1) + street) * 2 * 10_000 + (0 if direction > 0 else 10_000)
                other = 10_000_000 + (axis * (blocks + 1) + street) * 2 * 10_000 + (10_000 if direction > 0 else 0)
                for j in range(nseg):
                    a, b = (s[j], s[j + 1]) if direction > 0 else (s[nseg - j], s[nseg - j - 1])
                    u = np.linspace(a, b, points_per_lane)
                    lateral = off - 1.9 * direction
                    pts = np.stack([u, np.full_like(u, lateral)], 1) if axis == 0 else \
                        np.stack([np.full_like(u, lateral), u], 1)
                    pts = pts + np.asarray(origin)
                    near_cross = min(abs(((a + b) / 2) % block_m), block_m - ((a + b) / 2) % block_m) < segment_m / 2
                    lanes.append(LaneSegment(
                        id=base + j, has_traffic_control=bool(near_cross), turn_direction="NONE",
                        is_intersection=bool(near_cross), l_neighbor_id=other + (nseg - 1 - j), r_neighbor_id=None,
                        predecessors=(base + j - 1,) if j > 0 else None,
                        successors=(base + j + 1,) if j < nseg - 1 else None,
                        centerline=pts,
                    ))
    return lanes


def write_city_map(folder: str | os.PathLike[str], city: str = "MIA", *, blocks: int = 30,
                   block_m: float = 100.0, segment_m: float = 25.0) -> Path:
    """Write a grid city (`grid_city_lanes`) as `pruned_argoverse_<city>_<id>_vector_map.xml` in folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    return write_vector_map(folder / f"pruned_argoverse_{city}_{CITY_IDS.get(city, 1)}_vector_map.xml",
                            grid_city_lanes(blocks=blocks, block_m=block_m, segment_m=segment_m))


def write_drivable_raster(folder: str | os.PathLike[str], drivable: np.ndarray, city: str = "MIA") -> Path:
    """Write an AV1 map_files drivable-area raster (`drivable`: (H, W), 1 where drivable, row y and column x in
    city metres) and its identity SE(2) as ``<city>_<id>_driveable_area_mat_<date>.npy`` and
    ``..._npyimage_to_city_se2_...`` in folder; returns the raster's path."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stem = f"{city}_{CITY_IDS.get(city, 1)}"
    np.save(folder / f"{stem}_npyimage_to_city_se2_2019_05_28.npy", np.eye(3))
    path = folder / f"{stem}_driveable_area_mat_2019_05_28.npy"
    np.save(path, np.asarray(drivable, dtype=np.float64))
    return path


def write_synthetic_sequences(folder: str | os.PathLike[str], count: int, *, seed: int = 0, city: str = "MIA",
                              num_tracks: int = 33, test_split: bool = False,
                              extent_m: float = 3000.0) -> list[Path]:
    """Write `count` sequences `<n>.csv` (n = 1..count) with centres spread over the grid city's extent."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    out = []
    for n in range(1, count + 1):
        center = (float(rng.uniform(100, extent_m - 100)), float(rng.uniform(100, extent_m - 100)))
        rows = synthetic_rows(rng, num_tracks=num_tracks, num_steps=20 if test_split else 50, city=city,
                              center=center)
        out.append(write_sequence_csv(folder / f"{n}.csv", rows))
    return out
