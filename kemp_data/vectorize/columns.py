"""The arrays of one sample, as kemp_data.vectorize makes them: every column's dtype, shape and meaning.

The shard schema (kemp_data.shards.schema) stores exactly these columns, one row per sample, and gives them
their Arrow form; documented for users in docs/shards.md.
"""

from __future__ import annotations

import numpy as np

from kemp_data.vectorize.config import VectorizeConfig

__all__ = ["COLUMNS", "MAP_LAYOUTS", "PER_SAMPLE_MAP", "SEGMENT_COLUMNS", "columns", "dims", "sample_columns",
           "segment_columns", "stored_columns"]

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


# Where a sample's map lives (`kemp-preprocess --map-layout`): "samples", the map columns above in every sample
# (schema version 2); "table", each scenario's segments once in a map table beside the samples (maps/, one row
# per segment, world frame, SEGMENT_COLUMNS) and each sample holding `map_segment`, the rows of its scenario's
# table it uses (schema version 3). kemp's readers give the same per-sample map columns from both.
MAP_LAYOUTS = ("samples", "table")
PER_SAMPLE_MAP = ("map_xy", "map_dir", "map_valid", "map_type", "map_feature_id")
MAP_SEGMENT = ("int32", ("M",), "rows of the scenario's map table (maps/, its `segment`), nearest to the query "
                                "point first; -1 is padding")
SEGMENT_COLUMNS: dict[str, tuple[str, tuple[str | int, ...], str]] = {
    "scenario_id": ("str", (), "scenario id (as in the samples)"),
    "segment": ("int32", (), "the segment's row in its scenario's table (what the samples' map_segment holds)"),
    "feature_id": ("int64", (), "the segment's map feature id"),
    "type": ("int8", (), "PolylineType of the segment's feature"),
    "xy": ("float64", ("P", 2), "segment points, world frame, m; 0 past the segment's end"),
    "valid": ("bool", ("P",), "point present (a prefix of the row)"),
    "prev_xy": ("float64", (2,), "world x, y of the polyline's point before the segment's first (0 if none)"),
    "has_prev": ("bool", (), "the segment continues a run: its first point's direction is from prev_xy"),
}


def dims(config: VectorizeConfig) -> dict[str, int]:
    return {"H": config.num_history, "F": config.num_future, "N": config.max_neighbors,
            "M": config.max_polylines, "P": config.points_per_polyline, "L": config.max_signals}


def _resolve(spec: dict[str, tuple[str, tuple[str | int, ...], str]],
             config: VectorizeConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    d = dims(config)
    out = {}
    for name, (dtype, shape, _) in spec.items():
        np_dtype = np.dtype("U") if dtype == "str" else np.dtype(dtype)
        out[name] = (np_dtype, tuple(d[s] if isinstance(s, str) else s for s in shape))
    return out


def columns(config: VectorizeConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """Column name → (numpy dtype, per-sample shape) under `config`: a sample as kemp's readers give it."""
    return _resolve(COLUMNS, config)


def sample_columns(layout: str) -> dict[str, tuple[str, tuple[str | int, ...], str]]:
    """The samples table's columns (name → dtype, shape template, description) under a map layout: COLUMNS, or
    with the table layout `map_segment` where the per-sample map columns were."""
    if layout == "samples":
        return COLUMNS
    if layout != "table":
        raise ValueError(f"unknown map layout {layout!r} (choose from {', '.join(MAP_LAYOUTS)})")
    out: dict[str, tuple[str, tuple[str | int, ...], str]] = {}
    for name, spec in COLUMNS.items():
        if name == PER_SAMPLE_MAP[0]:
            out["map_segment"] = MAP_SEGMENT
        if name not in PER_SAMPLE_MAP:
            out[name] = spec
    return out


def stored_columns(config: VectorizeConfig, layout: str) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """`columns` of the samples table as stored under `layout`."""
    return _resolve(sample_columns(layout), config)


def segment_columns(config: VectorizeConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """The map table's columns (name → numpy dtype, per-row shape) under `config`."""
    return _resolve(SEGMENT_COLUMNS, config)
