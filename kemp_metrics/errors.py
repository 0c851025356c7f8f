"""Errors raised by the scoring library.

Every error is a ``ValueError`` subclass with a one-line message that names the offending
object (scenario, track row, prediction unit) so a failing CLI can print it and exit non-zero.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["MAX_LISTED", "ConfigError", "GroundTruthError", "MetricsError", "PredictionError", "SubmissionError",
           "listed", "listed_rows"]

MAX_LISTED = 5  # offending rows or ids named in one message


def listed(items: Sequence, total: int | None = None, limit: int = MAX_LISTED) -> str:
    """'a, b, c' or 'a, b, c, … (12 in all)' for messages."""
    total = len(items) if total is None else total
    shown = ", ".join(str(x) for x in list(items)[:limit])
    return shown if total <= limit else f"{shown}, … ({total} in all)"


def listed_rows(rows: Sequence[int]) -> str:
    """'row 7' or 'rows 3, 9, 12' (each row once, in order) for messages naming rows of a file."""
    unique = sorted({int(r) for r in rows})
    return f"{'row' if len(unique) == 1 else 'rows'} {listed(unique)}"


class MetricsError(ValueError):
    """Base class of every scoring error."""


class ConfigError(MetricsError):
    """The metrics configuration is inconsistent (WOMD spec §1)."""


class GroundTruthError(MetricsError):
    """The pooled ground-truth arrays are malformed (shape, dtype, NaN, duplicate ids...)."""


class PredictionError(MetricsError):
    """The pooled predictions are malformed or do not match the ground truth (WOMD spec §9)."""


class SubmissionError(MetricsError):
    """A leaderboard submission cannot be written: missing or malformed metadata, bad output path."""
