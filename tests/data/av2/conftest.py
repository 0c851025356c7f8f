"""Fixtures for the Argoverse 2 tests: the real scenario folder (skipped where absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from _support.av2_reference import REAL_ID
from _support.paths import REPO_ROOT


def _shared_data() -> Path:
    env = os.environ.get("KEMP_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def real_av2_dir() -> Path:
    folder = _shared_data() / "av2" / REAL_ID
    if not (folder / f"scenario_{REAL_ID}.parquet").is_file():
        pytest.skip(f"real AV2 scenario not found at {folder} (set KEMP_SHARED_DATA to the shared data folder)")
    return folder
