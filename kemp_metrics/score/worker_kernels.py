"""The preload of kemp-score's decode workers' fork server: importing it loads the workers' kernels.

The fork server imports it once (`kemp_metrics.score.workers.PRELOAD`), so every worker forked from it starts
with scoring's modules imported and its kernels loaded (`kemp_metrics.score.warmup.load_worker_kernels`)
instead of each worker importing and loading them itself. In the fork server (and only there: another
process that imports it, a test importing every module say, keeps its own exit status) it also makes the
server leave without the interpreter's teardown (of numba, LLVM and numpy's threads), which otherwise ran on
for a second or two after kemp-score had exited.
"""

from __future__ import annotations

import atexit
import sys

from kemp_data.io.process import exit_now
from kemp_metrics.score.warmup import load_worker_kernels

LOADED = load_worker_kernels()  # whether the kernels were loaded (False on a cold cache)


def in_fork_server() -> bool:
    """Whether this process is a multiprocessing fork server (its command line runs the server's main)."""
    return any("from multiprocessing.forkserver import main" in arg for arg in getattr(sys, "orig_argv", ()))


if in_fork_server():  # the server ends when its caller has gone; the workers it forked exit on their own
    atexit.register(exit_now, 0)
