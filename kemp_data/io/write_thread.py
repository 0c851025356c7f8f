"""`WriteThread`: a shard's file writes on a thread of their own, in order, one at a time, while the caller
goes on converting.

pyarrow releases the GIL while it encodes and compresses, so a write on another thread overlaps the next
scenes' decoding and vectorizing on a second core. That pays for Parquet, whose encoding is half of a
conversion's time (`kemp-preprocess womd` with one worker on 64 realistic scenarios: 2.9-3.7 instead of
4.5-4.9 ms of wall time per scenario, about the same CPU time), and not for Arrow IPC, whose writes are short
(2.0-2.2 against 2.2 ms, with more CPU time): `python bench/bench_womd_convert.py --write-thread`,
docs/benchmarks.md "A write thread". The conversion uses one where a core is free for it
(`kemp_data.conversion.run`).

Writes run in the order they were given, so the files are byte for byte those written without the thread.
At most one write waits or runs at a time: `submit` first waits for the one before (so a shard holds at most
one more row group in memory), and re-raises its error there, in the caller's thread, as `wait` does; after an
error nothing more is written. `settle` (for an abort) waits for what runs and drops its error.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

__all__ = ["WriteThread"]


class WriteThread:
    """Ordered writes on one thread (``enabled``), or in the caller's thread (not enabled: `submit` runs the
    write at once). A context manager: leaving it settles and stops the thread."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled
        self._pool: ThreadPoolExecutor | None = (
            ThreadPoolExecutor(max_workers=1, thread_name_prefix="kemp-write") if enabled else None)
        self._pending: Future[Any] | None = None

    def submit(self, write: Callable[..., Any], *args: Any) -> None:
        """Run ``write(*args)`` after every write given before; raises the error of the one before, if any."""
        if self._pool is None:
            write(*args)
            return
        self.wait()
        self._pending = self._pool.submit(write, *args)

    def wait(self) -> None:
        """Wait for the write given last; raise its error."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def settle(self) -> None:
        """Wait for the write given last and drop its error (the caller is failing already)."""
        try:
            self.wait()
        except BaseException:  # the caller's own error is the one to report
            pass

    def close(self) -> None:
        self.settle()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> WriteThread:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
