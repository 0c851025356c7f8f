"""Moved to `kemp_metrics.io.argoverse.predictions` (this alias goes in kemp 0.4; CHANGELOG.md)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {
    "ArgoversePredictions": "kemp_metrics.io.argoverse.predictions:ArgoversePredictions",
    "predictions_from_arrays": "kemp_metrics.io.argoverse.predictions:predictions_from_arrays",
    "read_argoverse_parquet": "kemp_metrics.io.argoverse.predictions:read_argoverse_parquet",
    "read_argoverse_predictions": "kemp_metrics.io.argoverse.predictions:read_argoverse_predictions",
    "read_challenge_submission": "kemp_metrics.io.argoverse.predictions:read_challenge_submission",
    "write_argoverse_parquet": "kemp_metrics.io.argoverse.predictions:write_argoverse_parquet",
    "write_av1_h5": "kemp_metrics.io.argoverse.predictions:write_av1_h5",
    "write_challenge_submission": "kemp_metrics.io.argoverse.predictions:write_challenge_submission",
})
