"""What a test needs but this machine may lack: skipped here with the reason, a failure in CI.

CI (`CI=true`, as `.ci/run` runs) installs every optional extra and builds the reference venvs, so there a
missing one means a broken setup, never a reason to pass: `skip_or_fail` fails instead of skipping
(`KEMP_STRICT=1` does the same anywhere). Modules of this repository are imported directly, never through
these helpers: a broken import of kemp's own code fails everywhere.
"""

from __future__ import annotations

import contextlib
import importlib
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import NoReturn

import pytest

STRICT = os.environ.get("CI", "").lower() == "true" or os.environ.get("KEMP_STRICT") == "1"


def skip_or_fail(reason: str) -> NoReturn:
    if STRICT:
        pytest.fail(f"{reason} (CI=true or KEMP_STRICT=1: required here)", pytrace=False)
    pytest.skip(reason, allow_module_level=True)


def require_module(name: str, reason: str | None = None) -> ModuleType:
    """Import an optional third-party module (an extra's): skip without it, fail in CI."""
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        skip_or_fail(f"{reason or name + ' is not installed'} ({exc})")


@contextlib.contextmanager
def small_disk(path: Path, size: str, *, options: str = "") -> Iterator[Path]:
    """A real tmpfs of `size` (e.g. "64k") mounted at `path` for the block: the tests run as root, as CI does;
    elsewhere a test of a full or read-only disk skips (fails in CI)."""
    path.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (f",{options}" if options else "")
    if subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True,
                      check=False).returncode != 0:
        skip_or_fail("cannot mount a small tmpfs here (needs root)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


def fill(disk: Path) -> None:
    """Fill a disk to its last byte (a file `filler`), so that the next write fails with ENOSPC."""
    with open(disk / "filler", "wb", buffering=0) as f:
        for block in (1 << 16, 1 << 12, 1):
            with contextlib.suppress(OSError):
                while f.write(b"\0" * block):
                    pass
