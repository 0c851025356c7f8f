"""The worker processes that read raw ground-truth files, forked from a fork server (`kemp_data.io.pool`).

The server is a fresh interpreter (it inherits none of the caller's threads) that imports the workers' modules
once, ``preload``, so every worker forked from it starts with them and with whatever their import loaded (the
scoring workers' preload loads their numba kernels: `kemp_metrics.score.warmup`). Where the platform has no
fork server, the workers are spawned and import the preload themselves. How many workers a run uses is
`kemp_metrics.io.sources.decode_workers`. The server never starts numba's threading layer (kemp has no
numba parallel kernel: `kemp_data.jit`; a forked child of a process whose OpenMP threads ran would abort in
its first parallel loop); the threads it does have belong to libraries that handle fork themselves
(OpenBLAS's, and jemalloc's background thread once pyarrow is imported). Each worker splits no kernel over
threads (`kemp_data.jit.set_kernel_threads(1)`): the workers already fill the machine.
"""

from __future__ import annotations

import atexit
import importlib
from collections.abc import Sequence

from kemp_data.io.memory import keep_freed_memory
from kemp_data.io.pool import WorkerProcesses, start_context
from kemp_data.io.process import exit_now
from kemp_data.jit import set_kernel_threads

__all__ = ["worker_processes"]


def _exit_now() -> None:
    """A worker's last step once the pool is closed (its results are already sent): flush its output and end
    the process without the interpreter's teardown of numba, LLVM and Arrow, which the caller closing the
    pool would wait for (docs/benchmarks.md#scoring-kemp-score)."""
    exit_now(0)


def _init_worker(preload: Sequence[str]) -> None:
    set_kernel_threads(1)  # one core per worker process: the workers already fill the machine
    keep_freed_memory()  # a kemp worker process: malloc keeps its freed blocks (kemp_data.io.memory)
    for name in preload:  # already there when forked from the server; a spawned worker imports them here
        importlib.import_module(name)
    atexit.register(_exit_now)  # registered last, so it runs first at exit


def worker_processes(workers: int, preload: Sequence[str] = ()) -> WorkerProcesses:
    """Worker processes for raw files, all started at once. Making them waits for the fork server's preload
    (start it early with `kemp_data.io.pool.start_server(start_context("forkserver", preload))`, as kemp-score
    does: `kemp_metrics.score.workers`). A script that uses them needs the usual
    ``if __name__ == "__main__":`` guard."""
    return WorkerProcesses(workers, context=start_context("forkserver", preload), initializer=_init_worker,
                           initargs=(tuple(preload),), warm=True)
