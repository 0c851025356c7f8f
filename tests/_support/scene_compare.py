"""Field-by-field comparison of two Scenes: every array's dtype, shape and values, every scalar."""

from __future__ import annotations

import dataclasses

import numpy as np


def scene_differences(a: object, b: object, path: str = "scene") -> list[str]:
    """Where two Scenes (or any nesting of their dataclasses, arrays and scalars) differ; [] if identical."""
    if type(a) is not type(b):
        return [f"{path}: {type(a).__name__} vs {type(b).__name__}"]
    if dataclasses.is_dataclass(a):
        out: list[str] = []
        for f in dataclasses.fields(a):
            out += scene_differences(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
        return out
    if isinstance(a, np.ndarray):
        if a.dtype != b.dtype:
            return [f"{path}: dtype {a.dtype} vs {b.dtype}"]
        if a.shape != b.shape:
            return [f"{path}: shape {a.shape} vs {b.shape}"]
        # Bit-level equality for floats (NaN == NaN, but -0.0 != 0.0 would also show up as equal here).
        if not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            bad = np.argwhere(~((a == b) | (np.isnan(a) & np.isnan(b)) if a.dtype.kind == "f" else a != b))
            first = tuple(int(i) for i in bad[0]) if len(bad) else ()
            return [f"{path}: values differ ({len(bad)} entries), first at {first}: {a[first]!r} vs {b[first]!r}"]
        return []
    return [] if a == b else [f"{path}: {a!r} vs {b!r}"]


def assert_scenes_equal(a: object, b: object) -> None:
    diffs = scene_differences(a, b)
    assert not diffs, "scenes differ:\n  " + "\n  ".join(diffs[:20])
