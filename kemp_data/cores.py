"""How many cores a kemp process may use: the one answer for every "one per core" default (the kernels'
threads, kemp-score's decode workers, the compile-ahead helper of a first run).

At the bottom of kemp_data's layers and free of numba, numpy and Arrow, so that kemp-score can decide on its
worker processes before importing them.
"""

from __future__ import annotations

import os

__all__ = ["usable_cores"]


def usable_cores() -> int:
    """The cores this process may run on: its CPU affinity where the OS tells it (a container's or taskset's
    share of the machine), else the machine's count; at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1
