"""Argoverse 1 and Argoverse 2 motion-forecasting metrics (Argoverse spec §2, §4), numba over pooled arrays.

Pure: arrays in, numbers out; nothing here reads a file (prediction files, ground truth and the drivable
areas are `kemp_metrics.io.argoverse`; scoring a file is `kemp_metrics.score.argoverse`).

| module | role |
|---|---|
| `config.py` | `ForecastingConfig` (frozen; leaderboard values by `for_dataset("av1" / "av2")`) |
| `metrics.py` | the typed API: `Forecasts`, `GroundTruthFutures`, `compute_forecasting_metrics`, DAC, multi-world |
| `_kernels.py` | private numba kernels |
| `reference.py` | the plain-numpy oracle (AV1 `get_displacement_errors_and_miss_rate`, av2's primitives) |
"""

from kemp_data.io.moved import moved_names
from kemp_metrics.argoverse.config import (
    AV1_FUTURE_STEPS,
    AV2_FUTURE_STEPS,
    LOW_PROB_THRESHOLD_FOR_METRICS,
    Dataset,
    ForecastingConfig,
)
from kemp_metrics.argoverse.metrics import (
    DrivablePolygons,
    DrivableRaster,
    DrivableRasters,
    ForecastingMetrics,
    Forecasts,
    GroundTruthFutures,
    KMetrics,
    MultiWorldKMetrics,
    MultiWorldMetrics,
    PerAgentValues,
    PerScenarioWorldValues,
    WorldForecasts,
    compute_forecasting_metrics,
    compute_multi_world_metrics,
    trajectory_errors,
)

__all__ = [
    "AV1_FUTURE_STEPS",
    "AV2_FUTURE_STEPS",
    "LOW_PROB_THRESHOLD_FOR_METRICS",
    "Dataset",
    "DrivablePolygons",
    "DrivableRaster",
    "DrivableRasters",
    "Forecasts",
    "ForecastingConfig",
    "ForecastingMetrics",
    "GroundTruthFutures",
    "KMetrics",
    "MultiWorldKMetrics",
    "MultiWorldMetrics",
    "PerAgentValues",
    "PerScenarioWorldValues",
    "WorldForecasts",
    "compute_forecasting_metrics",
    "compute_multi_world_metrics",
    "trajectory_errors",
]

# What this package exported before the I/O and scoring moved out (aliases until kemp 0.4; CHANGELOG.md).
__getattr__ = moved_names(__name__, {
    **{name: f"kemp_metrics.io.argoverse.predictions:{name}" for name in (
        "ArgoversePredictions", "predictions_from_arrays", "read_argoverse_parquet", "read_argoverse_predictions",
        "read_challenge_submission", "write_argoverse_parquet", "write_av1_h5", "write_challenge_submission")},
    **{name: f"kemp_metrics.score.argoverse:{name}" for name in (
        "ArgoverseMissing", "ArgoverseScoreResult", "score_argoverse")},
})
