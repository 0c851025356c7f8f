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
