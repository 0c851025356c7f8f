"""WOMD motion metrics (minADE, minFDE, miss rate, overlap rate, mAP, soft mAP) with official parity.

Pure: arrays in, numbers out; nothing here reads a file (reading predictions and ground truth is
`kemp_metrics.io`, scoring a file is `kemp_metrics.score`). See docs/metrics.md.

| module | role |
|---|---|
| `config.py` | `MotionMetricsConfig` (frozen; the leaderboard's values by default) |
| `types.py` | the inputs (`GroundTruth`, `Predictions`, pooled arrays) and the results |
| `trajectory_type.py` | the behaviour buckets of mAP (straight, turns, U-turns, stationary) |
| `metrics.py` | evaluation per unit and its aggregation into the official breakdowns |
| `_kernels.py` | the numba kernels (private) |
| `reference.py` | the plain-numpy oracle the kernels are tested against |
| `official.py` | pooled arrays as the official TF op's input tensors (for the parity tests) |
"""

from kemp_metrics.womd.config import MotionMetricsConfig, StepConfig
from kemp_metrics.womd.metrics import (
    PrecisionRecallCurve,
    UnitEvaluation,
    aggregate_units,
    compute_motion_metrics,
    compute_per_object,
    evaluate_units,
    precision_recall_curves,
)
from kemp_metrics.womd.trajectory_type import TrajectoryType, classify_track, classify_tracks
from kemp_metrics.womd.types import (
    OBJECT_TYPE_NAMES,
    BreakdownMetrics,
    GroundTruth,
    MotionMetricsResult,
    PerObjectMetrics,
    Predictions,
    ScenarioInput,
    pool_scenarios,
)

__all__ = [
    "OBJECT_TYPE_NAMES",
    "BreakdownMetrics",
    "GroundTruth",
    "MotionMetricsConfig",
    "MotionMetricsResult",
    "PerObjectMetrics",
    "PrecisionRecallCurve",
    "Predictions",
    "ScenarioInput",
    "StepConfig",
    "TrajectoryType",
    "UnitEvaluation",
    "aggregate_units",
    "classify_track",
    "classify_tracks",
    "compute_motion_metrics",
    "compute_per_object",
    "evaluate_units",
    "pool_scenarios",
    "precision_recall_curves",
]
