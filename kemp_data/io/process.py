"""Ending a kemp process at once: its output flushed, then `os._exit`, without the interpreter's teardown.

The teardown frees every module and object, numba's, LLVM's and Arrow's included (a quarter of a second or
more, docs/benchmarks.md#start-up), after the work and its output are done. Used where every other exit step
has already run: the last `atexit` handler of a kemp console script (kemp_cli/_exit.py), of a scoring worker
(kemp_metrics/io/workers.py) and of the scoring workers' fork server (kemp_metrics/score/worker_kernels.py).
"""

from __future__ import annotations

import os
import sys
from typing import NoReturn

__all__ = ["BROKEN_STDOUT", "exit_now"]

BROKEN_STDOUT = 120  # what CPython exits with when it cannot flush stdout at exit


def exit_now(status: int = 0) -> NoReturn:
    """Flush stdout and stderr, then end the process with `status` (BROKEN_STDOUT instead of 0 where stdout
    cannot be flushed, a pipe closed early, as CPython does)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            if stream is not None:
                stream.flush()
        except (OSError, ValueError):  # a closed pipe (`kemp-score ... | head`), a closed stream
            if stream is sys.stdout and status == 0:
                status = BROKEN_STDOUT
    os._exit(status)
