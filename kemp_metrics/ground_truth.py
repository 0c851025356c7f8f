"""Moved to `kemp_metrics.io.womd.ground_truth` (this alias goes in kemp 0.4; CHANGELOG.md)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {
    "GroundTruthItem": "kemp_metrics.io.womd.ground_truth:GroundTruthItem",
    "GroundTruthSource": "kemp_metrics.io.womd.ground_truth:GroundTruthSource",
    "iter_ground_truth": "kemp_metrics.io.womd.ground_truth:iter_ground_truth",
    "load_scenario_tracks": "kemp_metrics.io.womd.ground_truth:load_scenario_tracks",
    "map_ground_truth": "kemp_metrics.io.womd.ground_truth:map_ground_truth",
    "resolve_ground_truth": "kemp_metrics.io.womd.ground_truth:resolve_ground_truth",
    "GroundTruthError": "kemp_metrics.errors:GroundTruthError",
    "expand_sources": "kemp_metrics.io.sources:expand_sources",
})
