"""A damaged ground-truth table in a shard folder is an error naming it before any metric is computed, never a
changed number."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from kemp_data.conversion import ConversionOptions, convert_womd
from kemp_data.shards.manifest import read_manifest
from kemp_metrics.errors import GroundTruthError
from kemp_metrics.score.womd import score_womd

from _support.score_cases import make_predictions, write_predictions


def flip(path: Path, pos: int, bit: int) -> None:
    data = bytearray(path.read_bytes())
    data[pos] ^= 1 << bit
    path.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def predictions(synthetic_tracks: list, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_predictions(tmp_path_factory.mktemp("preds") / "p.parquet", make_predictions(synthetic_tracks, seed=3),
                             hz=2)


@pytest.mark.parametrize("fmt", ["parquet", "arrow"])
def test_a_damaged_tracks_table_never_changes_a_score(synthetic_raw: list[Path], predictions: Path, tmp_path: Path,
                                                      fmt: str) -> None:
    """40 single-bit flips spread over the ground-truth tables: every one is an error naming the file; the clean
    folder scores as the raw files do."""
    clean = tmp_path / "clean"
    convert_womd(synthetic_raw, clean, options=ConversionOptions(fmt=fmt))
    expected = score_womd(predictions, synthetic_raw).to_dict()
    assert score_womd(predictions, [clean]).to_dict() == expected
    entries = read_manifest(clean)["shards"]
    rng = np.random.default_rng(11)
    for trial in range(40):
        work = tmp_path / f"t{trial}"
        shutil.copytree(clean, work)
        path = work / entries[trial % len(entries)]["tracks_file"]
        flip(path, int(rng.integers(path.stat().st_size)), int(rng.integers(8)))
        with pytest.raises(GroundTruthError, match=rf"^{path}: damaged: CRC-32C"):
            score_womd(predictions, [work])
        shutil.rmtree(work)
