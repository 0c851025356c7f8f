"""Integrity: Parquet pages carry CRCs, and every kemp reader checks files against the manifest and names the file
(a damaged ground-truth table never changes a score: tests/metrics/score/test_damaged_ground_truth.py)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from kemp_data.conversion import ConversionOptions, convert_womd
from kemp_data.shards.manifest import ShardError, read_manifest
from kemp_data.shards.reader import iter_batches, read_all
from kemp_data.shards.tracks import iter_scenario_tracks


@pytest.fixture(scope="module")
def shards(tmp_path_factory: pytest.TempPathFactory, womd_fixture_files: list[Path]) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("integrity")
    out = {}
    for fmt in ("parquet", "arrow", "npz"):
        convert_womd(womd_fixture_files, root / fmt, options=ConversionOptions(fmt=fmt))
        out[fmt] = root / fmt
    return out


def flip(path: Path, pos: int, bit: int = 0) -> None:
    data = bytearray(path.read_bytes())
    data[pos] ^= 1 << bit
    path.write_bytes(bytes(data))


def page_position(path: Path, column: str) -> int:
    """A byte inside the first data page of `column`'s chunk in row group 0 (past the page header)."""
    rg = pq.ParquetFile(path).metadata.row_group(0)
    for i in range(rg.num_columns):
        c = rg.column(i)
        if c.path_in_schema.split(".")[0] == column:
            return c.data_page_offset + c.total_compressed_size // 2
    raise AssertionError(column)


@pytest.mark.parametrize("kind", ["samples", "tracks"])
def test_parquet_pages_carry_checksums(shards: dict[str, Path], tmp_path: Path, kind: str) -> None:
    """Any Parquet reader that checks page CRCs catches a flipped bit in a page, with kemp or without it."""
    work = tmp_path / "w"
    shutil.copytree(shards["parquet"], work)
    entry = read_manifest(work)["shards"][0]
    path = work / (entry["file"] if kind == "samples" else entry["tracks_file"])
    flip(path, page_position(path, "fut_xy" if kind == "samples" else "states_xy"), 3)
    with pytest.raises(OSError, match="CRC checksum verification failed"):
        pq.ParquetFile(path, page_checksum_verification=True).read()
    # kemp's readers: even told to skip the whole-file CRC, the page CRC names the file
    if kind == "samples":
        with pytest.raises(ShardError, match=rf"{path}: not a readable Parquet shard file .*CRC"):
            list(iter_batches(work, verify="size"))
    else:
        with pytest.raises(ShardError, match=rf"{path}: not a readable ground-truth tracks table .*CRC"):
            list(iter_scenario_tracks(work, verify=False))


@pytest.mark.parametrize("fmt", ["parquet", "arrow", "npz"])
def test_readers_verify_each_file_before_reading(shards: dict[str, Path], tmp_path: Path, fmt: str) -> None:
    work = tmp_path / "w"
    shutil.copytree(shards[fmt], work)
    entries = read_manifest(work)["shards"]
    samples = work / entries[1]["file"]
    rng = np.random.default_rng(0)
    flip(samples, int(rng.integers(samples.stat().st_size)), int(rng.integers(8)))
    with pytest.raises(ShardError, match=rf"{samples}: damaged: CRC-32C [0-9a-f]{{8}}, the manifest says"):
        read_all(work)
    # the other shard is still read alone, and its arrays are intact
    first = next(iter_batches(work, 10_000, shards=[0]))
    assert len(first["track_id"]) == entries[0]["samples"]
    # sizes are checked on open, even with verify="size"
    samples.write_bytes(samples.read_bytes()[:-1])
    with pytest.raises(ShardError, match=rf"{samples}: {samples.stat().st_size:,} bytes, the manifest says"):
        list(iter_batches(work, verify="size", shards=[1]))
    samples.unlink()
    with pytest.raises(ShardError, match=rf"{samples}: missing"):
        list(iter_batches(work, verify="size", shards=[1]))
