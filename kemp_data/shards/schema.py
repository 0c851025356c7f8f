"""The shard schema: every column's dtype, shape and meaning, and its Arrow form. One row per sample.

Arrays are nested fixed-size lists, so the shape is part of the type every Arrow and Parquet tool sees
(`hist_xy`, (11, 2) float32, is `fixed_size_list<fixed_size_list<float, 2>, 11>`: polars `Array(Float32,
shape=(11, 2))`, DuckDB `FLOAT[2][11]`); the value fields are named `element`, as Parquet names them, so a
schema read back from Parquet is the one written. Frames: `_xy`, `_vel`, `_dir`, `_heading` columns are in the
agent frame (see kemp_data.vectorize.sample); `origin_*` are in the world frame. Units: metres, m/s, radians.
Documented for users in docs/shards.md; bump SCHEMA_VERSION on any incompatible change.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa

from kemp_data.vectorize.config import VectorizeConfig

# Version 2 (2026-12-17): nested fixed-size lists (shapes in the type), files in samples/ and tracks/, page
# checksums in Parquet files. Version 1 (flat lists, files at the top of the folder) is converted by
# `kemp-shards upgrade`.
SCHEMA_VERSION = 2
SCHEMA_NAME = "kemp-shards"

# name → (dtype, shape template, description). Shape letters: H history steps, F future steps,
# N neighbours, M map segments, P points per segment, L signalized lanes.
COLUMNS: dict[str, tuple[str, tuple[str | int, ...], str]] = {
    "scenario_id": ("str", (), "scenario id (WOMD id, AV1 sequence id, AV2 scenario id)"),
    "track_id": ("int64", (), "the target's track id in its dataset (Argoverse: index of its sorted id string)"),
    "track_index": ("int32", (), "the target's index among the scenario's tracks"),
    "object_type": ("int8", (), "ObjectType: 0 unset, 1 vehicle, 2 pedestrian, 3 cyclist, 4 other"),
    "difficulty": ("int8", (), "WOMD tracks_to_predict difficulty (0 none, 1, 2)"),
    "is_sdc": ("bool", (), "the target is the autonomous vehicle"),
    "origin_x": ("float64", (), "world x of the agent frame origin (target position now), m"),
    "origin_y": ("float64", (), "world y of the agent frame origin, m"),
    "origin_heading": ("float64", (), "world heading of the agent frame +x axis (target heading now), rad"),
    "hist_xy": ("float32", ("H", 2), "target positions, steps now-H+1..now"),
    "hist_heading": ("float32", ("H",), "target heading relative to the frame, wrapped to [-pi, pi)"),
    "hist_vel": ("float32", ("H", 2), "target velocity, m/s"),
    "hist_size": ("float32", ("H", 2), "target box length, width, m"),
    "hist_valid": ("bool", ("H",), "history step observed"),
    "fut_xy": ("float32", ("F", 2), "target positions, steps now+1..now+F (the ground truth)"),
    "fut_heading": ("float32", ("F",), "future heading relative to the frame"),
    "fut_vel": ("float32", ("F", 2), "future velocity"),
    "fut_valid": ("bool", ("F",), "future step observed (all False on a test split)"),
    "nbr_track_id": ("int64", ("N",), "neighbour track ids, nearest first; -1 is padding"),
    "nbr_type": ("int8", ("N",), "neighbour ObjectType"),
    "nbr_xy": ("float32", ("N", "H", 2), "neighbour positions over the history"),
    "nbr_heading": ("float32", ("N", "H"), "neighbour headings"),
    "nbr_vel": ("float32", ("N", "H", 2), "neighbour velocities"),
    "nbr_size": ("float32", ("N", "H", 2), "neighbour box length, width"),
    "nbr_valid": ("bool", ("N", "H"), "neighbour step observed (False for padding)"),
    "map_xy": ("float32", ("M", "P", 2), "map segment points, nearest segment to the query point first"),
    "map_dir": ("float32", ("M", "P", 2), "unit direction from the previous point of the polyline"),
    "map_valid": ("bool", ("M", "P"), "point present"),
    "map_type": ("int8", ("M",), "PolylineType of the segment's feature (0 is padding)"),
    "map_feature_id": ("int64", ("M",), "the segment's map feature id; -1 is padding"),
    "tl_lane_id": ("int64", ("L",), "signalized lane ids, nearest stop point first; -1 is padding"),
    "tl_state": ("int8", ("L", "H"), "SignalState over the history (0 unknown)"),
    "tl_valid": ("bool", ("L", "H"), "signal observed at that step"),
    "tl_stop_xy": ("float32", ("L", 2), "stop point of the lane"),
}


def dims(config: VectorizeConfig) -> dict[str, int]:
    return {"H": config.num_history, "F": config.num_future, "N": config.max_neighbors,
            "M": config.max_polylines, "P": config.points_per_polyline, "L": config.max_signals}


def columns(config: VectorizeConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Column name → (numpy dtype, per-sample shape) under `config`."""
    d = dims(config)
    out = {}
    for name, (dtype, shape, _) in COLUMNS.items():
        np_dtype = np.dtype("U") if dtype == "str" else np.dtype(dtype)
        out[name] = (np_dtype, tuple(d[s] if isinstance(s, str) else s for s in shape))
    return out


_ARROW = {"int64": pa.int64(), "int32": pa.int32(), "int8": pa.int8(), "bool": pa.bool_(),
          "float32": pa.float32(), "float64": pa.float64(), "str": pa.string()}


def array_type(value_type: pa.DataType, shape: tuple[int, ...]) -> pa.DataType:
    """Nested fixed-size lists of `value_type` with `shape` (outermost first), values never null."""
    t = value_type
    for n in reversed(shape):
        t = pa.list_(pa.field("element", t, nullable=False), n)
    return t


def arrow_schema(config: VectorizeConfig) -> pa.Schema:
    fields = []
    shapes = columns(config)
    for name, (dtype, _, desc) in COLUMNS.items():
        fields.append(pa.field(name, array_type(_ARROW[dtype], shapes[name][1]), nullable=False,
                               metadata={"description": desc}))
    meta = {"kemp_schema": SCHEMA_NAME, "kemp_schema_version": str(SCHEMA_VERSION),
            "kemp_vectorize_config": json.dumps(config.to_dict(), sort_keys=True)}
    return pa.schema(fields, metadata=meta)


def shape_of(t: pa.DataType) -> tuple[tuple[int, ...], pa.DataType]:
    """(shape, value type) of an Arrow type: the list sizes of nested fixed-size lists, outermost first."""
    shape = []
    while pa.types.is_fixed_size_list(t):
        shape.append(t.list_size)
        t = t.value_type
    return tuple(shape), t
