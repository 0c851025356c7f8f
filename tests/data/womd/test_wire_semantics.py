"""Protobuf parsing rules on hand-built Scenario bytes: the numba wire decoder must do what protobuf does.

Each case is decoded by both decoders; the scenes must be identical field by field, and the case's own
check states what protobuf's rule gives (so a rule both decoders got wrong in the same way still fails).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from google.protobuf.message import DecodeError

from kemp_data.scene import MapKind, PolylineType, Scene, SceneError
from kemp_data.womd.adapter import decode_scenario
from kemp_data.womd.proto import message_class

from _support import protowire as w
from _support.scene_compare import assert_scenes_equal


def decode_both(payload: bytes) -> Scene:
    a = decode_scenario(payload, "numba")
    b = decode_scenario(payload, "protobuf")
    assert_scenes_equal(a, b)
    return a


def plain() -> Scene:
    return decode_scenario(w.scenario(), "protobuf")


# ---------------------------------------------------------------------------------------------------------
# Repeated scalars: packed and unpacked


def test_message_class_writes_timestamps_unpacked() -> None:
    # Like the real file (spec §10): proto2 repeated double without [packed] is one fixed64 field per value.
    sc = message_class("Scenario")()
    sc.timestamps_seconds.extend([0.0, 0.1, 0.2])
    assert sc.SerializeToString() == b"".join(w.f_double(1, v) for v in (0.0, 0.1, 0.2))


@pytest.mark.parametrize(
    "timestamps",
    [
        b"".join(w.f_double(1, v) for v in (0.0, 0.1, 0.2)),
        w.packed_doubles(1, [0.0, 0.1, 0.2]),
        w.packed_doubles(1, [0.0]) + w.f_double(1, 0.1) + w.packed_doubles(1, [0.2]),
        w.packed_doubles(1, []) + w.packed_doubles(1, [0.0, 0.1, 0.2]),
    ],
    ids=["unpacked", "packed", "mixed", "empty-packed-run"],
)
def test_timestamps_packed_or_not(timestamps: bytes) -> None:
    scene = decode_both(w.scenario(timestamps=timestamps))
    assert scene.timestamps_s.tolist() == [0.0, 0.1, 0.2]
    assert_scenes_equal(scene, plain())


@pytest.mark.parametrize("packed", [True, False], ids=["packed", "unpacked"])
def test_int64_lists_packed_or_not(packed: bool) -> None:
    feature = w.map_feature(5, (w.LANE, w.lane([(0, 0), (0.5, 0)], entry=[3, -4, 2**40], exit_=[9], packed=packed)))
    sign_lanes = w.packed_varints(1, [5, 6]) if packed else w.f_varint(1, 5) + w.f_varint(1, 6)
    sign = w.map_feature(6, (w.STOP_SIGN, sign_lanes + w.f_bytes(2, w.map_point(1, 2, 0))))
    ooi = w.packed_varints(4, [7, 8]) if packed else w.f_varint(4, 7) + w.f_varint(4, 8)
    scene = decode_both(w.scenario(features=[feature, sign], extra=ooi))
    assert scene.map.entry_lanes[0].tolist() == [3, -4, 2**40]
    assert scene.map.exit_lanes[0].tolist() == [9]
    assert scene.map.controlled_lanes[1].tolist() == [5, 6]
    assert scene.objects_of_interest.tolist() == [7, 8]


# ---------------------------------------------------------------------------------------------------------
# Unknown fields and unexpected wire types are skipped


def test_unknown_fields_at_every_level_are_skipped() -> None:
    u = w.unknown_fields
    states = [w.object_state(1.0 + t, 2.0, extra=u(700)) for t in range(3)]
    tracks = [w.track(7, 1, states=states, extra=u(800)), w.track(8, 2, 3)]
    feature = (w.map_feature(5, (w.LANE, w.lane([(0, 0), (0.5, 0)]) + u(600))) + u(500)
               + w.f_bytes(12, b"\x10\x01"))  # field 12 is unknown to MapFeature
    point_with_unknown = w.f_bytes(3, w.map_point(1.0, 2.0, 0.0) + u(40))
    dynamic = [[w.f_varint(1, 5) + w.f_varint(2, 4) + point_with_unknown + u(30)]]
    payload = w.scenario(tracks=tracks, features=[feature], dynamic=dynamic,
                         extra=u(900) + w.f_bytes(12, b"lidar") + w.f_bytes(13, b"camera tokens"))
    # The dynamic map state itself carries an unknown field too.
    payload += w.f_bytes(7, w.f_bytes(1, w.lane_state(6, 6)) + u(20))
    scene = decode_both(payload)
    clean = decode_scenario(w.scenario(
        tracks=[w.track(7, 1, states=[w.object_state(1.0 + t, 2.0) for t in range(3)]), w.track(8, 2, 3)],
        features=[w.map_feature(5, (w.LANE, w.lane([(0, 0), (0.5, 0)])))],
        dynamic=[[w.lane_state(5, 4)], [w.lane_state(6, 6)]],
    ), "protobuf")
    assert_scenes_equal(scene, clean)


def test_known_field_with_wrong_wire_type_is_unknown() -> None:
    # Track id as fixed32, a state's center_x as fixed32, and tracks (a message) as a varint are all skipped.
    bad_track = (w.f_float(1, 3.0) + w.f_varint(2, 1)
                 + b"".join(w.f_bytes(3, w.f_float(2, 9.0) + w.f_double(3, 1.0) + w.f_varint(11, 1))
                            for _ in range(3)))
    scene = decode_both(w.scenario(tracks=[bad_track, w.track(8, 2, 3)], extra=w.f_varint(2, 77)))
    assert scene.tracks.ids.tolist() == [0, 8]
    assert scene.tracks.position[0, :, 0].tolist() == [0.0, 0.0, 0.0]
    assert scene.tracks.position[0, :, 1].tolist() == [1.0, 1.0, 1.0]
    assert scene.tracks.num_tracks == 2


# ---------------------------------------------------------------------------------------------------------
# Singular fields: last value wins, sub-messages merge, oneof keeps its last member


def test_last_scalar_value_wins() -> None:
    scene = decode_both(w.scenario(extra=w.f_varint(10, 2) + w.f_bytes(5, b"second-id") + w.f_varint(6, 1)))
    assert scene.current_index == 2
    assert scene.scenario_id == "second-id"
    assert scene.sdc_index == 1


def _feature_scene(*members: tuple[int, bytes]) -> Scene:
    return decode_both(w.scenario(features=[w.map_feature(5, *members)]))


def test_oneof_last_member_wins() -> None:
    scene = _feature_scene((w.LANE, w.lane([(0, 0), (0.5, 0)], entry=[1])), (w.ROAD_LINE, w.line([(5, 5)], 2)))
    assert scene.map.kind.tolist() == [MapKind.ROAD_LINE]
    assert scene.map.polyline_type.tolist() == [PolylineType.ROAD_LINE_SOLID_SINGLE_WHITE]
    assert scene.map.points.tolist() == [[5.0, 5.0, 0.0]]
    assert np.isnan(scene.map.speed_limit_mph[0])
    assert scene.map.entry_lanes[0].tolist() == []


def test_oneof_member_set_again_after_another_starts_fresh() -> None:
    # lane, road_line, lane: setting road_line cleared the first lane, so only the second lane's data remain.
    scene = _feature_scene((w.LANE, w.lane([(9, 9)], lane_type=3, speed=65.0, entry=[1])),
                           (w.ROAD_EDGE, w.line([(5, 5)], 1)),
                           (w.LANE, w.lane([(0, 0), (0.5, 0)], lane_type=None, speed=None)))
    assert scene.map.kind.tolist() == [MapKind.LANE]
    assert scene.map.polyline_type.tolist() == [PolylineType.LANE_UNDEFINED]
    assert scene.map.points[:, :2].tolist() == [[0.0, 0.0], [0.5, 0.0]]
    assert scene.map.speed_limit_mph.tolist() == [0.0]
    assert scene.map.entry_lanes[0].tolist() == []


def test_same_oneof_member_twice_is_merged() -> None:
    scene = _feature_scene((w.LANE, w.lane([(9, 9)], lane_type=3, speed=65.0, entry=[1])),
                           (w.LANE, w.lane([(0, 0), (0.5, 0)], lane_type=1, speed=None, entry=[2])))
    assert scene.map.points[:, :2].tolist() == [[9.0, 9.0], [0.0, 0.0], [0.5, 0.0]]  # repeated: appended
    assert scene.map.polyline_type.tolist() == [PolylineType.LANE_FREEWAY]  # scalar: last wins
    assert scene.map.speed_limit_mph.tolist() == [65.0]  # not given again: kept
    assert scene.map.entry_lanes[0].tolist() == [1, 2]


@pytest.mark.parametrize(
    "members",
    [
        [(w.STOP_SIGN, w.f_varint(1, 3) + w.f_bytes(2, w.map_point(x=4.0, z=1.0)) + w.f_bytes(2, w.map_point(y=6.0))
          + w.f_varint(1, 4))],
        [(w.STOP_SIGN, w.f_varint(1, 3) + w.f_bytes(2, w.map_point(x=4.0, z=1.0))),
         (w.STOP_SIGN, w.f_bytes(2, w.map_point(y=6.0)) + w.f_varint(1, 4))],
        [(w.STOP_SIGN, w.f_varint(1, 3) + w.f_bytes(2, w.map_point(x=1.0, y=1.0, z=1.0))
          + w.f_bytes(2, w.map_point(x=4.0, y=6.0)) + w.f_varint(1, 4))],
    ],
    ids=["position-twice", "stop-sign-member-twice", "second-position-overrides-x-y"],
)
def test_stop_sign_position_given_twice_is_merged(members: list[tuple[int, bytes]]) -> None:
    scene = _feature_scene(*members)
    assert scene.map.kind.tolist() == [MapKind.STOP_SIGN]
    assert scene.map.points.tolist() == [[4.0, 6.0, 1.0]]  # one point; fields given later override
    assert scene.map.controlled_lanes[0].tolist() == [3, 4]


@pytest.mark.parametrize(
    ("body", "num_points"),
    [(w.f_varint(1, 3), 0), (w.f_varint(1, 3) + w.f_bytes(2, b""), 1)],
    ids=["no-position", "empty-position"],
)
def test_stop_sign_without_position(body: bytes, num_points: int) -> None:
    scene = _feature_scene((w.STOP_SIGN, body))
    assert len(scene.map.points) == num_points
    assert scene.map.points.tolist() == [[0.0, 0.0, 0.0]] * num_points


def test_map_point_fields_default_to_zero_and_merge() -> None:
    scene = decode_both(w.scenario(dynamic=[[w.lane_state(5, 4, stop=None)
                                             + w.f_bytes(3, w.map_point(x=1.0)) + w.f_bytes(3, w.map_point(z=3.0))]]))
    assert scene.signals.stop_point.tolist() == [[1.0, 0.0, 3.0]]


def test_feature_without_oneof_member_is_dropped() -> None:
    scene = decode_both(w.scenario(features=[
        w.map_feature(5), w.map_feature(6, (w.CROSSWALK, w.polygon([(0, 0), (4, 0), (4, 3)]))),
        w.f_varint(1, 7) + w.unknown_fields(),
    ]))
    assert scene.map.ids.tolist() == [6]
    assert scene.map.kind.tolist() == [MapKind.CROSSWALK]
    assert len(scene.map.points) == 3


def test_every_polygon_kind_and_line_type() -> None:
    scene = decode_both(w.scenario(features=[
        w.map_feature(1, (w.CROSSWALK, w.polygon([(0, 0), (1, 0), (1, 1)]))),
        w.map_feature(2, (w.SPEED_BUMP, w.polygon([(0, 0), (1, 0)]))),
        w.map_feature(3, (w.DRIVEWAY, w.polygon([(0, 0)]))),
        w.map_feature(4, (w.ROAD_LINE, w.line([(0, 0)], 8))),
        w.map_feature(5, (w.ROAD_EDGE, w.line([(0, 0)], 2))),
        w.map_feature(6, (w.LANE, w.lane([(0, 0)], lane_type=3))),
    ]))
    assert scene.map.kind.tolist() == [MapKind.CROSSWALK, MapKind.SPEED_BUMP, MapKind.DRIVEWAY, MapKind.ROAD_LINE,
                                       MapKind.ROAD_EDGE, MapKind.LANE]
    assert scene.map.polyline_type.tolist() == [
        PolylineType.CROSSWALK, PolylineType.SPEED_BUMP, PolylineType.DRIVEWAY,
        PolylineType.ROAD_LINE_PASSING_DOUBLE_YELLOW, PolylineType.ROAD_EDGE_MEDIAN, PolylineType.LANE_BIKE]
    assert np.diff(scene.map.point_offsets).tolist() == [3, 2, 1, 1, 1, 1]


# ---------------------------------------------------------------------------------------------------------
# Enums (proto2: closed; an unknown value goes to the unknown fields and the field keeps its value)


def test_out_of_range_enum_values() -> None:
    tracks = [w.track(7, 2, 3) + w.f_varint(2, 9), w.track(8, 3, 3) + w.f_varint(2, -1)]
    features = [
        w.map_feature(1, (w.LANE, w.lane([(0, 0)], lane_type=2) + w.f_varint(2, 11))),
        w.map_feature(2, (w.ROAD_LINE, w.line([(0, 0)], 30))),
        w.map_feature(3, (w.ROAD_EDGE, w.line([(0, 0)], 1) + w.f_varint(1, 3))),
    ]
    dynamic = [[w.lane_state(1, 6) + w.f_varint(2, 12), w.lane_state(2, 99)]]
    scene = decode_both(w.scenario(tracks=tracks, features=features, dynamic=dynamic, ttp=[(1, 2)],
                                   extra=w.f_bytes(11, w.f_varint(1, 0) + w.f_varint(2, 1) + w.f_varint(2, 7))))
    assert scene.tracks.object_type.tolist() == [2, 3]  # the known values stay
    assert scene.map.polyline_type.tolist() == [PolylineType.LANE_SURFACE_STREET, PolylineType.ROAD_LINE_UNKNOWN,
                                                PolylineType.ROAD_EDGE_BOUNDARY]
    assert scene.signals.state.tolist() == [6, 0]
    assert scene.predict_difficulty.tolist() == [2, 1]


def test_bool_from_any_nonzero_varint() -> None:
    states = [w.object_state(1.0, 2.0)[:-1] + b"\x02", w.object_state(0, 0, valid=False), w.object_state(3.0, 4.0)]
    scene = decode_both(w.scenario(tracks=[w.track(7, 1, states=states), w.track(8, 1, 3)]))
    assert scene.tracks.valid[0].tolist() == [True, False, True]


# ---------------------------------------------------------------------------------------------------------
# Integers: negative and over-wide values


@pytest.mark.parametrize(
    ("sdc", "expected"), [(None, -1), (-1, -1), (0, 0), (1, 1)], ids=["absent", "minus-one", "zero", "one"]
)
def test_sdc_track_index(sdc: int | None, expected: int) -> None:
    assert decode_both(w.scenario(sdc=sdc)).sdc_index == expected


@pytest.mark.parametrize("decoder", ["numba", "protobuf"])
def test_negative_sdc_track_index_is_rejected(decoder: str) -> None:
    with pytest.raises(SceneError, match=r"sdc index -3 outside -1\.\.1"):
        decode_scenario(w.scenario(sdc=-3), decoder)  # type: ignore[arg-type]


def test_int32_fields_truncate_over_wide_varints() -> None:
    # protobuf reads an int32 from the low 32 bits of a (possibly 10-byte) varint.
    scene = decode_both(w.scenario(
        tracks=[w.track(2**32 + 7, 1, 3), w.track(-8, 1, 3)], sdc=2**32 + 1, current=2**33 + 2,
        ttp=[(2**32 + 1, 1)], extra=w.f_varint(4, 2**32 + 5) + w.packed_varints(4, [-6, 2**35 + 9]),
    ))
    assert scene.tracks.ids.tolist() == [7, -8]
    assert scene.sdc_index == 1
    assert scene.current_index == 2
    assert scene.tracks_to_predict.tolist() == [1]
    assert scene.objects_of_interest.tolist() == [5, -6, 9]


def test_negative_int64_lane_ids() -> None:
    scene = decode_both(w.scenario(features=[w.map_feature(-5, (w.LANE, w.lane([(0, 0)])))],
                                   dynamic=[[w.lane_state(-5, 4)]]))
    assert scene.map.ids.tolist() == [-5]
    assert scene.signals.lane_id.tolist() == [-5]


# ---------------------------------------------------------------------------------------------------------
# Defaults when fields are absent


def test_absent_timestamps_default_to_10hz() -> None:
    scene = decode_both(w.scenario(timestamps=b"", num_steps=3))
    assert scene.timestamps_s.tolist() == pytest.approx([0.0, 0.1, 0.2])


def test_absent_current_index_is_zero() -> None:
    assert decode_both(w.scenario(current=None)).current_index == 0


# ---------------------------------------------------------------------------------------------------------
# Malformed bytes: both decoders refuse them


MALFORMED: dict[str, bytes] = {
    "truncated": w.scenario()[:-3],
    "over-long-varint": w.scenario() + b"\x08" + b"\xff" * 10 + b"\x01",
    "packed-doubles-not-multiple-of-8": w.scenario(timestamps=w.f_bytes(1, bytes(12))),
    "length-past-end": w.scenario() + w.key(30, w.LEN) + w.varint(100) + b"xx",
    "negative-length": w.scenario() + w.key(30, w.LEN) + w.varint(-1),
    "truncated-fixed64": w.scenario() + w.key(31, w.I64) + b"\x00\x00",
    "wire-type-7": w.scenario() + w.key(31, 7),
}


@pytest.mark.parametrize("name", list(MALFORMED), ids=list(MALFORMED))
def test_malformed_bytes_rejected_by_both(name: str) -> None:
    with pytest.raises(ValueError):
        decode_scenario(MALFORMED[name], "numba")
    with pytest.raises(DecodeError):
        decode_scenario(MALFORMED[name], "protobuf")


def test_groups_are_not_supported_by_the_wire_decoder() -> None:
    # Known limitation (documented in _wire.py): proto2 groups never occur in WOMD; the wire decoder refuses
    # them rather than guessing, while protobuf skips them as unknown fields.
    payload = w.scenario() + w.key(20, w.SGROUP) + w.f_varint(1, 1) + w.key(20, w.EGROUP)
    with pytest.raises(ValueError, match="unsupported wire type"):
        decode_scenario(payload, "numba")
    assert decode_scenario(payload, "protobuf").scenario_id == "hand-built"


@pytest.mark.parametrize("decoder", ["numba", "protobuf"])
@pytest.mark.parametrize(
    ("build", "pattern"),
    [
        (lambda: w.scenario(scenario_id=b""), "scenario_id is empty"),
        (lambda: w.scenario(tracks=[w.track(7, 1, 3), w.track(7, 1, 3)]), "track ids are not unique"),
        (lambda: w.scenario(current=3), r"current index 3 outside 0\.\.2"),
        (lambda: w.scenario(ttp=[(2, 1)]), r"tracks_to_predict index outside 0\.\.1"),
        (lambda: w.scenario(ttp=[(1, 1), (1, 2)]), "tracks_to_predict lists a track twice"),
    ],
    ids=["empty-id", "duplicate-track-ids", "current-out-of-range", "ttp-out-of-range", "ttp-twice"],
)
def test_invalid_scenes_rejected_by_both(decoder: str, build: Callable[[], bytes], pattern: str) -> None:
    with pytest.raises(SceneError, match=pattern):
        decode_scenario(build(), decoder)  # type: ignore[arg-type]


def test_scenario_id_with_invalid_utf8() -> None:
    # Both decoders replace undecodable bytes rather than disagreeing (protobuf hands proto2 bytes back).
    scene = decode_both(w.scenario(scenario_id=b"ab\xffcd"))
    assert scene.scenario_id == "ab\ufffdcd"
