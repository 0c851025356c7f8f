"""The 16 real Argoverse 1 sequences: parsed values against a plain csv-module reading, and the round trip
CSV → shards → world frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kemp_data.av1 import parse_sequence_csv, read_av1_file
from kemp_data.conversion import convert_av1
from kemp_data.scene import ObjectType, TrackCategory
from kemp_data.shards.reader import read_all, read_manifest
from kemp_data.shards.tracks import iter_scenario_tracks
from kemp_data.vectorize.sample import to_world_frame

from _support.av1_reference import first_timestamps_only, reference_rows, reference_times


@pytest.fixture(scope="module")
def converted(real_av1_files: list[Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("av1") / "shards"
    convert_av1([real_av1_files[0].parent], out, targets="all-observed", per_shard=6)
    return out


def test_every_real_sequence_parses_to_the_csv_values(real_av1_files: list[Path]) -> None:
    for path in real_av1_files:
        ref = reference_rows(path)
        scene = read_av1_file(path)
        tr = scene.tracks
        assert scene.dataset == "av1" and scene.scenario_id == path.stem
        assert scene.city in ("MIA", "PIT")
        assert tr.num_steps == 50 and scene.current_index == 19
        np.testing.assert_array_equal(scene.timestamps_s, reference_times(path))  # the real, jittered values
        assert list(scene.track_names) == sorted({k[0] for k in ref})  # lexicographic, np.unique's order
        np.testing.assert_array_equal(tr.ids, np.arange(tr.num_tracks))
        assert tr.valid.sum() == len(ref)
        for (name, step), (x, y, otype) in ref.items():
            i = scene.track_names.index(name)
            assert tr.valid[i, step]
            assert (tr.position[i, step, 0], tr.position[i, step, 1]) == (x, y)  # exact: float64 both ways
            assert scene.track_source_types[i] == otype
        agent = scene.track_source_types.index("AGENT")
        assert scene.tracks_to_predict.tolist() == [agent]
        assert tr.valid[agent].all()  # every real train/val AGENT has 50 rows (spec §1.3)
        assert scene.track_names[scene.sdc_index] == "00000000-0000-0000-0000-000000000000"
        assert scene.track_source_types[scene.sdc_index] == "AV"
        want_type = [ObjectType.UNSET if t == "OTHERS" else ObjectType.VEHICLE for t in scene.track_source_types]
        np.testing.assert_array_equal(tr.object_type, want_type)
        want_cat = [TrackCategory.FOCAL_TRACK if t == "AGENT" else TrackCategory.UNSCORED_TRACK
                    for t in scene.track_source_types]
        np.testing.assert_array_equal(scene.track_category, want_cat)
        assert scene.map.num_features == 0


def test_all_observed_targets_are_the_agent_then_the_fully_observed_tracks(real_av1_files: list[Path]) -> None:
    for path in real_av1_files:
        scene = read_av1_file(path, targets="all-observed")
        agent = scene.track_source_types.index("AGENT")
        full = [i for i in range(scene.tracks.num_tracks) if scene.tracks.valid[i, :20].all() and i != agent]
        assert scene.tracks_to_predict.tolist() == [agent, *full]


def test_round_trip_shards_to_world_equals_the_csv(converted: Path, real_av1_files: list[Path]) -> None:
    data = read_all(converted)
    refs = {p.stem: reference_rows(p) for p in real_av1_files}
    names = {p.stem: sorted({k[0] for k in refs[p.stem]}) for p in real_av1_files}
    assert set(data["scenario_id"]) == set(refs)
    for k in range(len(data["track_id"])):
        sid = data["scenario_id"][k]
        name = names[sid][data["track_id"][k]]  # the int64 id is the index in lexicographic TRACK_ID order
        origin = np.array([data["origin_x"][k], data["origin_y"][k]])
        for prefix, steps in (("hist", range(0, 20)), ("fut", range(20, 50))):
            world = to_world_frame(data[f"{prefix}_xy"][k].astype(np.float64), origin, data["origin_heading"][k])
            for j, step in enumerate(steps):
                row = refs[sid].get((name, step))
                assert bool(data[f"{prefix}_valid"][k, j]) == (row is not None), (sid, name, step)
                if row is not None:
                    assert np.hypot(world[j, 0] - row[0], world[j, 1] - row[1]) < 1e-3, (sid, name, step)
        # the frame is the target's own position and derived heading now
        assert np.allclose(data["hist_xy"][k, -1], 0.0, atol=1e-6)
        assert abs(data["hist_heading"][k, -1]) < 1e-6
    assert len(data["track_id"]) == sum(len(read_av1_file(p, targets="all-observed").tracks_to_predict)
                                        for p in real_av1_files)


def test_neighbours_round_trip_too(converted: Path, real_av1_files: list[Path]) -> None:
    data = read_all(converted, columns=["scenario_id", "origin_x", "origin_y", "origin_heading", "nbr_track_id",
                                        "nbr_xy", "nbr_valid"])
    refs = {p.stem: reference_rows(p) for p in real_av1_files}
    names = {sid: sorted({k[0] for k in ref}) for sid, ref in refs.items()}
    checked = 0
    for k in range(0, len(data["scenario_id"]), 7):
        sid = data["scenario_id"][k]
        origin = np.array([data["origin_x"][k], data["origin_y"][k]])
        for n, tid in enumerate(data["nbr_track_id"][k]):
            if tid < 0:
                continue
            world = to_world_frame(data["nbr_xy"][k, n].astype(np.float64), origin, data["origin_heading"][k])
            for step in range(20):
                row = refs[sid].get((names[sid][tid], step))
                assert bool(data["nbr_valid"][k, n, step]) == (row is not None)
                if row is not None:
                    assert np.hypot(world[step, 0] - row[0], world[step, 1] - row[1]) < 1e-3
                    checked += 1
    assert checked > 1000


def test_ground_truth_tracks_carry_the_track_id_strings(converted: Path, real_av1_files: list[Path]) -> None:
    refs = {p.stem: reference_rows(p) for p in real_av1_files}
    seen = set()
    for st in iter_scenario_tracks(converted):
        seen.add(st.scenario_id)
        names = sorted({k[0] for k in refs[st.scenario_id]})
        assert st.dataset == "av1" and len(st.track_name) == len(st.track_id)
        assert list(st.track_name) == [names[i] for i in st.track_id]
        for a, name in enumerate(st.track_name):
            for step in range(50):
                row = refs[st.scenario_id].get((name, step))
                assert bool(st.valid[a, step]) == (row is not None)
                if row is not None:  # float32 world coordinates: ~0.25 mm at 4 km
                    assert abs(st.states[a, step, 0] - row[0]) < 1e-3 and abs(st.states[a, step, 1] - row[1]) < 1e-3
    assert seen == set(refs)


def test_manifest_groups_sequences_into_shards(converted: Path, real_av1_files: list[Path]) -> None:
    m = read_manifest(converted)
    assert m["dataset"] == "av1"
    assert [s["path"] for s in m["sources"]] == [str(p) for p in real_av1_files]  # sorted, every CSV listed
    assert [s["num_sources"] for s in m["shards"]] == [6, 6, 4]
    assert [s["source"] for s in m["shards"]] == [0, 6, 12]
    assert sum(s["scenarios"] for s in m["shards"]) == 16
    assert m["av1"]["targets"] == "all-observed" and m["av1"]["map_dir"] is None


def test_test_split_version_gives_the_same_history(real_av1_files: list[Path], tmp_path: Path) -> None:
    """A sequence cut to its first 20 timestamps (the test split's form) gives the same scene history."""
    for path in real_av1_files[:6]:
        cut = first_timestamps_only(path, tmp_path / path.name)
        full, test = read_av1_file(path, targets="all-observed"), read_av1_file(cut, targets="all-observed")
        seq = parse_sequence_csv(cut)
        assert test.tracks.num_steps == 20 and test.current_index == 19 and seq.timestamps_s.shape == (20,)
        assert set(test.track_names) <= set(full.track_names)
        rows = [full.track_names.index(n) for n in test.track_names]
        for name in ("position", "heading", "velocity", "valid"):
            np.testing.assert_array_equal(getattr(test.tracks, name), getattr(full.tracks, name)[rows, :20], name)
        assert [test.track_names[i] for i in test.tracks_to_predict] == \
            [full.track_names[i] for i in full.tracks_to_predict]
