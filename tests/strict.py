"""What a test needs but this machine may lack: skipped here with the reason, a failure in CI.

CI (`CI=true`, as `.ci/run` runs) installs every optional extra and builds the reference venvs, so there a
missing one means a broken setup, never a reason to pass: `skip_or_fail` fails instead of skipping
(`KEMP_STRICT=1` does the same anywhere). Modules of this repository are imported directly, never through
these helpers: a broken import of kemp's own code fails everywhere.
"""

from __future__ import annotations

import importlib
import os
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
