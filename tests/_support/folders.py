"""Comparing shard folders."""

from __future__ import annotations

import filecmp
from pathlib import Path


def _visible(folder: Path) -> list[str]:
    """Every entry under a folder (samples/ and tracks/ included) but the hidden ones, by relative path."""
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*")
                  if not any(part.startswith(".") for part in p.relative_to(folder).parts))


def same_folder(a: Path, b: Path) -> None:
    """Same visible files (and sub-folders) in both folders, byte for byte."""
    names_a, names_b = _visible(a), _visible(b)
    assert names_a == names_b
    for name in names_a:
        if (a / name).is_dir():
            assert (b / name).is_dir(), name
        else:
            assert filecmp.cmp(a / name, b / name, shallow=False), name
