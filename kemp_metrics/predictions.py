"""Moved to `kemp_metrics.io.womd.predictions` (this alias goes in kemp 0.4; CHANGELOG.md)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {
    "read_predictions": "kemp_metrics.io.womd.predictions:read_predictions",
    "read_predictions_parquet": "kemp_metrics.io.womd.predictions:read_predictions_parquet",
    "PredictionSet": "kemp_metrics.io.womd.units:PredictionSet",
    "UnitPlan": "kemp_metrics.io.womd.units:UnitPlan",
    "plan_units": "kemp_metrics.io.womd.units:plan_units",
    "group_modes": "kemp_metrics.io.womd.units:group_modes",
    "NUM_POINTS": "kemp_metrics.io.womd.units:NUM_POINTS",
    "NUM_POINTS_10HZ": "kemp_metrics.io.womd.units:NUM_POINTS_10HZ",
    "ScenarioMatch": "kemp_metrics.score.womd:ScenarioMatch",
    "match_scenario": "kemp_metrics.score.womd:match_scenario",
    "to_metric_inputs": "kemp_metrics.score.womd:to_metric_inputs",
    "listed": "kemp_metrics.errors:listed",
    "MAX_LISTED": "kemp_metrics.errors:MAX_LISTED",
})
