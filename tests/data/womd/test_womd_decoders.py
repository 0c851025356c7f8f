"""The two WOMD decoders (numba wire format, protobuf objects) agree field by field, and the real scenario
has the facts of WOMD spec §13.4."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kemp_data.scene import MapKind, ObjectType, Scene
from kemp_data.womd.adapter import decode_scenario, read_womd_file
from kemp_data.womd.synthetic import make_scenario

from _support.scene_compare import assert_scenes_equal, scene_differences

# ---------------------------------------------------------------------------------------------------------
# The real scenario: spec §13.4


def test_real_scenario_decoders_identical(real_case) -> None:
    assert_scenes_equal(real_case.scene, real_case.scene_protobuf)


def test_real_scenario_identity(real_case) -> None:
    scene: Scene = real_case.scene
    assert scene.dataset == "womd"
    assert scene.scenario_id == "637f20cafde22ff8"
    assert scene.current_index == 10
    assert scene.timestamps_s.shape == (91,)
    assert scene.timestamps_s[0] == 0.0
    assert scene.timestamps_s[1] == pytest.approx(0.10002, abs=1e-5)
    assert scene.timestamps_s[-1] == pytest.approx(9.00004, abs=1e-5)
    assert len(scene.objects_of_interest) == 0


def test_real_scenario_tracks(real_case) -> None:
    tracks = real_case.scene.tracks
    assert tracks.num_tracks == 83
    assert tracks.num_steps == 91
    types = tracks.object_type.tolist()
    assert (types.count(ObjectType.VEHICLE), types.count(ObjectType.PEDESTRIAN), types.count(ObjectType.CYCLIST)) \
        == (70, 10, 3)
    assert real_case.scene.sdc_index == 82
    assert tracks.ids[82] == 2406
    assert int(tracks.valid[43].sum()) == 79


def test_real_scenario_tracks_to_predict(real_case) -> None:
    scene = real_case.scene
    got = [(int(i), int(scene.tracks.ids[i]), ObjectType(scene.tracks.object_type[i]), int(d))
           for i, d in zip(scene.tracks_to_predict, scene.predict_difficulty, strict=True)]
    assert got == [(72, 2320, ObjectType.PEDESTRIAN, 1), (43, 1676, ObjectType.VEHICLE, 1),
                   (42, 1675, ObjectType.VEHICLE, 2)]


def test_real_scenario_map_and_signals(real_case) -> None:
    scene = real_case.scene
    kinds = scene.map.kind.tolist()
    assert scene.map.num_features == 301
    assert {k: kinds.count(int(k)) for k in MapKind if kinds.count(int(k))} == {
        MapKind.LANE: 199, MapKind.ROAD_LINE: 59, MapKind.ROAD_EDGE: 28, MapKind.STOP_SIGN: 8,
        MapKind.CROSSWALK: 4, MapKind.SPEED_BUMP: 3,
    }
    # Every stop sign is one point; lanes and lines have >= 1 point each.
    npts = np.diff(scene.map.point_offsets)
    assert set(npts[scene.map.kind == MapKind.STOP_SIGN].tolist()) == {1}
    assert (npts > 0).all()
    # 91 dynamic map states of 12 lane states each.
    assert np.bincount(scene.signals.step, minlength=91).tolist() == [12] * 91
    assert len(real_case.proto.dynamic_map_states) == 91


def test_real_scenario_agrees_with_the_proto_message(real_case) -> None:
    """A few values read straight from the parsed message, independently of both decoders."""
    msg, scene = real_case.proto, real_case.scene
    assert [t.id for t in msg.tracks] == scene.tracks.ids.tolist()
    state = msg.tracks[43].states[10]
    assert scene.tracks.position[43, 10].tolist() == [state.center_x, state.center_y, state.center_z]
    assert scene.tracks.heading[43, 10] == np.float32(state.heading)
    lane = next(f for f in msg.map_features if f.WhichOneof("feature_data") == "lane")
    i = int(np.flatnonzero(scene.map.ids == lane.id)[0])
    assert scene.map.feature_points(i).tolist() == [[p.x, p.y, p.z] for p in lane.lane.polyline]
    assert scene.map.entry_lanes[i].tolist() == list(lane.lane.entry_lanes)
    assert scene.map.speed_limit_mph[i] == np.float32(lane.lane.speed_limit_mph)


def test_real_file_through_read_womd_file(real_womd: Path) -> None:
    for decoder in ("numba", "protobuf"):
        records = list(read_womd_file(real_womd, decoder=decoder))
        assert len(records) == 1
        assert records[0].index == 0 and records[0].offset == 0 and records[0].num_bytes == 952947
        assert records[0].scene.scenario_id == "637f20cafde22ff8"


# ---------------------------------------------------------------------------------------------------------
# Fixtures and synthetic scenarios


def test_fixture_files_decoders_identical(womd_fixture_files: list[Path]) -> None:
    n = 0
    for path in womd_fixture_files:
        numba_recs = list(read_womd_file(path, decoder="numba"))
        proto_recs = list(read_womd_file(path, decoder="protobuf"))
        assert [r.index for r in numba_recs] == [r.index for r in proto_recs] == [0, 1]
        for a, b in zip(numba_recs, proto_recs, strict=True):
            assert_scenes_equal(a.scene, b.scene)
            n += 1
    assert n == 4


def test_decoders_identical_on_every_case(womd_case) -> None:
    assert_scenes_equal(womd_case.scene, womd_case.scene_protobuf)


def test_fixture_scenarios_have_every_map_kind_and_gaps(womd_fixture_files: list[Path]) -> None:
    """The fixtures exercise what the converter must handle: all map kinds, missing states, signals."""
    scene = next(read_womd_file(womd_fixture_files[0])).scene
    assert set(scene.map.kind.tolist()) >= {int(k) for k in MapKind if k != MapKind.DRIVABLE_AREA}
    assert not scene.tracks.valid.all()
    assert len(scene.signals.step) > 0
    assert len(scene.tracks_to_predict) == 3


@settings(max_examples=6, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), num_tracks=st.integers(2, 12), num_map_points=st.integers(20, 600))
def test_decoders_identical_on_synthetic(seed: int, num_tracks: int, num_map_points: int) -> None:
    payload = make_scenario(seed, num_tracks=num_tracks, num_map_points=num_map_points).SerializeToString()
    a = decode_scenario(payload, "numba")
    b = decode_scenario(payload, "protobuf")
    assert scene_differences(a, b) == []
    assert a.tracks.num_tracks == num_tracks


def test_unknown_decoder_name() -> None:
    with pytest.raises(ValueError, match="unknown decoder 'tensorflow'"):
        decode_scenario(b"", "tensorflow")  # type: ignore[arg-type]
