"""Ground-truth paths → sources, and how many worker processes read the raw files: shared by WOMD and Argoverse.

A ground-truth path is a shard folder written by ``kemp-preprocess`` (it has a ``manifest.json``, or is that
file), a raw file of the dataset, or a folder of raw files (those matching the dataset's patterns). Each
dataset's reader (`kemp_metrics.io.womd.ground_truth`, `kemp_metrics.io.argoverse.ground_truth`) expands its
paths with `expand_sources` and builds its own source type. Only the file system is read here (no numba, no
Arrow), so a command can resolve its inputs first thing; the worker processes are `kemp_metrics.io.workers`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal, Protocol, TypeVar

from kemp_data.cores import usable_cores
from kemp_data.io.fs import folder_files
from kemp_metrics.errors import GroundTruthError

__all__ = ["MANIFEST", "decode_workers", "default_workers", "expand_sources"]

MANIFEST = "manifest.json"


class _Source(Protocol):
    """What `expand_sources` reads of the sources it builds."""

    @property
    def path(self) -> Path: ...


_Kind = TypeVar("_Kind", bound=str)  # a dataset's raw kind, a Literal
_SourceT = TypeVar("_SourceT", bound=_Source)


def expand_sources(paths: Sequence[str | os.PathLike[str]], *, patterns: Sequence[str], what: str, raw_kind: _Kind,
                   make: Callable[[Path, _Kind | Literal["shards"]], _SourceT]) -> list[_SourceT]:
    """Expand shard folders, raw folders and raw files into sources, in the given order (each folder's files
    sorted, duplicates dropped); `make(path, kind)` builds the dataset's source, kind "shards" or `raw_kind`."""
    if not paths:
        raise GroundTruthError("no ground-truth path given")
    sources: list[_SourceT] = []
    seen: set[Path] = set()
    for item in paths:
        p = Path(item)
        if p.is_dir():
            if (p / MANIFEST).is_file():
                found = [make(p, "shards")]
            else:
                files = folder_files(p, patterns)
                if not files:
                    raise GroundTruthError(f"{p}: neither a shard folder (no {MANIFEST}) nor a folder of {what}")
                found = [make(f, raw_kind) for f in files]
        elif p.is_file():
            found = [make(p.parent, "shards")] if p.name == MANIFEST else [make(p, raw_kind)]
        else:
            raise GroundTruthError(f"{p}: no such ground-truth file or folder")
        for src in found:
            key = src.path.resolve()
            if key not in seen:
                seen.add(key)
                sources.append(src)
    return sources


def default_workers(raw_files: Sequence[Path]) -> int:
    """Worker processes for raw files: one per usable core, up to one per file; none for small inputs."""
    if len(raw_files) < 2 or sum(p.stat().st_size for p in raw_files) < 256 * 2**20:
        return 1  # starting a process costs more than decoding a few hundred MB
    return max(1, min(usable_cores(), len(raw_files)))


def decode_workers(raw_files: Sequence[Path], workers: int | None) -> int:
    """How many worker processes read `raw_files`: ``workers`` (None: `default_workers`), at most one per file;
    1 means none (the caller reads them itself), as for a single file."""
    n = default_workers(raw_files) if workers is None else max(1, int(workers))
    return min(n, len(raw_files)) if len(raw_files) > 1 else 1
