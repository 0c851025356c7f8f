"""Write scenario parquets in the AV2 release's layout (spec §3.2), for tests and synthetic data.

One row per (track, timestep where the track is valid), rows in (track_id, timestep) order, the
scenario-level columns repeated on every row; column names and order as in the release. `start/end_timestamp`
are int64 nanoseconds by default (the real fixture, written by an older serializer, has float64).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kemp_data.io.atomic import atomic_path


@dataclass(frozen=True, eq=False)
class TrackRows:
    """One track's states at the timesteps where it is valid. N rows, city frame."""

    track_id: str
    object_type: str  # AV2 ObjectType value, e.g. "vehicle"
    category: int  # TrackCategory code
    timesteps: np.ndarray  # (N,) int
    position: np.ndarray  # (N, 2) float64, m
    heading: np.ndarray  # (N,) float64, rad
    velocity: np.ndarray  # (N, 2) float64, m/s


def scenario_table(scenario_id: str, tracks: Sequence[TrackRows], *, focal_track_id: str, city: str,
                   num_timestamps: int = 110, start_timestamp_ns: int = 315_986_559_459_579_008,
                   step_ns: int = 100_000_000, timestamps_as_float: bool = False, map_id: int | None = None,
                   num_observed: int = 50) -> pa.Table:
    rows = sorted(tracks, key=lambda tr: tr.track_id)
    ts = np.concatenate([np.asarray(tr.timesteps, np.int64) for tr in rows]) if rows else np.zeros(0, np.int64)
    n = len(ts)

    def cat(f) -> np.ndarray:
        return np.concatenate([np.asarray(f(tr), np.float64) for tr in rows]) if rows else np.zeros(0)

    end_ns = start_timestamp_ns + (num_timestamps - 1) * step_ns
    stamp_type = pa.float64() if timestamps_as_float else pa.int64()
    cols = {
        "observed": pa.array(ts < num_observed, pa.bool_()),
        "track_id": pa.array([tr.track_id for tr in rows for _ in tr.timesteps], pa.string()),
        "object_type": pa.array([tr.object_type for tr in rows for _ in tr.timesteps], pa.string()),
        "object_category": pa.array([int(tr.category) for tr in rows for _ in tr.timesteps], pa.int64()),
        "timestep": pa.array(ts, pa.int64()),
        "position_x": pa.array(cat(lambda tr: tr.position[:, 0]), pa.float64()),
        "position_y": pa.array(cat(lambda tr: tr.position[:, 1]), pa.float64()),
        "heading": pa.array(cat(lambda tr: tr.heading), pa.float64()),
        "velocity_x": pa.array(cat(lambda tr: tr.velocity[:, 0]), pa.float64()),
        "velocity_y": pa.array(cat(lambda tr: tr.velocity[:, 1]), pa.float64()),
        "scenario_id": pa.array([scenario_id] * n, pa.string()),
        "start_timestamp": pa.array([float(start_timestamp_ns) if timestamps_as_float else start_timestamp_ns] * n,
                                    stamp_type),
        "end_timestamp": pa.array([float(end_ns) if timestamps_as_float else end_ns] * n, stamp_type),
        "num_timestamps": pa.array([num_timestamps] * n, pa.int64()),
        "focal_track_id": pa.array([focal_track_id] * n, pa.string()),
        "city": pa.array([city] * n, pa.string()),
    }
    if map_id is not None:
        cols["map_id"] = pa.array([map_id] * n, pa.uint64())
    return pa.table(cols)


def write_scenario_parquet(path: str | os.PathLike[str], table: pa.Table) -> Path:
    """Write a scenario table atomically (temporary name, then rename)."""
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp)
    return Path(path)
