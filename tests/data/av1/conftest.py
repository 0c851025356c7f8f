"""Fixtures for the Argoverse 1 tests: the 16 real CSVs (skipped where absent) and a plain reference reader."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from _support.paths import REPO_ROOT


def _shared_data() -> Path:
    env = os.environ.get("KEMP_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


@pytest.fixture(scope="session")
def real_av1_dir() -> Path:
    folder = _shared_data() / "av1"
    if not folder.is_dir() or not any(folder.glob("*.csv")):
        pytest.skip(f"real AV1 samples not found at {folder} (set KEMP_SHARED_DATA to the shared data folder)")
    return folder


@pytest.fixture(scope="session")
def real_av1_files(real_av1_dir: Path) -> list[Path]:
    files = sorted(real_av1_dir.glob("*.csv"))
    assert len(files) == 16, f"expected the 16 real AV1 samples in {real_av1_dir}"
    return files

