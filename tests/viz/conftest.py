"""Fixtures of the kemp-viz tests: the bundled WOMD fixtures as raw files and as a shard folder, the real
samples (skipped where absent), and small, fast render options."""

from __future__ import annotations

from pathlib import Path

import pytest

from _support.paths import REPO_ROOT

REPO = REPO_ROOT


@pytest.fixture(scope="session")
def viz_shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fixtures/womd (4 scenarios, 12 targets) converted to a Parquet shard folder."""
    from kemp_data.conversion import convert_womd

    out = tmp_path_factory.mktemp("viz") / "womd-shards"
    convert_womd([REPO / "fixtures" / "womd"], out)
    return out


@pytest.fixture(scope="session")
def real_av1_csv(shared_data: Path) -> Path:
    files = sorted((shared_data / "av1").glob("*.csv"))
    if not files:
        pytest.skip(f"real AV1 samples not found at {shared_data / 'av1'} (set KEMP_SHARED_DATA)")
    return files[0]


@pytest.fixture(scope="session")
def real_av2_folder(shared_data: Path) -> Path:
    found = sorted((shared_data / "av2").glob("*/scenario_*.parquet"))
    if not found:
        pytest.skip(f"real AV2 scenario not found under {shared_data / 'av2'} (set KEMP_SHARED_DATA)")
    return found[0].parent
