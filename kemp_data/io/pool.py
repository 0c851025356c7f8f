"""Worker processes: the one process pool of the conversion (kemp-preprocess) and of scoring (kemp-score).

A `concurrent.futures.ProcessPoolExecutor` with what both need on top: a start method that does not inherit
the caller's threads (``forkserver`` where the platform has it, else ``spawn``: the caller may already run
numba's, Arrow's or a progress bar's threads, which ``fork`` would copy mid-flight), modules preloaded by the
fork server so each worker starts warm (`start_server` starts the server early, so that it imports them
while the caller does its own start-up), every worker started at once (``warm``: the processes start while
the caller does other work), and `terminate` to stop the workers of an aborted run without waiting for their
tasks. The fork server and the workers ignore SIGINT: Ctrl-C is the caller's, which closes the pool (leaving
its ``with`` block waits for the running tasks and drops the queued ones) or terminates it; no worker prints
a KeyboardInterrupt of its own. Each worker reports its process id when it starts, so terminating needs no
private attribute of the executor.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import multiprocessing.forkserver
import os
import queue
import signal
import threading
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any, Literal

__all__ = ["WorkerProcesses", "start_context", "start_server"]

StartMethod = Literal["forkserver", "spawn"]


def start_context(start: StartMethod = "forkserver", preload: Sequence[str] = ()) -> Any:
    """The multiprocessing context of a pool: ``forkserver`` (``spawn`` where the platform has no fork server)
    or ``spawn``; ``preload``: modules the fork server imports once, so that every worker forked from it has
    them. Create queues shared with the workers from it."""
    method = start if start in mp.get_all_start_methods() else "spawn"
    ctx = mp.get_context(method)
    if method == "forkserver" and preload:
        ctx.set_forkserver_preload(list(preload))
    return ctx


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """SIGINT ignored in this process meanwhile, so that the processes it starts ignore it (an ignored signal
    stays ignored across exec, and Python then leaves it so; a fork server's workers get its disposition). Only
    in the main thread, where Python handles signals, and where the handler is Python's to restore."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is None:
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def start_server(context: Any) -> None:
    """Start the fork server of a ``forkserver`` context now (a no-op for ``spawn``, or if it runs), without
    waiting for it: it imports its preloads meanwhile, and a pool made later forks its workers from it at once
    (making that pool waits for the server's preloads). A process has one fork server: its preloads are those
    set when it first starts (`start_context`)."""
    if context.get_start_method() == "forkserver":
        with _sigint_ignored():
            multiprocessing.forkserver.ensure_running()


def _noop() -> None:
    return None


def _start(pids: Any, initializer: Callable[..., None] | None, initargs: tuple) -> None:
    pids.put(os.getpid())
    if initializer is not None:
        initializer(*initargs)


class WorkerProcesses:
    """``workers`` processes running submitted functions (their arguments and results are pickled).

    context: from `start_context` (default: a fork server without preloads).
    initializer(*initargs): run in each worker when it starts.
    warm: start every worker now rather than at the first tasks.
    """

    def __init__(self, workers: int, *, context: Any = None, initializer: Callable[..., None] | None = None,
                 initargs: tuple = (), warm: bool = False) -> None:
        self.workers = max(1, int(workers))
        self.context = start_context() if context is None else context
        start_server(self.context)  # (if not yet running) with SIGINT ignored, which its workers inherit
        self._pids = self.context.Queue()
        self._known: set[int] = set()
        self._executor = ProcessPoolExecutor(max_workers=self.workers, mp_context=self.context,
                                             initializer=_start, initargs=(self._pids, initializer, initargs))
        if warm:
            with _sigint_ignored():  # spawned workers (no fork server) ignore it too
                for _ in range(self.workers):  # each submit starts one more process, up to max_workers
                    self._executor.submit(_noop)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future:
        return self._executor.submit(fn, *args)

    def pids(self) -> set[int]:
        """The process ids of the workers started so far."""
        with contextlib.suppress(queue.Empty, EOFError, OSError, ValueError):
            while True:
                self._known.add(self._pids.get_nowait())
        return set(self._known)

    def terminate(self) -> None:
        """SIGTERM every worker now (their running tasks are lost; the caller then closes the pool)."""
        for pid in self.pids():
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.kill(pid, signal.SIGTERM)

    def close(self, *, abort: bool = False) -> None:
        """Wait for the running tasks (or terminate them with ``abort``) and drop the queued ones."""
        if abort:
            self.terminate()
        self._executor.shutdown(wait=True, cancel_futures=True)
        self._pids.close()
        self._pids.join_thread()

    def __enter__(self) -> WorkerProcesses:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
