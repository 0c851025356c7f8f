"""How kemp's own processes (its commands and their worker processes) ask glibc's malloc to keep freed memory.

Reading a scenario allocates ~1 MB for its record and more for its arrays, and frees them before the next one.
glibc serves such blocks with a fresh `mmap` whenever one is a little larger than the largest freed before
(its dynamic threshold only rises to the size just freed), and gives freed memory at the top of the heap back
to the system beyond 128 kB: every scenario then page-faults its buffers back in, which costs more than reading
them. On realistic scenarios of varying sizes (`python bench/bench_womd_gt_read.py`, docs/benchmarks.md) the
TFRecord framing runs at 3.1 GB/s with glibc's defaults and 9.0 with the settings below, kemp-score's
ground-truth read at 1.7 and 2.6 GB/s. `keep_freed_memory` serves blocks of up to 32 MB from the heap
and keeps up to 64 MB of freed memory at its top: the same settings as the environment variables
MALLOC_MMAP_THRESHOLD_=33554432 MALLOC_TRIM_THRESHOLD_=67108864, set for this process only.

A process-wide setting, so the library never makes it on its own: the CLI commands call it at start and the
worker pools of conversion and scoring in each worker. Elsewhere than glibc (macOS, musl) it does nothing.
"""

from __future__ import annotations

import ctypes
import platform

__all__ = ["keep_freed_memory"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # glibc's largest accepted value on 64-bit systems (HEAP_MAX_SIZE / 2)
TRIM_THRESHOLD = 64 << 20

_done: bool | None = None


def keep_freed_memory() -> bool:
    """Set this process's malloc thresholds (once); True if they are set (glibc), False where there is no
    glibc `mallopt`."""
    global _done
    if _done is None:
        _done = False
        if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
            try:
                libc = ctypes.CDLL("libc.so.6")  # glibc's soname on every Linux it runs on
                _done = bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
                    libc.mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD))
            except (OSError, AttributeError):
                _done = False
    return _done
