"""Bridge to the official TF op (`py_metrics_ops.motion_metrics`): pooled arrays -> op tensors.

Pure numpy; the op itself runs in a separate venv (tools/official_womd/run_official.py).
"""

from __future__ import annotations

import numpy as np

from kemp_metrics.errors import PredictionError
from kemp_metrics.womd.types import GroundTruth, Predictions

__all__ = ["OP_INPUT_NAMES", "to_op_inputs"]

OP_INPUT_NAMES = (
    "prediction_trajectory",
    "prediction_score",
    "ground_truth_trajectory",
    "ground_truth_is_valid",
    "prediction_ground_truth_indices",
    "prediction_ground_truth_indices_mask",
    "object_type",
    "object_id",
    "scenario_id",
)


def to_op_inputs(gt: GroundTruth, preds: Predictions) -> dict[str, np.ndarray]:
    """The op's 9 input tensors, one batch row per scenario (so no two scenarios share an id).

    The op has no per-unit mode count, so every unit must use all K slots; predicted tracks must have
    at least one valid state (the op drops all-invalid tracks and would then mis-index them).
    """
    u, k, n, p, _ = preds.trajectories.shape
    if (preds.num_modes != k).any():
        raise PredictionError("the official op needs num_modes == K for every unit")
    counts = np.diff(gt.scenario_offsets)
    b, a = gt.num_scenarios, max(int(counts.max()) if counts.size else 1, 1)
    scen = gt.scenario_of_row(preds.track_index[:, 0]) if u else np.zeros(0, dtype=np.int64)
    per_scen = np.bincount(scen, minlength=b) if u else np.zeros(b, dtype=np.int64)
    m = max(int(per_scen.max()) if per_scen.size else 1, 1)
    s_steps = gt.states.shape[1]
    out = {
        "prediction_trajectory": np.zeros((b, m, k, n, p, 2), np.float32),
        "prediction_score": np.zeros((b, m, k), np.float32),
        "ground_truth_trajectory": np.zeros((b, a, s_steps, 7), np.float32),
        "ground_truth_is_valid": np.zeros((b, a, s_steps), bool),
        "prediction_ground_truth_indices": np.zeros((b, m, n), np.int64),
        "prediction_ground_truth_indices_mask": np.zeros((b, m, n), bool),
        "object_type": np.zeros((b, a), np.int64),
        "object_id": np.zeros((b, a), np.int64),
    }
    for s in range(b):
        lo, hi = gt.scenario_offsets[s], gt.scenario_offsets[s + 1]
        out["ground_truth_trajectory"][s, : hi - lo] = gt.states[lo:hi]
        out["ground_truth_is_valid"][s, : hi - lo] = gt.valid[lo:hi]
        out["object_type"][s, : hi - lo] = gt.object_type[lo:hi]
        out["object_id"][s, : hi - lo] = gt.object_id[lo:hi]
        # Padding tracks are all-invalid, so the op never builds them; give them distinct ids anyway.
        out["object_id"][s, hi - lo :] = -1 - np.arange(a - (hi - lo))
    if (np.abs(gt.object_id) >= 2**31).any():
        raise PredictionError("the official op stores object ids as int32")
    slot = np.zeros(b, dtype=np.int64)
    for i in range(u):
        s = int(scen[i])
        j = slot[s]
        slot[s] += 1
        rows = preds.track_index[i]
        if not gt.valid[rows].any(axis=1).all():
            raise PredictionError(f"unit {i}: the official op cannot score a track with no valid state")
        out["prediction_trajectory"][s, j] = preds.trajectories[i]
        out["prediction_score"][s, j] = preds.scores[i]
        out["prediction_ground_truth_indices"][s, j] = rows - gt.scenario_offsets[s]
        out["prediction_ground_truth_indices_mask"][s, j] = True
    names = gt.scenario_id if gt.scenario_id is not None else tuple(f"scenario-{s}" for s in range(b))
    out["scenario_id"] = np.array([f"{s}:{name}" for s, name in enumerate(names)])
    return out
