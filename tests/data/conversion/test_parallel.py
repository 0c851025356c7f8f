"""Parallel conversion: any number of workers, and Ray, give the bytes of a one-worker run; large files cut
into shards of record spans hold the same samples as whole-file shards."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kemp_data.conversion import ConversionError, ConversionOptions, convert_womd
from kemp_data.io.crc import combine_hex, crc32c_combine
from kemp_data.io.tfrecord import encode_record, index_tfrecord, split_spans
from kemp_data.shards.reader import read_all
from kemp_data.womd import WomdReader
from kemp_data.womd.synthetic import make_scenario

from _support.folders import same_folder
from _support.strict import require_module

pytestmark = pytest.mark.slow  # worker processes and Ray: the fast tier (-m "not slow") leaves it out

SMALL = {"num_tracks": 12, "num_map_points": 600, "num_to_predict": 2}


@pytest.fixture(scope="module")
def womd_inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """5 files of 1–6 small synthetic scenarios; file 2 has a record whose payload CRC is wrong."""
    root = tmp_path_factory.mktemp("womd-inputs")
    seed = 0
    for i, n in enumerate([3, 1, 6, 2, 4]):
        records = []
        for _ in range(n):
            records.append(encode_record(make_scenario(seed, **SMALL).SerializeToString()))
            seed += 1
        if i == 2:
            bad = bytearray(records[3])
            bad[40] ^= 0xFF  # payload byte: the payload CRC no longer matches
            records[3] = bytes(bad)
        (root / f"s.tfrecord-{i:05d}-of-00005").write_bytes(b"".join(records))
    return root


@pytest.fixture(scope="module")
def serial(womd_inputs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("serial") / "out"
    convert_womd([womd_inputs], out, options=ConversionOptions(skip_corrupt=True))
    return out


@pytest.fixture(scope="module")
def serial_cut(womd_inputs: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("serial-cut") / "out"
    convert_womd([womd_inputs], out, options=ConversionOptions(skip_corrupt=True, records_per_shard=2))
    return out


@pytest.mark.parametrize("records_per_shard", [None, 2], ids=["whole-files", "2-records-per-shard"])
def test_workers_give_the_serial_bytes(womd_inputs: Path, serial: Path, serial_cut: Path, tmp_path: Path,
                                       records_per_shard: int | None) -> None:
    seen: list[tuple[int, int]] = []
    options = ConversionOptions(skip_corrupt=True, workers=2, records_per_shard=records_per_shard)
    summary = convert_womd([womd_inputs], tmp_path / "out", options=options, progress=lambda b, s: seen.append((b, s)))
    same_folder(serial if records_per_shard is None else serial_cut, tmp_path / "out")
    assert summary.skipped_records == 1 and summary.scenarios == 15
    # Progress across workers ends at the totals.
    assert seen and max(s for _, s in seen) == 15
    assert max(b for b, _ in seen) == sum(p.stat().st_size for p in womd_inputs.iterdir())


@pytest.mark.parametrize("records_per_shard", [None, 2], ids=["whole-files", "2-records-per-shard"])
def test_workers_give_the_serial_bytes_in_arrow_format(womd_inputs: Path, tmp_path: Path,
                                                       records_per_shard: int | None) -> None:
    one = ConversionOptions(skip_corrupt=True, fmt="arrow", records_per_shard=records_per_shard)
    convert_womd([womd_inputs], tmp_path / "one", options=one)
    convert_womd([womd_inputs], tmp_path / "two", options=dataclasses.replace(one, workers=2))
    parts = sorted((tmp_path / "two" / "samples").glob("part-*"))
    assert len(parts) >= 5 and {p.suffix for p in parts} == {".arrow"}
    tracks = sorted((tmp_path / "two" / "tracks").glob("part-*"))
    assert [p.name for p in tracks] == [p.name for p in parts]  # Arrow tracks tables beside Arrow shards
    same_folder(tmp_path / "one", tmp_path / "two")
    assert len(read_all(tmp_path / "two")["track_id"]) == len(read_all(tmp_path / "one")["track_id"]) > 0


def test_records_per_shard_cuts_files_into_spans(womd_inputs: Path, serial: Path, serial_cut: Path) -> None:
    whole, cut = (json.loads((d / "manifest.json").read_text()) for d in (serial, serial_cut))
    # files of 3, 1, 6, 2, 4 records -> 2 + 1 + 3 + 1 + 2 shards
    assert len(whole["shards"]) == 5 and len(cut["shards"]) == 9 and cut["records_per_shard"] == 2
    assert [s["records"] + s["skipped_records"] for s in cut["sources"]] == [2, 1, 1, 2, 2, 2, 2, 2, 2]
    # The same samples in the same order: shards of spans concatenate to the shards of whole files.
    a, b = read_all(serial), read_all(serial_cut)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    # Each span records its bytes and CRC; together they give the whole file's CRC-32C.
    for i, path in enumerate(sorted(womd_inputs.iterdir())):
        spans = [s for s in cut["sources"] if s["path"] == str(path)]
        if len(spans) == 1:  # a file of at most 2 records is not cut
            assert "span" not in spans[0] and spans[0] == whole["sources"][i]
            continue
        assert spans[0]["span"][0] == 0 and spans[-1]["span"][1] == path.stat().st_size
        for s in spans:
            assert s["crc32c"] == _crc(path, *s["span"]) and s["bytes"] == s["span"][1] - s["span"][0]
        assert combine_hex([(s["crc32c"], s["bytes"]) for s in spans]) == whole["sources"][i]["crc32c"]
    assert "span" not in whole["sources"][0]


def test_spans_of_a_file(womd_inputs: Path) -> None:
    path = sorted(womd_inputs.iterdir())[2]  # 6 records
    offsets = index_tfrecord(path)
    assert offsets is not None and len(offsets) == 6 and offsets[0] == 0
    spans = WomdReader().spans(path, 4)
    assert spans is not None and [s.records for s in spans] == [3, 3] and spans[1].first_record == 3
    assert spans[0].start == 0 and spans[0].end == spans[1].start == offsets[3]
    assert spans[-1].end == path.stat().st_size
    assert [s.records for s in WomdReader().spans(path, 1)] == [1] * 6
    assert len(WomdReader().spans(path, 100)) == 1


def _crc(path: Path, a: int, b: int) -> str:
    import google_crc32c

    return google_crc32c.Checksum(path.read_bytes()[a:b]).hexdigest().decode()


def test_crc32c_combine_matches_the_crc_of_the_concatenation() -> None:
    import google_crc32c

    rng = __import__("random").Random(0)
    for n_a, n_b in [(0, 0), (0, 9), (9, 0), (1, 1), (100, 3), (5000, 70_001)]:
        a, b = rng.randbytes(n_a), rng.randbytes(n_b)
        assert crc32c_combine(google_crc32c.value(a), google_crc32c.value(b), n_b) == google_crc32c.value(a + b)
    with pytest.raises(ValueError):
        crc32c_combine(0, 0, -1)


def test_unclean_framing_is_not_split(tmp_path: Path) -> None:
    path = tmp_path / "t.tfrecord"
    records = [encode_record(b"x" * 50) for _ in range(4)]
    path.write_bytes(b"".join(records)[:-3])  # truncated
    assert index_tfrecord(path) is None and WomdReader().spans(path, 2) is None
    assert split_spans([0, 10, 20], 30, 5)[-1].end == 30  # more spans asked than records: one per record


def test_grouped_datasets_on_workers(tmp_path: Path) -> None:
    from kemp_data.av2.synthetic import write_synthetic_split
    from kemp_data.conversion import convert_av2

    write_synthetic_split(tmp_path / "val", 7, seed=3)
    convert_av2([tmp_path / "val"], tmp_path / "a", per_shard=4)  # shards of 4 and 3 scenarios
    convert_av2([tmp_path / "val"], tmp_path / "b", per_shard=4, options=ConversionOptions(workers=2))
    same_folder(tmp_path / "a", tmp_path / "b")
    manifest = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert [s["num_sources"] for s in manifest["shards"]] == [4, 3] and len(manifest["sources"]) == 7


def test_an_error_in_a_worker_names_the_file_and_leaves_nothing(womd_inputs: Path, tmp_path: Path) -> None:
    with pytest.raises(Exception, match=r"s\.tfrecord-00002-of-00005: bad payload CRC in record at byte \d+"):
        convert_womd([womd_inputs], tmp_path / "out", options=ConversionOptions(workers=2))
    assert not (tmp_path / "out").exists()


def test_invalid_worker_options(womd_inputs: Path, tmp_path: Path) -> None:
    with pytest.raises(ConversionError, match="workers must be >= 1"):
        convert_womd([womd_inputs], tmp_path / "o", options=ConversionOptions(workers=0))
    with pytest.raises(ConversionError, match="unknown executor 'dask'"):
        convert_womd([womd_inputs], tmp_path / "o", options=ConversionOptions(executor="dask"))
    with pytest.raises(ConversionError, match="records per shard must be >= 1"):
        convert_womd([womd_inputs], tmp_path / "o", options=ConversionOptions(records_per_shard=-1))
    assert not (tmp_path / "o").exists()


def test_ray_executor_on_a_local_instance(womd_inputs: Path, serial_cut: Path, tmp_path: Path) -> None:
    require_module("ray", "Ray is not installed (pip install 'kemp[ray]'); the CI installs it")
    options = ConversionOptions(skip_corrupt=True, workers=2, executor="ray", records_per_shard=2)
    summary = convert_womd([womd_inputs], tmp_path / "out", options=options)
    same_folder(serial_cut, tmp_path / "out")
    assert summary.executor == "ray" and "on Ray" in summary.describe()
    # an error in a Ray task comes back as the library's own one-line error
    with pytest.raises(Exception, match=r"s\.tfrecord-00002-of-00005: bad payload CRC"):
        convert_womd([womd_inputs], tmp_path / "bad", options=ConversionOptions(workers=2, executor="ray"))
    assert not (tmp_path / "bad").exists()


def test_summary_names_how_the_work_ran() -> None:
    from kemp_data.conversion import ConversionSummary

    assert "on 2 worker(s)" in ConversionSummary("o", "womd", "parquet", workers=2).describe()
    assert "on 2 worker(s) on Ray" in ConversionSummary("o", "womd", "parquet", workers=2, executor="ray").describe()
    assert "on the Ray cluster at auto" in ConversionSummary("o", "womd", "parquet", executor="ray",
                                                             address="auto").describe()


def _short_tmp() -> Path:
    """A short temporary folder (Ray's socket paths must stay under the 107 bytes of a Unix socket name)."""
    import tempfile

    return Path(tempfile.mkdtemp(prefix="kr", dir="/tmp"))


def test_ray_without_address_ignores_a_stale_cluster_file(womd_inputs: Path, serial_cut: Path, tmp_path: Path) -> None:
    """An earlier `ray start` whose processes are gone leaves ray_current_cluster behind: without --address kemp
    starts its own local instance and converts, as the README's test command must on such a machine."""
    require_module("ray", "Ray is not installed (pip install 'kemp[ray]'); the CI installs it")
    ray_tmp = _short_tmp()
    try:
        (ray_tmp / "ray").mkdir()
        (ray_tmp / "ray" / "ray_current_cluster").write_text("127.0.0.1:1\n")  # nothing listens there
        env = {**os.environ, "RAY_TMPDIR": str(ray_tmp)}
        out = tmp_path / "out"
        proc = subprocess.run([str(Path(sys.executable).parent / "kemp-preprocess"), "womd", str(womd_inputs),
                               "--out", str(out), "--skip-corrupt", "-j", "2", "--executor", "ray",
                               "--records-per-shard", "2", "-q"], env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, proc.stderr
        same_folder(serial_cut, out)
        # with --address the named cluster is joined, and one that is not there is one line naming it
        proc = subprocess.run([str(Path(sys.executable).parent / "kemp-preprocess"), "womd", str(womd_inputs),
                               "--out", str(tmp_path / "x"), "--skip-corrupt", "--executor", "ray", "--address",
                               "127.0.0.1:1", "-q"], env=env, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 1, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert lines[-1].startswith("error: cannot reach the Ray cluster at 127.0.0.1:1: "), proc.stderr
        assert not (tmp_path / "x").exists()
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)
