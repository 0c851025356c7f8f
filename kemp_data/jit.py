"""The house numba decorator: the same options for every kernel in kemp (data and metrics).

A public module at the bottom of the layers (beside kemp_data.io), so that the metric kernels need nothing
else of kemp_data.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

import numba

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
