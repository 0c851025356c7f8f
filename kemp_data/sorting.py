"""Small numba sorting kernels that compile in a fraction of the time of numpy's under numba.

numba compiles `np.sort`, `np.unique`, `np.partition` and `np.argsort` from large generic implementations
(quicksort, introselect, mergesort) for every dtype they meet, which a user pays once per machine on a cold
cache: `np.partition` alone took 6.7 s more to compile than `kth_smallest` (docs/benchmarks.md,
`bench/bench_sorting.py`). kemp sorts only short arrays in its kernels (track ids, lane ids, a target's
distances to the tracks, a scenario's segment distances), so a Shell sort and a Hoare selection do, with the
same results. A public module at the bottom of the layers (beside kemp_data.jit), for every kernel of
kemp_data.
"""

from __future__ import annotations

import numpy as np

from kemp_data.jit import njit

__all__ = ["kth_smallest", "sorted_copy", "stable_argsort"]


@njit
def kth_smallest(a, k):
    """The k-th smallest value (0-based) of the 1-d array `a`, which is reordered in place: Hoare's selection
    with a median-of-three pivot. What `np.partition(a, k)[k]` gives."""
    lo, hi = 0, len(a) - 1
    while lo < hi:
        p, q, r = a[lo], a[(lo + hi) // 2], a[hi]
        pivot = max(min(p, q), min(max(p, q), r))  # the median of the three
        i, j = lo, hi
        while i <= j:
            while a[i] < pivot:
                i += 1
            while a[j] > pivot:
                j -= 1
            if i <= j:
                a[i], a[j] = a[j], a[i]
                i += 1
                j -= 1
        # now a[lo..j] <= pivot <= a[i..hi], and a[j+1..i-1] == pivot
        if k <= j:
            hi = j
        elif k >= i:
            lo = i
        else:
            return a[k]
    return a[k]


@njit
def sorted_copy(a):
    """A sorted copy of the 1-d array `a` (no NaN): what `np.sort(a)` gives. Shell sort with Knuth's gaps
    (1, 4, 13, 40, ...): O(n^1.5) at worst, for the short arrays kemp's kernels sort."""
    s = a.copy()
    n = len(s)
    gap = 1
    while gap < n // 3:
        gap = 3 * gap + 1
    while gap >= 1:
        for i in range(gap, n):
            v = s[i]
            j = i
            while j >= gap and s[j - gap] > v:
                s[j] = s[j - gap]
                j -= gap
            s[j] = v
        gap //= 3
    return s


# Ciura's gaps, extended by x2.25: fewer comparisons than Knuth's (1, 4, 13, ...) on short arrays.
_GAPS = np.array([1, 4, 10, 23, 57, 132, 301, 701, 1750, 3937, 8858, 19930, 44842, 100894, 227011, 510774,
                  1149241], dtype=np.int64)


@njit
def _before(a, i, j):
    """Whether index i precedes index j in the stable ascending order of `a`: by value, NaN last (as numpy
    sorts), equal values (and NaNs) by index."""
    x, y = a[i], a[j]
    if x < y:
        return True
    if x > y:
        return False
    if x == y:
        return i < j
    if x != x:  # x is NaN: after every number, among NaNs by index
        return y != y and i < j
    return True  # y is NaN, x is not


@njit
def stable_argsort(a):
    """The indices that sort the 1-d array `a` stably (ties keep their order, NaN last): what
    `np.argsort(a, kind="stable")` gives. A Shell sort of the indices by (value, index), a strict order, so
    its result is the stable one; O(n^1.5) at worst, for the short arrays kemp's kernels sort."""
    n = len(a)
    order = np.arange(n)
    top = 0
    while top + 1 < len(_GAPS) and _GAPS[top + 1] < n:
        top += 1
    for g in range(top, -1, -1):
        gap = _GAPS[g]
        for i in range(gap, n):
            v = order[i]
            j = i
            while j >= gap and _before(a, v, order[j - gap]):
                order[j] = order[j - gap]
                j -= gap
            order[j] = v
    return order
