"""The optional Scene / tracks-table fields the Argoverse adapters fill: validated, and backward compatible."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from kemp_data.av1 import read_av1_file
from kemp_data.scene import MapFeatures, SceneError
from kemp_data.shards.tracks import ScenarioTracks, TracksWriter, read_tracks_file

from _support.av1_reference import tiny_csv_lines, write_lines


@pytest.fixture
def scene(tmp_path: Path):
    return read_av1_file(write_lines(tmp_path / "1.csv", tiny_csv_lines()))


@pytest.mark.parametrize(("change", "message"), [
    ({"track_names": ("a", "b")}, "track_names has 2 entries for 3 tracks"),
    ({"track_names": ("a", "a", "b")}, "track_names are not unique"),
    ({"track_names": ["a", "b", "c"]}, "track_names must be a tuple of str"),
    ({"track_source_types": ("AV",)}, "track_source_types has 1 entries for 3 tracks"),
    ({"track_category": np.zeros(2, np.int8)}, "track_category has 2 entries for 3 tracks"),
    ({"track_category": np.full(3, 7, np.int8)}, "unknown track category code"),
    ({"track_category": np.zeros(3, np.int64)}, "track_category is int64"),
], ids=["short_names", "duplicate_names", "list_names", "short_types", "short_category", "bad_category",
        "category_dtype"])
def test_track_labels_are_validated(scene, change: dict, message: str) -> None:
    with pytest.raises(SceneError, match=message):
        dataclasses.replace(scene, **change)


def test_labels_may_be_absent(scene) -> None:
    bare = dataclasses.replace(scene, track_names=(), track_source_types=(), track_category=np.zeros(0, np.int8))
    assert ScenarioTracks.from_scene(bare).track_name == ()


def test_lane_flags_default_to_zero_and_are_checked() -> None:
    assert MapFeatures.empty().lane_flags.shape == (0,)
    bad = dataclasses.replace(MapFeatures.empty(), lane_flags=np.zeros(1, np.uint8))
    with pytest.raises(SceneError, match="lane_flags"):
        bad.validate("x")


def test_tracks_files_without_the_name_column_still_read(scene, tmp_path: Path) -> None:
    path = tmp_path / "tracks-00000-of-00001.parquet"
    with TracksWriter(path) as w:
        w.write(ScenarioTracks.from_scene(scene))
    (new,) = list(read_tracks_file(path))
    # the OTHERS track (steps 0-4 only) is neither valid now nor a target nor the sdc: not kept
    assert new.track_name == ("00000000-0000-0000-0000-000000000000", "00000000-0000-0000-0000-000000000042")
    old = tmp_path / "old.parquet"
    table = pq.read_table(path)
    pq.write_table(table.drop_columns(["track_name"]), old)  # a file written before the column existed
    (back,) = list(read_tracks_file(old))
    assert back.track_name == () and np.array_equal(back.states, new.states)
