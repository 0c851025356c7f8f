"""Errors raised by the scoring library.

Every error is a ``ValueError`` subclass with a one-line message that names the offending
object (scenario, track row, prediction unit) so a failing CLI can print it and exit non-zero.
"""

from __future__ import annotations

__all__ = ["ConfigError", "GroundTruthError", "MetricsError", "PredictionError", "SubmissionError"]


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
