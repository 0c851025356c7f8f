"""WOMD ground-truth paths → sources (shard folders and raw Scenario TFRecord files), from the file system alone.

No numba, no Arrow: kemp-score resolves its inputs with this first thing, to decide whether to start its decode
workers' fork server while it imports the rest (`kemp_metrics.score.workers`); `kemp_metrics.io.womd.ground_truth`
reads the sources.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from kemp_data.io.patterns import WOMD_PATTERNS
from kemp_metrics.io.sources import expand_sources

__all__ = ["RAW_KIND", "RAW_PATTERNS", "GroundTruthSource", "raw_files", "resolve_ground_truth"]

RAW_PATTERNS = WOMD_PATTERNS  # raw input files taken from a folder: the same as kemp-preprocess
RAW_KIND: Literal["womd-tfrecord"] = "womd-tfrecord"  # GroundTruthSource.kind of a raw file


@dataclass(frozen=True)
class GroundTruthSource:
    """One resolved input: a shard folder or a raw WOMD TFRecord file."""

    path: Path
    kind: Literal["shards", "womd-tfrecord"]


def resolve_ground_truth(paths: Sequence[str | os.PathLike[str]]) -> list[GroundTruthSource]:
    """Expand the given paths (shard folders, raw folders, raw files) into sources, in the given order."""
    return expand_sources(paths, patterns=RAW_PATTERNS, what=f"WOMD TFRecord files ({', '.join(RAW_PATTERNS)})",
                          raw_kind=RAW_KIND, make=GroundTruthSource)


def raw_files(sources: Sequence[GroundTruthSource]) -> list[Path]:
    return [s.path for s in sources if s.kind == RAW_KIND]
