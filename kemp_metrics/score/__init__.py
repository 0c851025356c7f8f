"""Scoring files: predictions + ground truth → the official metrics, and their reports (what kemp-score runs).

| module | role |
|---|---|
| `womd.py` | `score_womd`, `check_predictions`: WOMD predictions or a submission against raw files or shards |
| `argoverse.py` | `score_argoverse`: AV1 / AV2 predictions against raw files or shards |
| `report.py` | the table, the JSON report and the per-agent table, the same calls for every dataset |
| `export.py` | `export_womd`: predictions → the leaderboard's .tar.gz, checked against the ground truth |
| `missing.py` | `MissingReport`: what the ground truth requires and the predictions lack |

Import from the modules (``from kemp_metrics.score.womd import score_womd``): each loads only its dataset.
"""

from kemp_data.io.moved import moved_names

# `kemp_metrics.score` was one module; its names now live in kemp_metrics.score.womd (aliases until kemp 0.4).
__getattr__ = moved_names(__name__, {
    "score_womd": "kemp_metrics.score.womd:score_womd",
    "check_predictions": "kemp_metrics.score.womd:check_predictions",
    "ScoreResult": "kemp_metrics.score.womd:ScoreResult",
    "MissingReport": "kemp_metrics.score.missing:MissingReport",
})
