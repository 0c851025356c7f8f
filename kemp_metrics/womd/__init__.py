"""WOMD motion metrics (minADE, minFDE, miss rate, overlap rate, mAP, soft mAP) with official parity.

See docs/metrics.md. The public API lives in `metrics.py`; `reference.py` is the plain-numpy oracle.
"""

from kemp_metrics.womd.config import MotionMetricsConfig, StepConfig
from kemp_metrics.womd.metrics import (
    BreakdownMetrics,
    GroundTruth,
    MotionMetricsResult,
    PerObjectMetrics,
    PrecisionRecallCurve,
    Predictions,
    ScenarioInput,
    UnitEvaluation,
    aggregate_units,
    compute_motion_metrics,
    compute_per_object,
    evaluate_units,
    pool_scenarios,
    precision_recall_curves,
)
from kemp_metrics.womd.trajectory_type import TrajectoryType, classify_track, classify_tracks

__all__ = [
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
