"""Comparing shard folders."""

from __future__ import annotations

import filecmp
from pathlib import Path


def same_folder(a: Path, b: Path) -> None:
    """Same visible files in both folders, byte for byte."""
    names_a = sorted(p.name for p in a.iterdir() if not p.name.startswith("."))
    names_b = sorted(p.name for p in b.iterdir() if not p.name.startswith("."))
    assert names_a == names_b
    for name in names_a:
        assert filecmp.cmp(a / name, b / name, shallow=False), name
