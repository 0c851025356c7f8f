"""kemp-score's decode workers, decided from the ground-truth paths alone, and their fork server started early.

A scoring run with several large raw files decodes and evaluates them in worker processes forked from one fork
server (`kemp_metrics.io.workers`). The server needs ~0.7 s (an interpreter, scoring's imports, its kernels from
numba's cache) before it forks anyone; `start_early` starts it first thing, so that it gets ready while the
command imports the rest and reads the predictions. This module imports no numba and no Arrow (the
paths are resolved from the file system only, `kemp_metrics.io.womd.sources`), so starting it costs the
command a few milliseconds.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

from kemp_data.io.pool import start_context, start_server
from kemp_metrics.errors import GroundTruthError
from kemp_metrics.io.sources import decode_workers
from kemp_metrics.io.womd.sources import raw_files, resolve_ground_truth

__all__ = ["PRELOAD", "start_early", "start_server_now"]

# What the server imports: scoring's modules, and its workers' kernels loaded (kemp_metrics.score.worker_kernels).
PRELOAD = ("kemp_metrics.score.worker_kernels",)


def start_server_now() -> None:
    """Start the decode workers' fork server (no-op if this process already has one, or where the platform has
    none)."""
    start_server(start_context("forkserver", PRELOAD))


def start_early(ground_truth: Sequence[str | os.PathLike[str]], workers: int | None) -> bool:
    """Start the fork server where scoring `ground_truth` with ``workers`` (None: the default) will use decode
    workers; whether it did. Paths that do not resolve start nothing: the run itself reports them."""
    try:
        n = decode_workers(raw_files(resolve_ground_truth(ground_truth)), workers)
    except (GroundTruthError, OSError):
        return False
    if n > 1:
        start_server_now()
    return n > 1
