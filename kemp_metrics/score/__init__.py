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
