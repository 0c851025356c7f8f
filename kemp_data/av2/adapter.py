"""Argoverse 2 adapter: `scenario_<id>.parquet` + `log_map_archive_<id>.json` → `Scene` (spec §3).

- Steps: `timestep` indexes `num_timestamps` steps (110; 50 history + 60 future, current index 49);
  `timestamps_s = linspace(start_timestamp, end_timestamp, num_timestamps) / 1e9` as av2's loader.
  A track's missing timesteps (sparse tracks, no row) are invalid steps.
- Tracks: the unique track_ids in lexicographic order (av2's `groupby`, "AV" last among digits); a
  track's int64 id is its index in that order, `Scene.track_names` keeps the strings. The "AV" track is
  the sdc.
- Per track, object_type and object_category come from its earliest row. Types: OBJECT_TYPE_MAP (the AV2
  string is kept in `Scene.track_source_types`); categories are AV2's codes (`TrackCategory`).
- Targets: the focal track (`focal_track_id`), or ("scored") the focal track then every SCORED_TRACK.
- position (z = 0: not in the data), heading and velocity are the parquet's columns; box sizes are 0.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import google_crc32c
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from kemp_data.av2.map_json import Av2MapError, find_map_json, read_map_json
from kemp_data.io.parquet import open_parquet
from kemp_data.scene import MapFeatures, ObjectType, Scene, SceneError, TrackCategory, Tracks

NUM_HISTORY = 50
NUM_FUTURE = 60
CURRENT_INDEX = NUM_HISTORY - 1
AV_TRACK_ID = "AV"
# AV2 ObjectType (spec §3.2) → ObjectType. Motorcyclists ride two-wheelers like cyclists; the static
# classes (static, background, construction, riderless_bicycle) are OTHER; "unknown" is UNSET.
OBJECT_TYPE_MAP = {
    "vehicle": ObjectType.VEHICLE, "bus": ObjectType.VEHICLE,
    "pedestrian": ObjectType.PEDESTRIAN,
    "cyclist": ObjectType.CYCLIST, "motorcyclist": ObjectType.CYCLIST,
    "static": ObjectType.OTHER, "background": ObjectType.OTHER, "construction": ObjectType.OTHER,
    "riderless_bicycle": ObjectType.OTHER,
    "unknown": ObjectType.UNSET,
}
TargetMode = Literal["focal", "scored"]
TARGET_MODES = ("focal", "scored")
_TRACK_COLUMNS = ("track_id", "object_type", "object_category", "timestep", "position_x", "position_y", "heading",
                  "velocity_x", "velocity_y")
_SCENARIO_COLUMNS = ("scenario_id", "start_timestamp", "end_timestamp", "num_timestamps", "focal_track_id", "city")
COLUMNS = _TRACK_COLUMNS + _SCENARIO_COLUMNS
_KIND = {"track_id": "string", "object_type": "string", "object_category": "integer", "timestep": "integer",
         "position_x": "number", "position_y": "number", "heading": "number", "velocity_x": "number",
         "velocity_y": "number", "scenario_id": "string", "start_timestamp": "number", "end_timestamp": "number",
         "num_timestamps": "integer", "focal_track_id": "string", "city": "string"}
_TYPE_NAMES = tuple(OBJECT_TYPE_MAP)
_TYPE_CODES = np.array([int(OBJECT_TYPE_MAP[t]) for t in _TYPE_NAMES], np.int8)


class Av2FormatError(ValueError):
    """A scenario parquet (or its map) is unreadable or breaks the format; the message names the file."""


def _kind_ok(kind: str, t: pa.DataType) -> bool:
    if pa.types.is_dictionary(t):
        t = t.value_type
    if kind == "string":
        return pa.types.is_string(t) or pa.types.is_large_string(t)
    if kind == "integer":
        return pa.types.is_integer(t)
    return pa.types.is_integer(t) or pa.types.is_floating(t)


def _np(col: pa.ChunkedArray, dtype: type) -> np.ndarray:
    return np.asarray(col.to_numpy(), dtype=dtype)


@dataclass(frozen=True, eq=False)
class Av2Scenario:
    """One parquet's content, validated and arranged per track and step. A tracks, T steps, city frame."""

    path: Path
    scenario_id: str
    city: str
    focal_track_id: str
    timestamps_s: np.ndarray  # (T,) float64
    track_names: tuple[str, ...]  # (A,) lexicographic
    object_types: tuple[str, ...]  # (A,) AV2 ObjectType strings
    category: np.ndarray  # (A,) int8, TrackCategory
    position: np.ndarray  # (A, T, 2) float64, 0 where invalid
    heading: np.ndarray  # (A, T) float64
    velocity: np.ndarray  # (A, T, 2) float64
    valid: np.ndarray  # (A, T) bool
    crc32c: str
    num_bytes: int


def parse_scenario_parquet(path: str | os.PathLike[str]) -> Av2Scenario:
    """Read and validate one AV2 scenario parquet. Raises Av2FormatError naming the file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise Av2FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    crc = f"{google_crc32c.value(data):08x}"
    if not data:
        raise Av2FormatError(f"{path}: empty file (not a parquet file)")
    try:
        pf = open_parquet(pa.BufferReader(data))
        schema_names = set(pf.schema_arrow.names)
        missing = [c for c in COLUMNS if c not in schema_names]
        if missing:
            raise Av2FormatError(f"{path}: missing column(s) {', '.join(missing)}")
        table = pf.read(columns=list(COLUMNS))
    except Av2FormatError:
        raise
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise Av2FormatError(f"{path}: not a readable parquet file ({' '.join(str(exc).split())})") from None
    for name in COLUMNS:
        t = table.schema.field(name).type
        if not _kind_ok(_KIND[name], t):
            raise Av2FormatError(f"{path}: column {name} is {t}, expected {_KIND[name]}")
        if table.column(name).null_count:
            raise Av2FormatError(f"{path}: column {name} has {table.column(name).null_count} null value(s)")
    n = table.num_rows
    if n == 0:
        raise Av2FormatError(f"{path}: no rows")

    scalars = {}
    for name in _SCENARIO_COLUMNS:
        u = pc.unique(table.column(name))
        if len(u) != 1:
            raise Av2FormatError(f"{path}: column {name} is not constant within the scenario ({len(u)} values)")
        scalars[name] = u[0].as_py()
    num_ts = int(scalars["num_timestamps"])
    if num_ts < NUM_HISTORY:
        raise Av2FormatError(f"{path}: num_timestamps is {num_ts}; at least {NUM_HISTORY} (the history) expected")
    start, end = float(scalars["start_timestamp"]), float(scalars["end_timestamp"])
    if not (np.isfinite(start) and np.isfinite(end) and end > start):
        raise Av2FormatError(f"{path}: start/end timestamps {start!r}, {end!r} are not increasing")

    track_col = table.column("track_id").combine_chunks()
    if pa.types.is_dictionary(track_col.type):
        track_col = track_col.cast(track_col.type.value_type)
    uniq = pc.unique(track_col)
    uniq = pc.take(uniq, pc.array_sort_indices(uniq))
    names = tuple(uniq.to_pylist())
    track_idx = pc.index_in(track_col, value_set=uniq).to_numpy().astype(np.int64)
    a = len(names)
    step = _np(table.column("timestep"), np.int64)
    bad = (step < 0) | (step >= num_ts)
    if bad.any():
        r = int(np.argmax(bad))
        raise Av2FormatError(f"{path}: track {names[track_idx[r]]} has timestep {step[r]} outside 0..{num_ts - 1}")
    key = track_idx * num_ts + step
    counts = np.bincount(key, minlength=a * num_ts)
    if counts.max() > 1:
        k = int(np.argmax(counts > 1))
        raise Av2FormatError(f"{path}: track {names[k // num_ts]} has {counts[k]} rows at timestep {k % num_ts}")

    cols = {c: _np(table.column(c), np.float64) for c in ("position_x", "position_y", "heading", "velocity_x",
                                                          "velocity_y")}
    for c, v in cols.items():
        fin = np.isfinite(v)
        if not fin.all():
            r = int(np.argmax(~fin))
            raise Av2FormatError(f"{path}: track {names[track_idx[r]]} has {c} = {v[r]} at timestep {step[r]}")

    # Per track: type and category of its earliest row.
    order = np.lexsort((step, track_idx))
    first_rows = order[np.r_[0, np.flatnonzero(np.diff(track_idx[order])) + 1]]
    type_col = table.column("object_type").combine_chunks()
    if pa.types.is_dictionary(type_col.type):
        type_col = type_col.cast(type_col.type.value_type)
    first_types = pc.take(type_col, pa.array(first_rows)).to_pylist()
    for tname, r in zip(first_types, first_rows, strict=True):
        if tname not in OBJECT_TYPE_MAP:
            raise Av2FormatError(f"{path}: track {names[track_idx[r]]} has object_type {tname!r}, not an AV2 "
                                 f"ObjectType ({', '.join(_TYPE_NAMES)})")
    cat = _np(table.column("object_category"), np.int64)[first_rows]
    bad = (cat < 0) | (cat > int(max(TrackCategory)))
    if bad.any():
        r = int(first_rows[np.argmax(bad)])
        raise Av2FormatError(f"{path}: track {names[track_idx[r]]} has object_category {cat[np.argmax(bad)]}, "
                             f"not a TrackCategory (0-3)")
    focal = str(scalars["focal_track_id"])
    if focal not in names:
        raise Av2FormatError(f"{path}: focal_track_id {focal!r} has no rows")

    position = np.zeros((a, num_ts, 2))
    position[track_idx, step, 0] = cols["position_x"]
    position[track_idx, step, 1] = cols["position_y"]
    heading = np.zeros((a, num_ts))
    heading[track_idx, step] = cols["heading"]
    velocity = np.zeros((a, num_ts, 2))
    velocity[track_idx, step, 0] = cols["velocity_x"]
    velocity[track_idx, step, 1] = cols["velocity_y"]
    return Av2Scenario(
        path=path, scenario_id=str(scalars["scenario_id"]), city=str(scalars["city"]), focal_track_id=focal,
        timestamps_s=np.linspace(start, end, num_ts) / 1e9, track_names=names, object_types=tuple(first_types),
        category=cat.astype(np.int8), position=position, heading=heading, velocity=velocity,
        valid=(counts == 1).reshape(a, num_ts), crc32c=crc, num_bytes=len(data),
    )


def select_targets(sc: Av2Scenario, targets: TargetMode) -> np.ndarray:
    """The focal track, then ("scored") every SCORED_TRACK in track order."""
    if targets not in TARGET_MODES:
        raise ValueError(f"targets must be one of {', '.join(TARGET_MODES)}, not {targets!r}")
    focal = sc.track_names.index(sc.focal_track_id)
    out = [focal]
    if targets == "scored":
        out += [int(i) for i in np.flatnonzero(sc.category == int(TrackCategory.SCORED_TRACK)) if i != focal]
    return np.array(out, np.int32)


def scene_from_scenario(sc: Av2Scenario, map_features: MapFeatures | None = None, *,
                        targets: TargetMode = "focal") -> Scene:
    a, t = sc.valid.shape
    position = np.zeros((a, t, 3))
    position[..., :2] = sc.position
    type_idx = np.array([_TYPE_NAMES.index(s) for s in sc.object_types], np.int64)
    tracks = Tracks(
        ids=np.arange(a, dtype=np.int64), object_type=_TYPE_CODES[type_idx], position=position,
        size=np.zeros((a, t, 3), np.float32), heading=sc.heading.astype(np.float32),
        velocity=sc.velocity.astype(np.float32), valid=sc.valid,
    )
    ttp = select_targets(sc, targets)
    sdc = sc.track_names.index(AV_TRACK_ID) if AV_TRACK_ID in sc.track_names else -1
    return Scene(
        dataset="av2", scenario_id=sc.scenario_id, timestamps_s=sc.timestamps_s, current_index=CURRENT_INDEX,
        tracks=tracks, tracks_to_predict=ttp, predict_difficulty=np.zeros(len(ttp), np.int8), sdc_index=sdc,
        objects_of_interest=np.zeros(0, np.int64),
        map=map_features if map_features is not None else MapFeatures.empty(),
        city=sc.city, track_names=sc.track_names, track_source_types=sc.object_types, track_category=sc.category,
    )


def read_av2_scenario(path: str | os.PathLike[str], *, targets: TargetMode = "focal",
                      map_path: str | os.PathLike[str] | None = None, spacing_m: float | None = 0.5) -> Scene:
    """A scenario parquet (or its folder) and its map JSON → Scene. Raises Av2FormatError / Av2MapError.

    The map is `map_path`, else `log_map_archive_<scenario_id>.json` next to the parquet.
    """
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob("scenario_*.parquet"))
        if len(found) != 1:
            raise Av2FormatError(f"{path}: {len(found)} scenario_*.parquet files; expected one")
        path = found[0]
    sc = parse_scenario_parquet(path)
    mpath = Path(map_path) if map_path is not None else find_map_json(path.parent, sc.scenario_id)
    mf = read_map_json(mpath, spacing_m=spacing_m)
    try:
        return scene_from_scenario(sc, mf, targets=targets)
    except SceneError as exc:
        raise Av2FormatError(f"{path}: {exc}") from None


__all__ = ["Av2FormatError", "Av2MapError", "Av2Scenario", "parse_scenario_parquet", "read_av2_scenario",
           "scene_from_scenario"]
