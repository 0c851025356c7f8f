"""The ground-truth tracks tables: exact round trips in both file formats, and files of the first layout (one
float64 `states` column) still read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kemp_data.shards.manifest import tracks_file
from kemp_data.shards.tracks import SCHEMA, ScenarioTracks, TracksWriter, read_tracks_file
from kemp_data.womd.adapter import read_womd_file


@pytest.fixture(scope="module")
def tracks(womd_fixture_files: list[Path]) -> list[ScenarioTracks]:
    return [ScenarioTracks.from_scene(r.scene) for f in womd_fixture_files for r in read_womd_file(f)]


def _assert_same(got: list[ScenarioTracks], want: list[ScenarioTracks]) -> None:
    assert len(got) == len(want) > 0
    for g, w in zip(got, want, strict=True):
        for name in ("track_id", "object_type", "states", "valid", "tracks_to_predict", "difficulty"):
            a, b = getattr(g, name), getattr(w, name)
            assert a.dtype == b.dtype and a.shape == b.shape, name
            np.testing.assert_array_equal(a, b, err_msg=name)
        assert (g.dataset, g.scenario_id, g.current_index, g.sdc_index, g.track_name) == \
            (w.dataset, w.scenario_id, w.current_index, w.sdc_index, w.track_name)


@pytest.mark.parametrize("suffix", [".parquet", ".arrow"])
def test_round_trip_is_exact(tracks: list[ScenarioTracks], tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"part-00000-of-00001{suffix}"
    with TracksWriter(path) as w:
        for st in tracks:
            w.write(st)
    _assert_same(list(read_tracks_file(path)), tracks)
    # x, y float64 (world positions keep their precision), the other five features float32 as in the Scene
    schema = pq.read_schema(path) if suffix == ".parquet" else pa.ipc.open_file(path).schema
    assert schema.field("states_xy").type.value_type == pa.float64()
    assert schema.field("states_f32").type.value_type == pa.float32()
    assert schema.metadata[b"kemp_tracks_layout"] == b"2"


def test_first_layout_still_reads(tracks: list[ScenarioTracks], tmp_path: Path) -> None:
    new = tmp_path / "part-00000-of-00001.parquet"
    with TracksWriter(new) as w:
        for st in tracks:
            w.write(st)
    table = pq.read_table(new)
    states = pa.array([st.states.reshape(-1) for st in tracks], pa.list_(pa.float64()))
    old_table = table.drop_columns(["states_xy", "states_f32"]).add_column(7, "states", states)
    old = tmp_path / "old.parquet"
    pq.write_table(old_table.replace_schema_metadata({"kemp_table": "scenario-tracks"}), old)
    _assert_same(list(read_tracks_file(old)), tracks)


def test_a_failed_write_leaves_nothing(tracks: list[ScenarioTracks], tmp_path: Path) -> None:
    path = tmp_path / "part-00000-of-00001.arrow"
    with pytest.raises(RuntimeError, match="stop"), TracksWriter(path) as w:
        w.write(tracks[0])
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []


def test_tracks_file_names_follow_the_shard_format() -> None:
    assert tracks_file(3, 16, "parquet") == "tracks/part-00003-of-00016.parquet"
    assert tracks_file(3, 16, "npz") == "tracks/part-00003-of-00016.parquet"
    assert tracks_file(3, 16, "arrow") == "tracks/part-00003-of-00016.arrow"
    assert SCHEMA.field("states_xy").metadata[b"features"] == b"x,y"


@pytest.mark.parametrize("suffix", [".parquet", ".arrow"])
def test_writing_a_scene_is_writing_its_tracks(womd_fixture_files: list[Path], tmp_path: Path, suffix: str) -> None:
    """TracksWriter.write_scene (the converters' path) writes the bytes write(ScenarioTracks.from_scene) does."""
    scenes = [r.scene for f in womd_fixture_files for r in read_womd_file(f)]
    a, b = tmp_path / f"a{suffix}", tmp_path / f"b{suffix}"
    with TracksWriter(a) as wa, TracksWriter(b) as wb:
        for scene in scenes:
            wa.write_scene(scene)
            wb.write(ScenarioTracks.from_scene(scene))
    assert a.read_bytes() == b.read_bytes()
