"""Moved to `kemp_metrics.io.womd.submission` (this alias goes in kemp 0.4; CHANGELOG.md)."""

from kemp_data.io.moved import moved_names

__getattr__ = moved_names(__name__, {
    "read_submission": "kemp_metrics.io.womd.submission:read_submission",
    "write_submission": "kemp_metrics.io.womd.submission:write_submission",
    "SubmissionMetadata": "kemp_metrics.io.womd.submission:SubmissionMetadata",
    "ExportResult": "kemp_metrics.io.womd.submission:ExportResult",
    "export_womd": "kemp_metrics.score.export:export_womd",
})
