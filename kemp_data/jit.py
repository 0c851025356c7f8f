"""The house numba decorator: the same options for every kernel in kemp (data and metrics), and how a
kernel's work is split over the cores.

A public module at the bottom of the layers (beside kemp_data.io), so that the metric kernels need nothing
else of kemp_data.

No kemp kernel is a numba parallel kernel (``parallel=True``): a parallel loop costs seconds more to compile
on a first run (numba lowers its body as a kernel of its own, with a scheduler around it) and starts numba's
threading layer, which must not run in a process that forks. A kernel whose work is worth splitting instead
takes a range of its units (``start, stop``) and releases the GIL (``njit(nogil=True)``), and `run_split` runs
it over contiguous ranges in threads, `kernel_threads` of them at most (docs/benchmarks.md#no-parallel-kernels).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, TypeVar

import numba

from kemp_data.cores import usable_cores

__all__ = ["in_cache", "kernel_threads", "njit", "run_split", "set_kernel_threads"]

F = TypeVar("F", bound=Callable[..., Any])

_OPTIONS = {"cache": True, "error_model": "numpy"}


def njit(fn: F | None = None, **overrides: Any) -> Any:
    """`numba.njit` with kemp's options (on-disk cache, numpy error model); `overrides` add or replace them."""
    options = {**_OPTIONS, **overrides}
    if fn is None:
        return lambda f: numba.njit(**options)(f)
    return numba.njit(**options)(fn)


def in_cache(kernel: Any) -> bool:
    """Whether numba's on-disk cache holds compiled code of `kernel` (a dispatcher made by `njit`) for its current
    source, this numba and this machine's CPU: its cache index has an entry for this codegen. Reads numba's cache
    index, an internal of numba's: if that ever changes, the answer is True (so that callers never act on a
    guess)."""
    try:
        index = kernel._cache._cache_file._load_index()
        if not index:
            return False
        magic = kernel.targetctx.codegen().magic_tuple()
        return any(isinstance(key, tuple) and len(key) > 1 and key[1] == magic for key in index)
    except Exception:  # numba internals
        return True


_threads: int | None = None  # set_kernel_threads's number; None: the default


def kernel_threads() -> int:
    """How many threads `run_split` uses at most in this process: `set_kernel_threads`'s number where set,
    else ``NUMBA_NUM_THREADS`` where the environment sets it (numba's own variable for the same thing), else
    `usable_cores`."""
    if _threads is not None:
        return _threads
    configured = getattr(numba.config, "NUMBA_NUM_THREADS", None)  # numba read the environment at its import
    if os.environ.get("NUMBA_NUM_THREADS", "").strip() and configured:
        return max(1, int(configured))
    return usable_cores()


def set_kernel_threads(threads: int | None) -> None:
    """Make `run_split` use at most `threads` threads in this process (None: back to the default). Worker
    processes that already fill the machine set 1."""
    global _threads
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    _threads = threads


def run_split(run: Callable[[int, int], object], n: int, *, grain: int = 64) -> None:
    """``run(start, stop)`` over contiguous ranges that cover ``0..n`` once, at most `kernel_threads` of them
    at the same time, each at least `grain` long (so that a small input runs on the calling thread alone).
    `run` calls a kernel compiled with ``nogil=True`` on its range, writing only that range of its outputs;
    the first range runs on the calling thread, and an exception of any range is raised here once all
    have ended."""
    parts = max(1, min(kernel_threads(), n // max(1, grain)))
    if parts == 1:
        if n > 0:
            run(0, n)
        return
    bounds = [n * i // parts for i in range(parts + 1)]
    with ThreadPoolExecutor(parts - 1, thread_name_prefix="kemp-kernel") as pool:
        futures = [pool.submit(run, bounds[i], bounds[i + 1]) for i in range(1, parts)]
        try:
            run(bounds[0], bounds[1])
        finally:
            errors = [f.exception() for f in futures]
    for error in errors:
        if error is not None:
            raise error
