"""Fixtures of the model tests: the bundled WOMD fixtures as a shard folder, tiny configs, a batch.

torch is imported lazily: every test module starts with ``require_module("torch")`` (tests/_support/strict.py), so
without the optional `model` extra these tests are skipped with that reason, and fail in CI.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from _support.paths import REPO_ROOT

REPO = REPO_ROOT


@pytest.fixture(scope="session", autouse=True)
def _one_thread():
    """One intra-op thread: fast for these tiny tensors and immune to other processes on a loaded machine."""
    try:
        import torch
    except ImportError:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="session")
def womd_shards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """fixtures/womd (4 synthetic scenarios, 12 targets, 2 files) converted to a Parquet shard folder."""
    from kemp_data.conversion import convert_womd

    out = tmp_path_factory.mktemp("model") / "womd-shards"
    convert_womd([REPO / "fixtures" / "womd"], out)
    return out


@pytest.fixture(scope="session")
def womd_batch(womd_shards: Path) -> dict:
    """All 12 fixture samples in one batch (with meta and targets)."""
    from kemp_model.data import ShardDataset

    return next(iter(ShardDataset([womd_shards], 64, meta=True, max_neighbors=8, max_map_segments=16)))
