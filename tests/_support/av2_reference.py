"""Plain reference readings of AV2 files (row by row, no project code) and small scenario builders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

REAL_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"  # the real scenario in shared/data/av2


def reference_rows(parquet: Path) -> dict[tuple[str, int], dict]:
    """{(track_id, timestep): row dict} read row by row."""
    return {(r["track_id"], r["timestep"]): r for r in pq.read_table(parquet).to_pylist()}


def reference_map(path: Path) -> dict:
    return json.loads(path.read_text())


def straight_track(track_id: str, steps, *, object_type: str = "vehicle", category: int = 1,
                   x0: float = 0.0, vx: float = 5.0):
    from kemp_data.av2.writer import TrackRows

    steps = np.asarray(steps, np.int64)
    pos = np.stack([x0 + vx * 0.1 * steps, np.full(len(steps), 2.0)], axis=1)
    return TrackRows(track_id, object_type, category, steps, pos, np.zeros(len(steps)),
                     np.tile([vx, 0.0], (len(steps), 1)))
