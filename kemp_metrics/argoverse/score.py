"""Moved to `kemp_metrics.score.argoverse` (this alias goes in kemp 0.4; CHANGELOG.md)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {
    "score_argoverse": "kemp_metrics.score.argoverse:score_argoverse",
    "ArgoverseScoreResult": "kemp_metrics.score.argoverse:ArgoverseScoreResult",
    "ArgoverseMissing": "kemp_metrics.score.argoverse:ArgoverseMissing",
    "format_table": "kemp_metrics.score.report:format_table",
    "write_json": "kemp_metrics.score.report:write_json",
    "write_per_agent": "kemp_metrics.score.report:write_per_agent",
})
