"""Shard folders: Parquet, Arrow IPC and NPZ hold the same arrays, conversion is deterministic and atomic, and the
manifest describes exactly what was written."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq
import pytest

from kemp_data.conversion import ConversionError, ConversionOptions, convert_womd
from kemp_data.io.tfrecord import TFRecordError, encode_record, read_tfrecord, write_tfrecord
from kemp_data.scene import ObjectType
from kemp_data.shards.manifest import EXTENSION, crc32c_file, part_name, samples_file, tracks_file
from kemp_data.shards.reader import ShardError, iter_batches, read_all, read_manifest, shard_files
from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION, SCHEMA_VERSIONS, arrow_schema, columns, shape_of
from kemp_data.shards.writer import ShardWriter
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import vectorize_scene
from kemp_data.womd import WomdFormatError, read_womd_file

CONFIG = VectorizeConfig.for_dataset("womd", targets="all")
FORMATS = ["parquet", "npz", "arrow"]


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def folder_digest(folder: Path) -> dict[str, str]:
    """Every file under a folder (hidden ones included) → its sha256."""
    return {str(p.relative_to(folder)): sha256(p) for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def converted(tmp_path_factory: pytest.TempPathFactory, womd_fixture_files: list[Path]) -> dict[str, Path]:
    """The fixtures converted once per format (every agent valid now is a target, for more samples)."""
    out = {}
    for fmt in FORMATS:
        folder = tmp_path_factory.mktemp("shards") / fmt
        convert_womd(womd_fixture_files, folder, CONFIG, ConversionOptions(fmt=fmt))
        out[fmt] = folder
    return out


def _expected_samples(files: list[Path], config: VectorizeConfig) -> dict[str, np.ndarray]:
    parts: dict[str, list[np.ndarray]] = {}
    for path in files:
        for rec in read_womd_file(path):
            for k, v in vectorize_scene(rec.scene, config)[0].items():
                parts.setdefault(k, []).append(v)
    return {k: np.concatenate(v) for k, v in parts.items()}


def _assert_same_arrays(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert set(a) == set(b)
    for k in a:
        assert a[k].shape == b[k].shape, k
        if a[k].dtype.kind in "OU" or b[k].dtype.kind in "OU":
            assert a[k].astype(str).tolist() == b[k].astype(str).tolist(), k
        else:
            assert a[k].dtype == b[k].dtype, k
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# ---------------------------------------------------------------------------------------------------------
# Contents


def test_parquet_and_npz_give_the_same_arrays(converted: dict[str, Path]) -> None:
    parquet, npz = read_all(converted["parquet"]), read_all(converted["npz"])
    _assert_same_arrays(parquet, npz)
    spec = columns(CONFIG)
    for name, (dtype, shape) in spec.items():
        for data in (parquet, npz):
            assert data[name].shape[1:] == shape, name
            assert data[name].dtype == (object if dtype.kind == "U" else dtype), name


def test_arrow_gives_the_parquet_arrays_and_batches(converted: dict[str, Path]) -> None:
    parquet, arrow = read_all(converted["parquet"]), read_all(converted["arrow"])
    assert list(arrow) == list(parquet)
    _assert_same_arrays(parquet, arrow)
    assert parquet["scenario_id"].dtype == arrow["scenario_id"].dtype == object
    for batch_size in (1, 7, 128, 10_000):
        for shards in (None, [1], [1, 0]):
            for cols in (None, ["scenario_id", "fut_xy", "track_id"]):
                p = list(iter_batches(converted["parquet"], batch_size, cols, shards=shards))
                a = list(iter_batches(converted["arrow"], batch_size, cols, shards=shards))
                assert [len(b["track_id"]) for b in a] == [len(b["track_id"]) for b in p]
                for x, y in zip(p, a, strict=True):
                    assert list(x) == list(y)
                    _assert_same_arrays(x, y)


def test_arrow_gives_the_parquet_arrays_on_the_real_scenario(tmp_path: Path, real_womd: Path) -> None:
    config = VectorizeConfig.for_dataset("womd")
    for fmt in ("parquet", "arrow"):
        convert_womd([real_womd], tmp_path / fmt, config, ConversionOptions(fmt=fmt))
    parquet, arrow = read_all(tmp_path / "parquet"), read_all(tmp_path / "arrow")
    assert len(parquet["track_id"]) > 0
    _assert_same_arrays(parquet, arrow)
    _assert_same_arrays(arrow, _expected_samples([real_womd], config))


def test_arrow_file_carries_the_parquet_schema_in_128_row_batches(tmp_path: Path, converted: dict[str, Path],
                                                                 womd_fixture_files: list[Path]) -> None:
    a = ipc.open_file(pa.memory_map(str(shard_files(converted["arrow"])[0])))
    p = pq.ParquetFile(shard_files(converted["parquet"])[0])
    assert a.schema.equals(arrow_schema(CONFIG), check_metadata=True)  # the writer's schema, metadata and all
    assert a.schema.equals(p.schema_arrow) and a.schema.metadata == p.schema_arrow.metadata
    assert [f.metadata for f in a.schema] == [f.metadata for f in p.schema_arrow]
    assert shape_of(a.schema.field("map_xy").type) == ((256, 20, 2), pa.float32())  # the shape is in the type
    assert a.schema.metadata[b"kemp_schema_version"] == str(SCHEMA_VERSION).encode()
    assert [a.get_batch(i).num_rows for i in range(a.num_record_batches)] == \
        [p.metadata.row_group(i).num_rows for i in range(p.metadata.num_row_groups)]
    # More than one row group's worth: batches of the Parquet writer's row groups, 128 rows (the last shorter).
    batch, _ = vectorize_scene(next(read_womd_file(womd_fixture_files[0])).scene, CONFIG)
    for fmt in ("parquet", "arrow"):
        with ShardWriter(tmp_path / part_name(0, 1, EXTENSION[fmt]), CONFIG, fmt) as w:
            for _ in range(50):
                w.write(batch)
    a = ipc.open_file(pa.memory_map(str(tmp_path / part_name(0, 1, ".arrow"))))
    p = pq.ParquetFile(tmp_path / part_name(0, 1, ".parquet"))
    sizes = [a.get_batch(i).num_rows for i in range(a.num_record_batches)]
    assert sizes == [p.metadata.row_group(i).num_rows for i in range(p.metadata.num_row_groups)]
    assert sum(sizes) == 50 * len(batch["track_id"]) and max(sizes) == 128 and len(sizes) > 2
    # zstd-compressed buffers; pandas-free readers see the same table.
    assert a.read_all().equals(p.read())


def test_arrow_writer_is_byte_deterministic(tmp_path: Path, womd_fixture_files: list[Path]) -> None:
    batch, _ = vectorize_scene(next(read_womd_file(womd_fixture_files[0])).scene, CONFIG)
    digests = []
    for run in ("a", "b"):
        path = tmp_path / run / part_name(0, 1, ".arrow")
        path.parent.mkdir()
        with ShardWriter(path, CONFIG, "arrow") as w:
            for _ in range(30):
                w.write(batch)
        digests.append(sha256(path))
        assert [p.name for p in path.parent.iterdir()] == [path.name]  # the temporary file was renamed
    assert digests[0] == digests[1]


def _corrupt_copy(tmp_path: Path, converted: dict[str, Path], damage) -> Path:
    folder = tmp_path / "copy"
    shutil.copytree(converted["arrow"], folder)
    path = folder / "samples" / "part-00001-of-00002.arrow"
    path.write_bytes(damage(path.read_bytes()))
    return folder


@pytest.mark.parametrize(
    "damage",
    [lambda b: b[: len(b) // 2], lambda b: b[:-3], lambda b: b"", lambda b: b"PAR1" + b[4:],
     lambda b: b"not an arrow file at all"],
    ids=["half", "footer-cut", "empty", "bad-magic", "other-file"],
)
def test_corrupt_arrow_shard_names_the_file(tmp_path: Path, converted: dict[str, Path], damage) -> None:
    folder = _corrupt_copy(tmp_path, converted, damage)
    # Checked against the manifest (the default) before it is read: its size or its CRC-32C.
    with pytest.raises(ShardError, match=r"samples/part-00001-of-00002\.arrow: (\d[\d,]* bytes, the manifest says "
                                         r"[\d,]+ \(truncated or replaced\)|damaged: CRC-32C)") as info:
        read_all(folder)
    assert "\n" not in str(info.value)
    # Unchecked, the Arrow reader itself still refuses it, naming it.
    with pytest.raises(ShardError, match=r"samples/part-00001-of-00002\.arrow: not a readable Arrow IPC shard "
                                         r"file") as info:
        list(iter_batches(folder, verify="none"))
    assert "\n" not in str(info.value)
    assert len(list(iter_batches(folder, shards=[0]))) > 0  # the intact shard still reads


def test_arrow_shard_of_another_schema_is_refused(tmp_path: Path, converted: dict[str, Path]) -> None:
    folder = tmp_path / "copy"
    shutil.copytree(converted["arrow"], folder)
    path = folder / "samples" / "part-00000-of-00002.arrow"
    table = ipc.open_file(pa.memory_map(str(path))).read_all()
    meta = dict(table.schema.metadata)
    meta[b"kemp_schema_version"] = str(SCHEMA_VERSION + 1).encode()
    with ipc.new_file(str(path), table.schema.with_metadata(meta)) as w:
        w.write_table(table.replace_schema_metadata(meta))
    # A file another kemp wrote, listed as it is (so that the file's own schema check is what refuses it).
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["shards"][0].update(bytes=path.stat().st_size, crc32c=crc32c_file(path))
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ShardError, match=rf"part-00000-of-00002\.arrow: schema 'kemp-shards' version "
                                         rf"'{SCHEMA_VERSION + 1}', this kemp reads 'kemp-shards' version"):
        read_all(folder)


def test_ground_truth_of_an_arrow_folder(converted: dict[str, Path]) -> None:
    """Scoring reads the tracks tables beside the shards (Arrow IPC beside Arrow shards, Parquet beside the
    others): the same for every shard format."""
    from kemp_metrics.io.womd.ground_truth import load_scenario_tracks

    assert sorted(str(p.relative_to(converted["arrow"])) for p in (converted["arrow"] / "tracks").iterdir()) == [
        "tracks/part-00000-of-00002.arrow", "tracks/part-00001-of-00002.arrow"]
    assert sorted(str(p.relative_to(converted["npz"])) for p in (converted["npz"] / "tracks").iterdir()) == [
        "tracks/part-00000-of-00002.parquet", "tracks/part-00001-of-00002.parquet"]

    want = load_scenario_tracks([converted["parquet"]])
    got = load_scenario_tracks([converted["arrow"]])
    assert [t.scenario_id for t in got] == [t.scenario_id for t in want] and len(got) == 4
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g.states, w.states)
        np.testing.assert_array_equal(g.track_id, w.track_id)


@pytest.mark.parametrize("fmt", FORMATS)
def test_shards_hold_exactly_the_vectorized_samples(converted: dict[str, Path], womd_fixture_files: list[Path],
                                                    fmt: str) -> None:
    data = read_all(converted[fmt])
    _assert_same_arrays(data, _expected_samples(womd_fixture_files, CONFIG))


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("batch_size", [1, 7, 10_000])
def test_iter_batches_sizes_and_order(converted: dict[str, Path], fmt: str, batch_size: int) -> None:
    batches = list(iter_batches(converted[fmt], batch_size=batch_size))
    assert all(1 <= len(b["track_id"]) <= batch_size for b in batches)
    glued = {k: np.concatenate([b[k] for b in batches]) for k in batches[0]}
    _assert_same_arrays(glued, read_all(converted[fmt]))


@pytest.mark.parametrize("fmt", FORMATS)
def test_column_subset(converted: dict[str, Path], fmt: str) -> None:
    data = read_all(converted[fmt], columns=["fut_xy", "scenario_id"])
    assert set(data) == {"fut_xy", "scenario_id"}
    assert data["fut_xy"].shape[1:] == (80, 2)
    assert set(data["scenario_id"].tolist()) == {f"synth{s:011d}" for s in (1, 2, 3, 4)}


def test_iter_batches_rejects_a_bad_batch_size(converted: dict[str, Path]) -> None:
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        next(iter_batches(converted["parquet"], batch_size=0))


def test_parquet_file_carries_schema_and_shapes(converted: dict[str, Path]) -> None:
    pf = pq.ParquetFile(shard_files(converted["parquet"])[0])
    meta = pf.schema_arrow.metadata
    assert meta[b"kemp_schema"] == SCHEMA_NAME.encode()
    assert meta[b"kemp_schema_version"] == str(SCHEMA_VERSION).encode()
    assert json.loads(meta[b"kemp_vectorize_config"]) == CONFIG.to_dict()
    assert shape_of(pf.schema_arrow.field("map_xy").type) == ((256, 20, 2), pa.float32())


# ---------------------------------------------------------------------------------------------------------
# Names and manifest


def test_shard_names() -> None:
    assert part_name(0, 2, ".parquet") == "part-00000-of-00002.parquet"
    assert samples_file(0, 2, "parquet") == "samples/part-00000-of-00002.parquet"
    assert samples_file(15, 16, "npz") == "samples/part-00015-of-00016.npz"
    assert samples_file(3, 16, "arrow") == "samples/part-00003-of-00016.arrow"
    # The tracks table beside each shard: Arrow IPC beside Arrow shards, Parquet beside the others.
    assert tracks_file(3, 16, "parquet") == "tracks/part-00003-of-00016.parquet"
    assert tracks_file(3, 16, "npz") == "tracks/part-00003-of-00016.parquet"
    assert tracks_file(3, 16, "arrow") == "tracks/part-00003-of-00016.arrow"


@pytest.mark.parametrize("fmt", FORMATS)
def test_manifest_describes_sources_and_shards(converted: dict[str, Path], womd_fixture_files: list[Path],
                                               fmt: str, check_crc32c) -> None:
    folder = converted[fmt]
    manifest = read_manifest(folder)
    ext = {"parquet": ".parquet", "npz": ".npz", "arrow": ".arrow"}[fmt]
    assert sorted(p.name for p in folder.iterdir()) == ["manifest.json", "samples", "tracks"]  # nothing else on top
    assert sorted(str(p.relative_to(folder)) for p in (folder / "samples").iterdir()) == [
        f"samples/part-00000-of-00002{ext}", f"samples/part-00001-of-00002{ext}"]
    # Nothing else but the manifest and the files the manifest lists (no temporary or staging files).
    listed = {v for shard in manifest["shards"] for k, v in shard.items() if k.endswith("file")}
    assert {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()} == {"manifest.json"} | listed
    assert manifest["schema"] == SCHEMA_NAME and manifest["schema_version"] == SCHEMA_VERSION
    assert manifest["dataset"] == "womd" and manifest["format"] == fmt and manifest["decoder"] == "numba"
    assert manifest["config"] == CONFIG.to_dict()
    assert manifest["columns"]["fut_xy"] == {"dtype": "float32", "shape": [80, 2]}
    for src, path in zip(manifest["sources"], womd_fixture_files, strict=True):
        assert src["path"] == str(path)
        assert src["bytes"] == path.stat().st_size
        check_crc32c(src, path)
        assert src["records"] == 2 and src["skipped_records"] == 0
    expected = _expected_samples(womd_fixture_files, CONFIG)
    for i, (shard, path) in enumerate(zip(manifest["shards"], womd_fixture_files, strict=True)):
        assert shard["file"] == f"samples/part-{i:05d}-of-00002{ext}" == samples_file(i, 2, fmt)
        assert shard["tracks_file"] == tracks_file(i, 2, fmt)
        assert shard["source"] == i
        assert shard["scenarios"] == 2
        assert shard["samples"] == len(_expected_samples([path], CONFIG)["track_id"])
        assert shard["bytes"] == (folder / shard["file"]).stat().st_size
        check_crc32c(shard, folder / shard["file"])
        # The ground-truth tracks table (docs/shards.md).
        assert shard["tracks_bytes"] == (folder / shard["tracks_file"]).stat().st_size
        check_crc32c(shard, folder / shard["tracks_file"], "tracks_crc32c")
    totals = manifest["totals"]
    assert totals["samples"] == sum(s["samples"] for s in manifest["shards"]) == len(expected["track_id"])
    assert totals["scenarios"] == sum(s["scenarios"] for s in manifest["shards"]) == 4
    # Bytes written: every file the conversion produced (shards, plus any companion file listed with them).
    assert totals["bytes_written"] == sum(s["bytes"] + s.get("tracks_bytes", 0) for s in manifest["shards"])
    assert totals["bytes_read"] == sum(p.stat().st_size for p in womd_fixture_files)


def test_summary_matches_manifest(tmp_path: Path, womd_fixture_files: list[Path]) -> None:
    summary = convert_womd(womd_fixture_files, tmp_path / "out")
    manifest = read_manifest(tmp_path / "out")
    assert summary.scenarios == manifest["totals"]["scenarios"] == 4
    assert summary.samples == manifest["totals"]["samples"] == 12  # 3 tracks_to_predict per scenario
    assert summary.bytes_written == manifest["totals"]["bytes_written"]
    assert summary.seconds > 0
    text = summary.describe()
    assert "scenarios 4, samples 12" in text and f"bytes written {summary.bytes_written:,}" in text


# ---------------------------------------------------------------------------------------------------------
# Determinism


@pytest.mark.parametrize("fmt", FORMATS)
def test_same_input_gives_byte_identical_shards(tmp_path: Path, womd_fixture_files: list[Path],
                                                converted: dict[str, Path], fmt: str) -> None:
    again = tmp_path / "again"
    convert_womd(womd_fixture_files, again, CONFIG, ConversionOptions(fmt=fmt))
    first, second = shard_files(converted[fmt]), shard_files(again)
    assert [p.relative_to(converted[fmt]) for p in first] == [p.relative_to(again) for p in second]
    assert [sha256(p) for p in first] == [sha256(p) for p in second]
    # Every data file of the folder (samples and tracks tables), not only the ones the manifest lists first.
    data_a = {str(p.relative_to(converted[fmt])): sha256(p) for p in converted[fmt].glob("*/*-of-*")}
    assert data_a == {str(p.relative_to(again)): sha256(p) for p in again.glob("*/*-of-*")}
    assert len(data_a) == 2 * len(first)
    a, b = read_manifest(converted[fmt]), read_manifest(again)
    assert a["shards"] == b["shards"]


def test_protobuf_decoder_gives_the_same_shards(tmp_path: Path, womd_fixture_files: list[Path],
                                                converted: dict[str, Path]) -> None:
    convert_womd(womd_fixture_files, tmp_path / "pb", CONFIG, decoder="protobuf")
    assert [sha256(p) for p in shard_files(tmp_path / "pb")] == [sha256(p) for p in shard_files(converted["parquet"])]


# ---------------------------------------------------------------------------------------------------------
# Overwriting and atomicity


def test_no_overwrite_without_permission(tmp_path: Path, womd_fixture_files: list[Path]) -> None:
    out = tmp_path / "out"
    convert_womd(womd_fixture_files, out)
    before = folder_digest(out)
    with pytest.raises(ConversionError, match=rf"{out}: output folder exists and is not empty"):
        convert_womd(womd_fixture_files, out)
    assert folder_digest(out) == before


def test_overwrite_replaces_every_old_shard(tmp_path: Path, womd_fixture_files: list[Path]) -> None:
    out = tmp_path / "out"
    convert_womd(womd_fixture_files, out)
    convert_womd(womd_fixture_files[:1], out, options=ConversionOptions(fmt="npz", overwrite=True))
    assert [str(p.relative_to(out)) for p in shard_files(out)] == ["samples/part-00000-of-00001.npz"]
    assert sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != "manifest.json") \
        == sorted(v for shard in read_manifest(out)["shards"] for k, v in shard.items() if k.endswith("file")) \
        == ["samples/part-00000-of-00001.npz", "tracks/part-00000-of-00001.parquet"]
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "samples", "tracks"]
    assert read_manifest(out)["format"] == "npz"
    assert read_all(out)["track_id"].shape == (6,)


def test_empty_existing_folder_is_used(tmp_path: Path, womd_fixture_files: list[Path]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    convert_womd(womd_fixture_files, out)
    assert read_manifest(out)["totals"]["scenarios"] == 4


def test_refuses_to_overwrite_a_folder_that_is_not_a_shard_folder(tmp_path: Path,
                                                                  womd_fixture_files: list[Path]) -> None:
    out = tmp_path / "precious"
    out.mkdir()
    (out / "notes.txt").write_text("my thesis")
    with pytest.raises(ConversionError, match=rf"{out}: not a kemp shard folder \(no manifest.json\)"):
        convert_womd(womd_fixture_files, out, options=ConversionOptions(overwrite=True))
    assert [p.name for p in out.iterdir()] == ["notes.txt"]
    assert (out / "notes.txt").read_text() == "my thesis"


def test_output_path_that_is_a_file(tmp_path: Path, womd_fixture_files: list[Path]) -> None:
    out = tmp_path / "file"
    out.write_text("x")
    with pytest.raises(ConversionError, match="exists and is not a folder"):
        convert_womd(womd_fixture_files, out, options=ConversionOptions(overwrite=True))


@pytest.fixture()
def good_then_corrupt(tmp_path: Path, womd_fixture_files: list[Path]) -> list[Path]:
    """Two inputs; the second (in sorted order) has a bad payload CRC in its second record."""
    folder = tmp_path / "inputs"
    folder.mkdir()
    good = folder / "a.tfrecord"
    shutil.copy(womd_fixture_files[0], good)
    data = bytearray(womd_fixture_files[1].read_bytes())
    first = next(read_tfrecord(womd_fixture_files[1]))
    data[len(encode_record(first.payload)) + 100] ^= 0xFF
    bad = folder / "b.tfrecord"
    bad.write_bytes(bytes(data))
    return [good, bad]


def test_failed_conversion_leaves_no_new_folder(tmp_path: Path, good_then_corrupt: list[Path]) -> None:
    out = tmp_path / "new" / "shards"
    with pytest.raises(TFRecordError, match=rf"{good_then_corrupt[1]}: bad payload CRC in record at byte \d+"):
        convert_womd(good_then_corrupt, out)
    assert not out.exists()


def test_failed_conversion_leaves_the_previous_output_untouched(tmp_path: Path, good_then_corrupt: list[Path],
                                                                womd_fixture_files: list[Path]) -> None:
    out = tmp_path / "shards"
    convert_womd(womd_fixture_files, out, options=ConversionOptions(fmt="npz"))
    before = folder_digest(out)
    with pytest.raises(TFRecordError, match="bad payload CRC"):
        convert_womd(good_then_corrupt, out, options=ConversionOptions(overwrite=True))
    assert folder_digest(out) == before  # no staging folder, no temporary file, same shards and manifest
    assert read_all(out)["track_id"].shape == (12,)


def test_failure_on_a_mixed_format_input_is_atomic_too(tmp_path: Path, womd_fixture_files: list[Path],
                                                        real_womd_example: Path) -> None:
    # The second input holds a Scenario after a tf.Example: a format error, not corruption.
    folder = tmp_path / "inputs"
    folder.mkdir()
    shutil.copy(womd_fixture_files[0], folder / "a.tfrecord")
    write_tfrecord(folder / "b.tfrecord", [next(read_tfrecord(real_womd_example)).payload,
                                           next(read_tfrecord(womd_fixture_files[1])).payload])
    with pytest.raises(WomdFormatError, match=r"b\.tfrecord: record 1 is a Scenario but earlier records"):
        convert_womd([folder], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_skip_corrupt_converts_the_rest(tmp_path: Path, good_then_corrupt: list[Path]) -> None:
    summary = convert_womd(good_then_corrupt, tmp_path / "out", options=ConversionOptions(skip_corrupt=True))
    assert summary.skipped_records == 1
    assert summary.scenarios == 3
    manifest = read_manifest(tmp_path / "out")
    assert [s["skipped_records"] for s in manifest["sources"]] == [0, 1]
    assert [s["scenarios"] for s in manifest["shards"]] == [2, 1]
    assert "skipped 1 corrupt record(s)" in summary.describe()


# ---------------------------------------------------------------------------------------------------------
# Reading damaged or foreign folders


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (lambda m: m.update(schema_version=max(SCHEMA_VERSIONS) + 1),
         rf"schema version {max(SCHEMA_VERSIONS) + 1}, this kemp reads versions 2 and 3"),
        (lambda m: m.update(schema_version=3), "map layout 'samples' with schema version 3: not a folder"),
        (lambda m: m.update(map_layout="table"), "map layout 'table' with schema version 2: not a folder"),
        (lambda m: m.update(schema="other-shards"), "schema 'other-shards'"),
        (lambda m: m.pop("schema_version"), "version None"),
        (lambda m: m.update(schema_version=1),
         rf"schema version 1 \(kemp 0\.1;.*this kemp reads version {SCHEMA_VERSION}: convert it with "
         r"`kemp-shards upgrade .* --out NEW_FOLDER`"),
    ],
    ids=["newer-version", "version-3-without-its-layout", "table-layout-at-version-2", "other-schema", "no-version",
         "version-1"],
)
def test_schema_mismatch_is_refused(tmp_path: Path, converted: dict[str, Path], edit, pattern: str) -> None:
    folder = tmp_path / "copy"
    shutil.copytree(converted["parquet"], folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    edit(manifest)
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ShardError, match=pattern):
        read_manifest(folder)
    with pytest.raises(ShardError, match=pattern):
        next(iter_batches(folder))


def test_folder_without_manifest(tmp_path: Path) -> None:
    with pytest.raises(ShardError, match="no manifest.json; not a completed kemp shard folder"):
        read_all(tmp_path)


def test_manifest_that_is_not_json(tmp_path: Path) -> None:
    (tmp_path / "manifest.json").write_text("{truncated")
    with pytest.raises(ShardError, match="manifest.json: not a readable manifest"):
        read_manifest(tmp_path)


def test_missing_shard_file(tmp_path: Path, converted: dict[str, Path]) -> None:
    folder = tmp_path / "copy"
    shutil.copytree(converted["npz"], folder)
    (folder / "samples" / "part-00001-of-00002.npz").unlink()
    with pytest.raises(ShardError, match=r"samples/part-00001-of-00002\.npz: missing \(listed in .*manifest\.json\)"):
        read_all(folder)


# ---------------------------------------------------------------------------------------------------------
# The writer alone


def test_writer_rejects_unknown_format(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="unknown shard format 'csv'"):
        ShardWriter(tmp_path / "x.csv", CONFIG, "csv")


@pytest.mark.parametrize("fmt", FORMATS)
def test_writer_error_leaves_no_file(tmp_path: Path, fmt: str, womd_fixture_files: list[Path]) -> None:
    batch, _ = vectorize_scene(next(read_womd_file(womd_fixture_files[0])).scene, CONFIG)
    path = tmp_path / part_name(0, 1, EXTENSION[fmt])
    with pytest.raises(RuntimeError, match="stop"), ShardWriter(path, CONFIG, fmt) as writer:
        writer.write(batch)
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", FORMATS)
def test_conversion_without_samples(tmp_path: Path, womd_fixture_files: list[Path], fmt: str) -> None:
    # No track of the fixtures is of type UNSET: every shard exists, with no rows.
    config = VectorizeConfig.for_dataset("womd", target_types=(ObjectType.UNSET,))
    summary = convert_womd(womd_fixture_files, tmp_path / "out", config, ConversionOptions(fmt=fmt))
    assert summary.samples == 0 and summary.scenarios == 4
    manifest = read_manifest(tmp_path / "out")
    assert [s["samples"] for s in manifest["shards"]] == [0, 0]
    assert all(p.stat().st_size > 0 for p in shard_files(tmp_path / "out"))
    assert list(iter_batches(tmp_path / "out")) == []
