"""AV2 scenario parquet: sparse tracks, type and category mapping, targets, the test split, encodings, and
every bad input refused with one line naming the file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from kemp_data.av2 import Av2FormatError, Av2MapError, parse_scenario_parquet, read_av2_scenario
from kemp_data.av2.adapter import OBJECT_TYPE_MAP
from kemp_data.av2.synthetic import synthetic_map, write_synthetic_scenario
from kemp_data.av2.writer import scenario_table, write_scenario_parquet
from kemp_data.conversion import convert_av2
from kemp_data.scene import ObjectType
from kemp_data.shards.reader import read_all

from _support.av2_reference import straight_track

SID = "00000000-aaaa-bbbb-cccc-000000000001"


def write(folder: Path, table: pa.Table, *, with_map: bool = True) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = write_scenario_parquet(folder / f"scenario_{SID}.parquet", table)
    if with_map:
        synthetic_map(folder / f"log_map_archive_{SID}.json", np.random.default_rng(0), num_lanes=4)
    return path


def basic_tracks():
    return [straight_track("100", range(110), category=3), straight_track("AV", range(110)),
            straight_track("7", [3, 4, 8, 9, 50, 51, 109], object_type="pedestrian", category=0, x0=30.0),
            straight_track("55", range(20, 100), object_type="cyclist", category=2, x0=-20.0)]


def basic_table(**kw) -> pa.Table:
    return scenario_table(SID, basic_tracks(), focal_track_id="100", city="miami", **kw)


def test_sparse_tracks_are_invalid_where_rows_are_missing(tmp_path: Path) -> None:
    write(tmp_path / SID, basic_table())
    scene = read_av2_scenario(tmp_path / SID, targets="scored")
    assert list(scene.track_names) == ["100", "55", "7", "AV"]
    np.testing.assert_array_equal(np.flatnonzero(scene.tracks.valid[2]), [3, 4, 8, 9, 50, 51, 109])
    np.testing.assert_array_equal(np.flatnonzero(scene.tracks.valid[1]), np.arange(20, 100))
    assert np.all(scene.tracks.position[2, 5:8] == 0)
    assert [scene.track_names[i] for i in scene.tracks_to_predict] == ["100", "55"]  # focal, then scored
    assert scene.sdc_index == 3
    # the neighbour row of the sparse pedestrian in the focal track's sample has exactly its steps
    out = tmp_path / "out"
    convert_av2([tmp_path / SID], out)
    data = read_all(out)
    (row,) = np.flatnonzero(data["nbr_track_id"][0] == 2)
    np.testing.assert_array_equal(np.flatnonzero(data["nbr_valid"][0, row]), [3, 4, 8, 9])
    assert data["fut_valid"][0].all() and data["hist_valid"][0].all()


def test_sparse_synthetic_scenarios_round_trip(tmp_path: Path) -> None:
    folder = write_synthetic_scenario(tmp_path, np.random.default_rng(5), sparse_fraction=1.0)
    table = pa.parquet.read_table(next(folder.glob("scenario_*.parquet")))
    scene = read_av2_scenario(folder)
    assert scene.tracks.valid.sum() == table.num_rows
    gaps = [np.any(np.diff(np.flatnonzero(v)) > 1) for v in scene.tracks.valid]
    assert sum(gaps) > 10  # fragments with holes


@pytest.mark.parametrize("av2_type", sorted(OBJECT_TYPE_MAP))
def test_object_types_map_to_the_project_enum(tmp_path: Path, av2_type: str) -> None:
    tracks = basic_tracks()
    tracks[2] = straight_track("7", range(10), object_type=av2_type, category=0)
    write(tmp_path / SID, scenario_table(SID, tracks, focal_track_id="100", city="miami"))
    scene = read_av2_scenario(tmp_path / SID)
    i = scene.track_names.index("7")
    assert scene.track_source_types[i] == av2_type
    want = {"vehicle": ObjectType.VEHICLE, "bus": ObjectType.VEHICLE, "pedestrian": ObjectType.PEDESTRIAN,
            "cyclist": ObjectType.CYCLIST, "motorcyclist": ObjectType.CYCLIST, "unknown": ObjectType.UNSET}
    assert scene.tracks.object_type[i] == want.get(av2_type, ObjectType.OTHER)


def test_categories_are_kept(tmp_path: Path) -> None:
    write(tmp_path / SID, basic_table())
    scene = read_av2_scenario(tmp_path / SID)
    assert scene.track_category.tolist() == [3, 2, 0, 1]


def test_no_av_track_means_no_sdc(tmp_path: Path) -> None:
    tracks = [t for t in basic_tracks() if t.track_id != "AV"]
    write(tmp_path / SID, scenario_table(SID, tracks, focal_track_id="100", city="miami"))
    assert read_av2_scenario(tmp_path / SID).sdc_index == -1


@pytest.mark.parametrize("num_timestamps", [110, 50], ids=["declared_110", "declared_50"])
def test_test_split_has_history_only(tmp_path: Path, num_timestamps: int) -> None:
    tracks = [straight_track(t.track_id, [s for s in t.timesteps if s < 50], object_type=t.object_type,
                             category=t.category) for t in basic_tracks()]
    write(tmp_path / SID, scenario_table(SID, tracks, focal_track_id="100", city="miami",
                                         num_timestamps=num_timestamps))
    scene = read_av2_scenario(tmp_path / SID)
    assert scene.tracks.num_steps == num_timestamps and scene.current_index == 49
    out = tmp_path / "out"
    convert_av2([tmp_path], out)
    data = read_all(out)
    assert data["hist_valid"].all() and not data["fut_valid"].any() and data["fut_xy"].shape == (1, 60, 2)


def test_float_and_int_timestamps_read_alike(tmp_path: Path) -> None:
    write(tmp_path / "a" / SID, basic_table())
    write(tmp_path / "b" / SID, basic_table(timestamps_as_float=True))
    a = parse_scenario_parquet(tmp_path / "a" / SID / f"scenario_{SID}.parquet")
    b = parse_scenario_parquet(tmp_path / "b" / SID / f"scenario_{SID}.parquet")
    np.testing.assert_array_equal(a.timestamps_s, b.timestamps_s)
    np.testing.assert_allclose(np.diff(a.timestamps_s), 0.1, atol=1e-6)


def test_dictionary_encoded_strings_and_row_order(tmp_path: Path) -> None:
    table = basic_table()
    for name in ("track_id", "object_type", "city"):
        i = table.schema.get_field_index(name)
        table = table.set_column(i, name, pc.dictionary_encode(table.column(name)))
    table = table.take(np.random.default_rng(0).permutation(table.num_rows))  # rows in any order
    write(tmp_path / "d" / SID, table)
    write(tmp_path / "p" / SID, basic_table())
    d, p = read_av2_scenario(tmp_path / "d" / SID), read_av2_scenario(tmp_path / "p" / SID)
    assert d.track_names == p.track_names
    for name in ("position", "heading", "velocity", "valid", "object_type"):
        np.testing.assert_array_equal(getattr(d.tracks, name), getattr(p.tracks, name))


def _set(table: pa.Table, name: str, values) -> pa.Table:
    i = table.schema.get_field_index(name)
    return table.set_column(i, name, pa.array(values) if not isinstance(values, pa.Array) else values)


def _edit_row(name: str, row: int, value):
    def f(t: pa.Table) -> pa.Table:
        v = t.column(name).to_pylist()
        v[row] = value
        return _set(t, name, pa.array(v, t.schema.field(name).type))
    return f


BAD = [
    ("missing_column", lambda t: t.drop_columns(["heading"]), r"missing column\(s\) heading"),
    ("text_positions", lambda t: _set(t, "position_x", [str(x) for x in t.column("position_x").to_pylist()]),
     "column position_x is string, expected number"),
    ("float_timestep", lambda t: _set(t, "timestep", [float(x) for x in t.column("timestep").to_pylist()]),
     "column timestep is double, expected integer"),
    ("null_track_id", _edit_row("track_id", 5, None), "column track_id has 1 null value"),
    ("nan_position", _edit_row("position_y", 120, float("nan")), "track 55 has position_y = nan at timestep 30"),
    ("inf_velocity", _edit_row("velocity_x", 3, float("inf")), "track 100 has velocity_x = inf at timestep 3"),
    ("duplicate_row", lambda t: pa.concat_tables([t, t.slice(7, 1)]), "track 100 has 2 rows at timestep 7"),
    ("timestep_out_of_range", _edit_row("timestep", 0, 110), r"track 100 has timestep 110 outside 0\.\.109"),
    ("unknown_type", _edit_row("object_type", 0, "truck"), "track 100 has object_type 'truck', not an AV2 ObjectType"),
    ("bad_category", _edit_row("object_category", 0, 9), "track 100 has object_category 9, not a TrackCategory"),
    ("two_cities", _edit_row("city", 0, "austin"), "column city is not constant within the scenario"),
    ("focal_absent", lambda t: _set(t, "focal_track_id", ["999"] * t.num_rows), "focal_track_id '999' has no rows"),
    ("short_scenario", lambda t: _set(t, "num_timestamps", [40] * t.num_rows), "num_timestamps is 40"),
    ("no_rows", lambda t: t.slice(0, 0), "no rows"),
]


@pytest.mark.parametrize(("edit", "message"), [(e, m) for _, e, m in BAD], ids=[n for n, _, _ in BAD])
def test_bad_parquet_is_refused_naming_the_file(tmp_path: Path, edit, message: str) -> None:
    path = write(tmp_path / SID, edit(basic_table()))
    with pytest.raises(Av2FormatError, match=rf"^{re.escape(str(path))}: .*{message}") as info:
        read_av2_scenario(tmp_path / SID)
    assert "\n" not in str(info.value)
    out = tmp_path / "out"
    with pytest.raises(Av2FormatError, match=re.escape(str(path))):
        convert_av2([tmp_path / SID], out)
    assert not out.exists()


@pytest.mark.parametrize("damage", ["random_bytes", "truncated", "empty"])
def test_corrupt_parquet_is_refused_naming_the_file(tmp_path: Path, damage: str) -> None:
    path = write(tmp_path / SID, basic_table())
    data = path.read_bytes()
    path.write_bytes({"random_bytes": np.random.default_rng(0).bytes(len(data)), "truncated": data[: len(data) // 2],
                      "empty": b""}[damage])
    want = "empty file" if damage == "empty" else "not a readable parquet file"
    with pytest.raises(Av2FormatError, match=rf"^{re.escape(str(path))}: {want}"):
        read_av2_scenario(path)


def test_missing_map_json_names_the_folder(tmp_path: Path) -> None:
    write(tmp_path / SID, basic_table(), with_map=False)
    with pytest.raises(Av2MapError, match=rf"^{re.escape(str(tmp_path / SID))}: no map JSON .*"
                                          rf"log_map_archive_{SID}\.json"):
        convert_av2([tmp_path / SID], tmp_path / "out")
    assert not (tmp_path / "out").exists()


def test_bad_map_json_names_the_json(tmp_path: Path) -> None:
    write(tmp_path / SID, basic_table(), with_map=False)
    bad = tmp_path / SID / f"log_map_archive_{SID}.json"
    bad.write_text("{")
    with pytest.raises(Av2MapError, match=rf"^{re.escape(str(bad))}: not valid JSON"):
        read_av2_scenario(tmp_path / SID)
