"""Moved to `kemp_metrics.io.argoverse.ground_truth` (this alias goes in kemp 0.4; CHANGELOG.md)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {
    "GroundTruthSource": "kemp_metrics.io.argoverse.ground_truth:GroundTruthSource",
    "ScoredScenario": "kemp_metrics.io.argoverse.ground_truth:ScoredScenario",
    "Task": "kemp_metrics.io.argoverse.ground_truth:Task",
    "iter_argoverse_ground_truth": "kemp_metrics.io.argoverse.ground_truth:iter_argoverse_ground_truth",
    "resolve_argoverse_ground_truth": "kemp_metrics.io.argoverse.ground_truth:resolve_argoverse_ground_truth",
    "num_future_steps": "kemp_metrics.io.argoverse.ground_truth:num_future_steps",
})
