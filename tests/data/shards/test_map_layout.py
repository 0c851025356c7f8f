"""`--map-layout table` (schema version 3): each scenario's map segments once in maps/, the samples holding the
rows they use. kemp's readers, `kemp-shards` and the torch loader give exactly what the per-sample layout gives;
the folder is checked, deterministic and smaller; what it cannot do is refused in one line."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pytest

from kemp_data.conversion import ConversionError, ConversionOptions, convert_womd
from kemp_data.shards import folder as F
from kemp_data.shards.manifest import ShardError, read_manifest
from kemp_data.shards.reader import file_rows, iter_batches, iter_scenes_stored, read_all
from kemp_data.shards.schema import TABLE_SCHEMA_VERSION
from kemp_data.shards.tracks import iter_scenario_tracks
from kemp_data.shards.writer import repeated_strings
from kemp_data.vectorize.columns import COLUMNS, PER_SAMPLE_MAP, SEGMENT_COLUMNS
from kemp_data.vectorize.config import VectorizeConfig

BIN = Path(sys.executable).parent
ALL = VectorizeConfig.for_dataset("womd", targets="all")
FORMATS = ("parquet", "arrow")


def cli(tool: str, *args: object, check: bool = True) -> subprocess.CompletedProcess[str]:
    proc = subprocess.run([str(BIN / tool), *map(str, args)], capture_output=True, text=True, timeout=300)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory, womd_fixture_files: list[Path]) -> dict[str, Path]:
    """The fixtures (every agent valid now a target) in both layouts and both formats; each file alone too
    (table layout, for merge)."""
    root = tmp_path_factory.mktemp("map-layout")
    out = {}
    for fmt in FORMATS:
        for layout in ("samples", "table"):
            out[f"{layout}-{fmt}"] = root / f"{layout}-{fmt}"
            convert_womd(womd_fixture_files, out[f"{layout}-{fmt}"], ALL,
                         ConversionOptions(fmt=fmt, map_layout=layout))
        for i, f in enumerate(womd_fixture_files):
            for layout in ("samples", "table"):
                out[f"file{i}-{layout}-{fmt}"] = root / f"file{i}-{layout}-{fmt}"
                convert_womd([f], out[f"file{i}-{layout}-{fmt}"], ALL, ConversionOptions(fmt=fmt, map_layout=layout))
    return out


def assert_same(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> None:
    assert list(got) == list(want)
    for k, w in want.items():
        assert got[k].dtype == w.dtype and got[k].shape == w.shape, k
        if w.dtype == object:
            assert (got[k] == w).all(), k
        else:
            assert got[k].tobytes() == w.tobytes(), k


def assert_same_tracks(a: Path, b: Path) -> None:
    ta, tb = list(iter_scenario_tracks(a)), list(iter_scenario_tracks(b))
    assert [t.scenario_id for t in ta] == [t.scenario_id for t in tb]
    for x, y in zip(ta, tb, strict=True):
        np.testing.assert_array_equal(x.states, y.states)
        np.testing.assert_array_equal(x.tracks_to_predict, y.tracks_to_predict)


@pytest.mark.parametrize("fmt", FORMATS)
def test_table_layout_reads_as_the_per_sample_layout(folders: dict[str, Path], fmt: str) -> None:
    flat, table = folders[f"samples-{fmt}"], folders[f"table-{fmt}"]
    want = read_all(flat)
    assert len(want["track_id"]) > 50 and want["map_valid"].any()
    assert_same(read_all(table), want)
    for columns in (["map_xy", "track_id"], ["track_id"], list(PER_SAMPLE_MAP), ["map_dir", "origin_x", "nope"],
                    ["nope"]):
        for size in (1, 7, 1000):
            got = list(iter_batches(table, size, columns))
            ref = list(iter_batches(flat, size, columns))
            assert len(got) == len(ref)
            for g, r in zip(got, ref, strict=True):
                assert_same(g, r)
    for cut in (0, 16):  # the nearest segments only: the table layout computes only those
        for g, r in zip(iter_batches(table, 64, map_segments=cut), iter_batches(flat, 64, map_segments=cut),
                        strict=True):
            assert g["map_xy"].shape[1] == cut
            assert_same(g, r)
    assert_same_tracks(flat, table)
    # the stored rows can be asked for by name
    rows = read_all(table, ["map_segment"])["map_segment"]
    assert rows.dtype == np.int32 and rows.shape == (len(want["track_id"]), ALL.max_polylines)


@pytest.mark.parametrize("fmt", FORMATS)
def test_table_layout_folder_is_checked_and_smaller(folders: dict[str, Path], fmt: str) -> None:
    flat, table = folders[f"samples-{fmt}"], folders[f"table-{fmt}"]
    m = read_manifest(table)
    assert m["schema_version"] == TABLE_SCHEMA_VERSION and m["map_layout"] == "table"
    assert sorted(p.name for p in table.iterdir()) == ["manifest.json", "maps", "samples", "tracks"]
    for shard in m["shards"]:
        assert shard["maps_file"] == "maps/" + Path(shard["file"]).name
        assert file_rows(table / shard["maps_file"]) == shard["maps_rows"] > 0
    assert F.verify(table) == []
    assert cli("kemp-shards", "verify", table).stdout.strip() == \
        f"{table}: ok ({3 * len(m['shards'])} file(s) match the manifest)"
    # the samples table lacks the map arrays; the maps table is one table of SEGMENT_COLUMNS for table tools
    samples = ds.dataset(table / "samples", format="ipc" if fmt == "arrow" else "parquet")
    assert "map_segment" in samples.schema.names and not set(PER_SAMPLE_MAP) & set(samples.schema.names)
    maps = ds.dataset(table / "maps", format="ipc" if fmt == "arrow" else "parquet")
    assert maps.schema.names == list(SEGMENT_COLUMNS)
    assert maps.count_rows() == sum(s["maps_rows"] for s in m["shards"])
    info = json.loads(cli("kemp-shards", "info", table, "--json", "-").stdout)
    assert info["map_layout"] == "table" and info["map_segments"] == maps.count_rows()
    assert info["bytes"]["total"] == info["bytes"]["samples"] + info["bytes"]["tracks"] + info["bytes"]["maps"]
    text = cli("kemp-shards", "info", table).stdout
    assert f"map layout table: {maps.count_rows():,} map segments in maps/" in text
    assert f"maps {info['bytes']['maps']:,})" in text and "schema version 3" in text
    assert "map layout samples: the map in every sample" in cli("kemp-shards", "info", flat).stdout
    flat_info = F.describe(flat)
    assert flat_info["map_layout"] == "samples"
    # every target of a scene shares its segments: with all agents as targets the samples and maps take less than
    # half the per-sample layout's samples
    assert info["bytes"]["samples"] + info["bytes"]["maps"] < flat_info["bytes"]["samples"] / 2


def test_table_layout_is_byte_deterministic(folders: dict[str, Path], womd_fixture_files: list[Path],
                                            tmp_path: Path) -> None:
    convert_womd(womd_fixture_files, tmp_path / "again", ALL, ConversionOptions(fmt="parquet", map_layout="table"))
    for sub in ("samples", "maps", "tracks"):
        for path in sorted((folders["table-parquet"] / sub).iterdir()):
            assert (tmp_path / "again" / sub / path.name).read_bytes() == path.read_bytes(), path
    # a resumed run of the finished folder checks every file, the maps too, and converts nothing
    again = convert_womd(womd_fixture_files, tmp_path / "again", ALL,
                         ConversionOptions(fmt="parquet", map_layout="table", resume=True))
    assert again.already_complete and all(s.maps_file for s in again.sources)
    shard = read_manifest(tmp_path / "again")["shards"][0]
    path = tmp_path / "again" / shard["maps_file"]
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(ConversionError, match=str(path)):
        convert_womd(womd_fixture_files, tmp_path / "again", ALL,
                     ConversionOptions(fmt="parquet", map_layout="table", resume=True))


@pytest.mark.parametrize("fmt", FORMATS)
def test_a_damaged_map_table_is_named(folders: dict[str, Path], tmp_path: Path, fmt: str) -> None:
    folder = tmp_path / "copy"
    shutil.copytree(folders[f"table-{fmt}"], folder)
    shard = read_manifest(folder)["shards"][0]
    path = folder / shard["maps_file"]
    data = bytearray(path.read_bytes())
    data[len(data) // 3] ^= 0x01
    path.write_bytes(bytes(data))
    problems = F.verify(folder)
    assert len(problems) == 1 and problems[0].startswith(f"{path}: damaged: CRC-32C")
    with pytest.raises(ShardError, match=f"{path}: damaged"):
        read_all(folder)
    # columns that need no map never open it
    assert len(read_all(folder, ["track_id", "hist_xy"])["track_id"]) == read_manifest(folder)["totals"]["samples"]
    path.unlink()
    assert any(p.startswith(f"{path}: missing") for p in F.verify(folder))
    # a maps/ part file the manifest does not list is found
    shutil.copyfile(folder / shard["file"], folder / "maps" / "part-00009-of-00009.parquet")
    assert any("not listed in the manifest" in p for p in F.verify(folder))


@pytest.mark.parametrize("fmt", FORMATS)
def test_kemp_shards_on_table_folders_gives_what_it_gives_per_sample(folders: dict[str, Path], tmp_path: Path,
                                                                      fmt: str) -> None:
    runs = iter(range(100))

    def both(*args: object) -> tuple[Path, Path]:
        outs = []
        run = next(runs)
        for layout in ("samples", "table"):
            dst = tmp_path / f"{args[0]}{run}-{layout}"
            named = [folders[a.format(layout=layout)] if isinstance(a, str) and "{layout}" in a else a for a in args]
            cli("kemp-shards", *named, "--out", dst)
            outs.append(dst)
        return outs[0], outs[1]

    results = [
        both("merge", "file0-{layout}-" + fmt, "file1-{layout}-" + fmt),
        both("filter", "{layout}-" + fmt, "--type", "vehicle"),
        both("filter", "{layout}-" + fmt, "--scenario-id", read_all(folders[f"samples-{fmt}"], ["scenario_id"])
             ["scenario_id"][0]),
    ]
    split = both("split", "{layout}-" + fmt, "--fraction", "0.5", "--seed", "1")
    results += [(split[0] / part, split[1] / part) for part in ("train", "val")]
    for flat, table in results:
        m = read_manifest(table)
        assert m["map_layout"] == "table" and m["schema_version"] == TABLE_SCHEMA_VERSION, table
        assert F.verify(table) == [], table
        assert_same(read_all(table), read_all(flat))
        assert_same_tracks(flat, table)
        # the map tables hold only segments the kept samples use, each scene's rows numbered from 0
        for i in range(len(m["shards"])):
            for samples, segments in iter_scenes_stored(table, i):
                rows = samples["map_segment"]
                assert (segments["segment"] == np.arange(len(segments["segment"]))).all()
                assert set(np.unique(rows[rows >= 0]).tolist()) == set(range(len(segments["segment"])))


def test_refusals(folders: dict[str, Path], tmp_path: Path, womd_fixture_files: list[Path]) -> None:
    proc = cli("kemp-shards", "merge", folders["file0-samples-parquet"], folders["file1-table-parquet"], "--out",
               tmp_path / "m", check=False)
    assert proc.returncode == 1 and "map_layout differs" in proc.stderr and len(proc.stderr.splitlines()) == 1
    with pytest.raises(ConversionError, match="--map-layout table needs --format parquet or arrow"):
        ConversionOptions(fmt="npz", map_layout="table")
    proc = cli("kemp-preprocess", "womd", womd_fixture_files[0], "--out", tmp_path / "n", "--format", "npz",
               "--map-layout", "table", check=False)
    assert proc.returncode != 0 and "--map-layout table needs --format parquet or arrow" in proc.stderr
    assert not (tmp_path / "n").exists()
    # an older kemp (one that reads version 2 only) refuses these folders by their schema version; this one
    # refuses a samples file of the other layout put in place of the right one
    folder = tmp_path / "swapped"
    shutil.copytree(folders["table-parquet"], folder)
    shard = read_manifest(folder)["shards"][0]
    shutil.copyfile(folders["samples-parquet"] / shard["file"], folder / shard["file"])
    with pytest.raises(ShardError, match="version '2', this kemp reads 'kemp-shards' version 3"):
        list(iter_batches(folder, 10, verify="none"))


@pytest.mark.parametrize("fmt", FORMATS)
def test_torch_loader_batches_are_the_same(folders: dict[str, Path], fmt: str) -> None:
    pytest.importorskip("torch")
    from kemp_model.data import ShardDataset

    for shuffle, segments in ((False, None), (True, 64)):
        flat = ShardDataset([folders[f"samples-{fmt}"]], 16, shuffle=shuffle, seed=4, max_map_segments=segments)
        table = ShardDataset([folders[f"table-{fmt}"]], 16, shuffle=shuffle, seed=4, max_map_segments=segments)
        for epoch in (0, 1):  # the second epoch reads with the CRC already checked (verify="size")
            flat.set_epoch(epoch)
            table.set_epoch(epoch)
            for flat_batch, table_batch in zip(flat, table, strict=True):
                assert list(flat_batch) == list(table_batch)
                for k, v in flat_batch.items():
                    assert (v == table_batch[k]).all() if not hasattr(v, "dtype") or v.dtype == object else \
                        v.numpy().tobytes() == table_batch[k].numpy().tobytes(), k


def test_columns_documented_for_both_layouts() -> None:
    from kemp_data.shards.schema import arrow_schema, maps_schema

    table = arrow_schema(ALL, "table")
    assert [n for n in COLUMNS if n not in PER_SAMPLE_MAP] == [n for n in table.names if n != "map_segment"]
    assert table.metadata[b"kemp_map_layout"] == b"table"
    assert maps_schema(ALL).metadata[b"kemp_table"] == b"maps"


def test_the_docs_share_of_the_map_in_a_sample() -> None:
    """docs/shards.md#map-layout: the five map columns are 89 of the 113 kB of a sample's arrays (WOMD defaults)."""
    from kemp_data.shards.schema import columns

    from _support.paths import REPO_ROOT

    sizes = {n: np.dtype(d).itemsize * int(np.prod(s)) for n, (d, s) in
             columns(VectorizeConfig.for_dataset("womd")).items() if d.kind != "U"}
    total, mapped = sum(sizes.values()), sum(sizes[n] for n in PER_SAMPLE_MAP)
    claim = f"the five map columns are {mapped / 1e3:.0f} of the\n{total / 1e3:.0f} kB of a sample's arrays " \
            f"({100 * mapped / total:.0f}%)"
    assert claim in (REPO_ROOT / "docs" / "shards.md").read_text()


def test_argoverse_2_real_scenario_in_both_layouts(tmp_path: Path) -> None:
    """av2-api's real test scenario (map from its JSON), its scored tracks as targets: the same arrays from both
    layouts."""
    from kemp_data.conversion import convert_av2

    from _support.paths import shared_data_dir

    src = shared_data_dir() / "av2"
    if not src.is_dir():
        pytest.skip(f"{src}: the shared data's real Argoverse 2 scenario is not here")
    for layout in ("samples", "table"):
        convert_av2([src], tmp_path / layout, targets="scored", options=ConversionOptions(map_layout=layout))
    want = read_all(tmp_path / "samples")
    assert len(want["track_id"]) > 1 and want["map_valid"].any()
    assert_same(read_all(tmp_path / "table"), want)
    assert F.verify(tmp_path / "table") == []


@pytest.fixture(scope="module")
def many_groups(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Shards of several row groups: 12 synthetic scenarios (every agent a target), two of them sharing an id and
    written one after the other, in both layouts and formats."""
    from kemp_data.womd.synthetic import write_synthetic_file

    root = tmp_path_factory.mktemp("many-groups")
    src = root / "many.tfrecord"
    write_synthetic_file(src, [7, 7, *range(20, 30)], num_tracks=30, num_map_points=2_000, num_to_predict=4)
    out = {}
    for fmt in FORMATS:
        for layout in ("samples", "table"):
            out[f"{layout}-{fmt}"] = root / f"{layout}-{fmt}"
            convert_womd([src], out[f"{layout}-{fmt}"], ALL, ConversionOptions(fmt=fmt, map_layout=layout))
    return out


@pytest.mark.parametrize("fmt", FORMATS)
def test_several_row_groups_and_a_repeated_id(many_groups: dict[str, Path], fmt: str) -> None:
    flat, table = many_groups[f"samples-{fmt}"], many_groups[f"table-{fmt}"]
    shard = read_manifest(table)["shards"][0]
    if fmt == "parquet":
        import pyarrow.parquet as pq

        groups = [pq.ParquetFile(table / f).num_row_groups for f in (shard["file"], shard["maps_file"])]
    else:
        import pyarrow.ipc as ipc

        groups = [ipc.open_file(table / f).num_record_batches for f in (shard["file"], shard["maps_file"])]
    assert groups[0] == groups[1] >= 2
    want = read_all(flat)
    ids = [st.scenario_id for st in iter_scenario_tracks(flat)]
    repeated = ids[0]
    assert ids[:2] == [repeated, repeated] and ids.count(repeated) == 2  # the first two scenes share their id
    assert_same(read_all(table), want)
    for size in (1, 50, 129, 1000):
        for cut in (None, 0, 3):
            for g, r in zip(iter_batches(table, size, map_segments=cut), iter_batches(flat, size, map_segments=cut),
                            strict=True):
                assert_same(g, r)
    # the scenes as stored: each scene's own rows, numbered from 0, the two scenes of id 7 apart
    scenes = [(samples["scenario_id"][0], len(segments["segment"])) for samples, segments in
              iter_scenes_stored(table, 0)]
    assert [sid for sid, _ in scenes].count(repeated) == 2 and len(scenes) == 12
    for samples, segments in iter_scenes_stored(table, 0):
        assert (segments["segment"] == np.arange(len(segments["segment"]))).all()
        assert (segments["scenario_id"] == samples["scenario_id"][0]).all()


def _rewrite_arrow(path: Path, column: str, edit) -> None:
    """Rewrite an Arrow IPC file with one column changed by `edit(numpy array)` (schema and metadata kept)."""
    import pyarrow as pa
    import pyarrow.ipc as ipc

    with pa.memory_map(str(path)) as source:
        reader = ipc.open_file(source)
        batches = [reader.get_batch(i) for i in range(reader.num_record_batches)]
        schema = reader.schema
    out = []
    for b in batches:
        col = b.column(column)
        flat = col.flatten().to_numpy().copy()
        edit(flat)
        arrays = [pa.FixedSizeListArray.from_arrays(pa.array(flat, col.type.value_type), type=col.type)
                  if name == column else b.column(name) for name in schema.names]
        out.append(pa.RecordBatch.from_arrays(arrays, schema=schema))
    with ipc.new_file(str(path), schema) as writer:
        for b in out:
            writer.write_batch(b)


@pytest.mark.parametrize("verify", ["size", "none"])
def test_a_map_segment_out_of_its_scene_is_an_error_not_a_crash(many_groups: dict[str, Path], tmp_path: Path,
                                                                  verify: str) -> None:
    """Arrow IPC has no page checksums: with the CRC check off, a damaged map_segment must still be refused in one
    line, never read out of bounds (also where a scene has no map rows at all)."""
    for value in (10**6, -5):
        folder = tmp_path / f"bad{value}"
        shutil.copytree(many_groups["table-arrow"], folder)
        shard = read_manifest(folder)["shards"][0]

        def edit(a: np.ndarray, value: int = value) -> None:
            a[3] = value

        _rewrite_arrow(folder / shard["file"], "map_segment", edit)
        size = (folder / shard["file"]).stat().st_size
        m = json.loads((folder / "manifest.json").read_text())
        m["shards"][0]["bytes"] = size
        (folder / "manifest.json").write_text(json.dumps(m))
        with pytest.raises(ShardError, match="map_segment names no row of its scenario's map table"):
            list(iter_batches(folder, 64, verify=verify))


def test_a_file_in_the_wrong_place_is_named(folders: dict[str, Path], tmp_path: Path) -> None:
    for fmt in FORMATS:
        folder = tmp_path / f"swap-{fmt}"
        shutil.copytree(folders[f"table-{fmt}"], folder)
        shard = read_manifest(folder)["shards"][0]
        samples, maps = folder / shard["file"], folder / shard["maps_file"]
        data_s, data_m = samples.read_bytes(), maps.read_bytes()
        maps.write_bytes(data_s)
        with pytest.raises(ShardError, match=f"{maps}: not a map table of map layout 'table'"):
            list(iter_batches(folder, 64, verify="none"))
        maps.write_bytes(data_m)
        samples.write_bytes(data_m)
        with pytest.raises(ShardError, match=f"{samples}: not a samples file of map layout 'table'"):
            list(iter_batches(folder, 64, verify="none"))


def test_a_folder_without_samples(womd_fixture_files: list[Path], tmp_path: Path) -> None:
    """The second fixture file has no cyclist to predict: a table folder of 0 samples reads as empty arrays."""
    config = VectorizeConfig.for_dataset("womd", target_types=(3,))
    convert_womd([womd_fixture_files[1]], tmp_path / "t", config, ConversionOptions(map_layout="table"))
    assert read_manifest(tmp_path / "t")["totals"]["samples"] == 0
    got = read_all(tmp_path / "t", ["map_segment", "map_xy", "track_id"])
    assert got["map_segment"].shape == (0, config.max_polylines) and got["map_segment"].dtype == np.int32
    assert got["map_xy"].shape == (0, config.max_polylines, config.points_per_polyline, 2)
    assert F.verify(tmp_path / "t") == []


def test_the_map_tables_scenario_ids_are_built_as_runs() -> None:
    """The writer builds the map table's scenario_id column from each scene's one id (an Arrow take), and gives
    exactly what converting every element gives, also for empty scenes and for a part of mixed ids."""
    cases = [[np.full(3, "0af3"), np.full(0, "x"), np.full(2, "b")], [], [np.full(0, "x")],
             [np.full(2, "same"), np.array(["mixed", "ids"]), np.full(1, "é")]]
    for parts in cases:
        got = repeated_strings(parts)
        want = pa.array(np.concatenate(parts) if parts else np.zeros(0, str), pa.string())
        assert got.type == pa.string() and got.null_count == 0
        assert got.to_pylist() == want.to_pylist()
