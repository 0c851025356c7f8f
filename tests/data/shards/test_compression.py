"""`--compression`: every codec of every shard format writes the same arrays and ground truth, is recorded in
the manifest and the fingerprint, and is what the files hold; a codec the format lacks is a clear error."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import pytest

from kemp_data.conversion import ConversionError, ConversionOptions, convert_womd
from kemp_data.shards.reader import read_all
from kemp_data.shards.tracks import iter_scenario_tracks
from kemp_data.shards.writer import COMPRESSIONS

CASES = [(fmt, c) for fmt, codecs in COMPRESSIONS.items() for c in codecs]
PARQUET_NAME = {"zstd": "ZSTD", "lz4": "LZ4", "snappy": "SNAPPY", "none": "UNCOMPRESSED", "deflate": "ZSTD"}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory, womd_fixture_files: list[Path]) -> Path:
    out = tmp_path_factory.mktemp("ref") / "parquet"
    convert_womd(womd_fixture_files, out)
    return out


@pytest.mark.parametrize(("fmt", "compression"), CASES)
def test_every_codec_writes_the_same_data(reference: Path, womd_fixture_files: list[Path], tmp_path: Path,
                                          fmt: str, compression: str) -> None:
    out = tmp_path / "out"
    convert_womd(womd_fixture_files, out, options=ConversionOptions(fmt=fmt, compression=compression))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["compression"] == compression and manifest["format"] == fmt
    want, got = read_all(reference), read_all(out)
    assert want.keys() == got.keys()
    for name in want:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    for g, w in zip(iter_scenario_tracks(out), iter_scenario_tracks(reference), strict=True):
        np.testing.assert_array_equal(g.states, w.states)
        np.testing.assert_array_equal(g.valid, w.valid)
    shard, tracks = out / manifest["shards"][0]["file"], out / manifest["shards"][0]["tracks_file"]
    if fmt == "parquet":
        assert pq.ParquetFile(shard).metadata.row_group(0).column(10).compression == PARQUET_NAME[compression]
    if tracks.suffix == ".parquet":  # beside Parquet and NPZ shards
        assert pq.ParquetFile(tracks).metadata.row_group(0).column(7).compression == PARQUET_NAME[compression]
    if fmt == "npz":
        with zipfile.ZipFile(shard) as zf:
            want_type = zipfile.ZIP_STORED if compression == "none" else zipfile.ZIP_DEFLATED
            assert {i.compress_type for i in zf.infolist()} == {want_type}
    if fmt == "arrow":
        # uncompressed record batches are views of the memory-mapped file; compressed ones are decompressed copies
        with pa.memory_map(str(shard)) as source:
            whole = source.read_buffer()
            source.seek(0)
            col = ipc.open_file(source).get_batch(0).column("map_xy")
            while pa.types.is_fixed_size_list(col.type):  # nested lists, (M, P, 2): down to the float values
                col = col.values
            values = col.buffers()[1]
            inside = whole.address <= values.address < whole.address + whole.size
        assert inside == (compression == "none")


def test_the_codec_changes_the_fingerprint(reference: Path, womd_fixture_files: list[Path], tmp_path: Path) -> None:
    convert_womd(womd_fixture_files, tmp_path / "lz4", options=ConversionOptions(compression="lz4"))
    fp = [json.loads((p / "manifest.json").read_text())["fingerprint"] for p in (reference, tmp_path / "lz4")]
    assert fp[0] != fp[1]  # --resume never mixes shards of two codecs


@pytest.mark.parametrize(("fmt", "compression"), [("arrow", "snappy"), ("npz", "zstd"), ("parquet", "deflate"),
                                                  ("parquet", "brotli")])
def test_a_codec_the_format_lacks_is_refused(womd_fixture_files: list[Path], tmp_path: Path, fmt: str,
                                              compression: str) -> None:
    with pytest.raises(ConversionError, match=rf"compression '{compression}' is not available for {fmt} shards "
                                              rf"\(choose from {', '.join(COMPRESSIONS[fmt])}\)"):
        convert_womd(womd_fixture_files, tmp_path / "out", options=ConversionOptions(fmt=fmt, compression=compression))
    assert not (tmp_path / "out").exists()
