"""Argoverse 1 and Argoverse 2 motion-forecasting metrics (Argoverse spec §2, §4), numba over pooled arrays.

| module | role |
|---|---|
| `config.py` | `ForecastingConfig` (frozen; leaderboard values by `for_dataset("av1" / "av2")`) |
| `metrics.py` | the typed API: `Forecasts`, `GroundTruthFutures`, `compute_forecasting_metrics`, DAC, multi-world |
| `_kernels.py` | private numba kernels |
| `reference.py` | the plain-numpy oracle (AV1 `get_displacement_errors_and_miss_rate`, av2's primitives) |
| `predictions.py` | prediction files: the project's Parquet, the AV2 ChallengeSubmission, the AV1 h5 |
| `ground_truth.py` | the scored futures from raw AV1 CSVs / AV2 scenarios or from shard folders |
| `score.py` | `score_argoverse`: predictions file + ground truth → metrics (what kemp-score runs) |
"""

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
from kemp_metrics.argoverse.predictions import (
    ArgoversePredictions,
    predictions_from_arrays,
    read_argoverse_parquet,
    read_argoverse_predictions,
    read_challenge_submission,
    write_argoverse_parquet,
    write_av1_h5,
    write_challenge_submission,
)
from kemp_metrics.argoverse.score import ArgoverseMissing, ArgoverseScoreResult, score_argoverse

__all__ = [
    "AV1_FUTURE_STEPS",
    "AV2_FUTURE_STEPS",
    "ArgoverseMissing",
    "ArgoversePredictions",
    "ArgoverseScoreResult",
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
    "predictions_from_arrays",
    "read_argoverse_parquet",
    "read_argoverse_predictions",
    "read_challenge_submission",
    "score_argoverse",
    "trajectory_errors",
    "write_argoverse_parquet",
    "write_av1_h5",
    "write_challenge_submission",
]
