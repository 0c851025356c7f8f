"""Old import paths kept for one release: a module `__getattr__` that finds a moved name where it lives now.

An alias module is only ``__getattr__ = moved_names(__name__, {...})``: each use of an old name warns once
with a DeprecationWarning naming the new place (CHANGELOG.md lists every move), and the new module is
imported only then, so an adapter's alias does not load the conversion, nor a pure package's alias its I/O.
"""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable, Mapping

__all__ = ["REMOVED_IN", "moved_names"]

REMOVED_IN = "0.4"


def moved_names(module: str, moves: Mapping[str, str]) -> Callable[[str], object]:
    """`moves` maps an old name of `module` to ``"new.module:name"``."""

    def __getattr__(name: str) -> object:
        target = moves.get(name)
        if target is None:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        new_module, _, new_name = target.partition(":")
        warnings.warn(f"{module}.{name} moved to {new_module}.{new_name} (the old path goes in kemp {REMOVED_IN}; "
                      f"see CHANGELOG.md)", DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(new_module), new_name)

    return __getattr__
