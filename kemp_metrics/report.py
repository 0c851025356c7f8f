"""Moved to `kemp_metrics.score.report` (this alias goes in kemp 0.4; CHANGELOG.md)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {
    "format_table": "kemp_metrics.score.report:format_table",
    "write_json": "kemp_metrics.score.report:write_json",
    "write_per_agent": "kemp_metrics.score.report:write_per_agent",
    "per_agent_table": "kemp_metrics.score.report:per_agent_table",
    "plot_pr_curves": "kemp_viz.pr_curves:plot_pr_curves",
})
