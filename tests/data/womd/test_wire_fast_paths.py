"""The wire decoder's fast paths (fixed layouts decoded without parsing tag by tag) against protobuf.

Each fast path is taken only for one exact byte layout; every near miss must fall back to the general parser
and still give what protobuf gives: the same Scene, field by field.
"""

from __future__ import annotations

import struct

import numpy as np
import pytest

from kemp_data.scene import Scene
from kemp_data.womd.adapter import decode_scenario

from _support import protowire as w
from _support.scene_compare import assert_scenes_equal


def decode_both(payload: bytes) -> Scene:
    a = decode_scenario(payload, "numba")
    b = decode_scenario(payload, "protobuf")
    assert_scenes_equal(a, b)
    return a


def full_state(x: float, y: float, valid: int = 1) -> bytes:
    """The usual 59-byte ObjectState: fields 2..11 in order, once each."""
    return (w.f_double(2, x) + w.f_double(3, y) + w.f_double(4, 0.5) + w.f_float(5, 4.5) + w.f_float(6, 1.9)
            + w.f_float(7, 1.5) + w.f_float(8, 0.25) + w.f_float(9, 1.0) + w.f_float(10, -0.5)
            + w.f_varint(11, valid))


STATES = {
    "full": full_state(1.0, 2.0),
    "full, valid=2": full_state(1.0, 2.0, valid=2),
    "valid only": w.f_varint(11, 0),
    "valid only, true": w.f_varint(11, 1),
    "valid only, 2-byte varint": w.f_varint(11, 300),
    "center_z and valid": w.f_double(4, -0.0004) + w.f_varint(11, 0),
    "center_z and valid, true": w.f_double(4, 7.25) + w.f_varint(11, 1),
    "center_x and valid (11 bytes, other field)": w.f_double(2, 3.5) + w.f_varint(11, 0),
    "valid then center_z": w.f_varint(11, 0) + w.f_double(4, 1.5),
    "empty": b"",
    "NaN and inf": w.f_double(2, np.nan) + w.f_double(3, np.inf) + w.f_double(4, -0.0) + w.f_float(5, np.nan)
    + w.f_float(6, 1.9) + w.f_float(7, 1.5) + w.f_float(8, 0.25) + w.f_float(9, 1.0) + w.f_float(10, -0.5)
    + w.f_varint(11, 0),
    "full with a field repeated": full_state(1.0, 2.0)[:-2] + w.f_double(2, 9.0) + w.f_varint(11, 1),
}


@pytest.mark.parametrize("name", list(STATES))
def test_object_state_layouts(name: str) -> None:
    states = [STATES[name], full_state(5.0, 6.0), STATES[name]]
    decode_both(w.scenario(tracks=[w.track(7, 1, states=states), w.track(8, 2, 3)]))


def test_nan_payload_bits_are_kept() -> None:
    odd_nan = struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_DEAD_BEEF))[0]
    state = w.f_double(2, 1.0) + w.f_double(3, 2.0) + w.f_double(4, odd_nan) + full_state(0, 0, valid=0)[27:]
    assert len(state) == 59
    scene = decode_scenario(w.scenario(tracks=[w.track(7, 1, states=[state] * 3), w.track(8, 2, 3)]), "numba")
    assert scene.tracks.position[0, 0, 2:3].view(np.uint64)[0] == 0x7FF8_0000_DEAD_BEEF


LANE_STATES = {
    "1-byte lane": w.lane_state(5, 4, (1.0, 2.0, 0.5)),
    "2-byte lane": w.lane_state(431, 6, (-1.0, 2.0, 3.0)),
    "3-byte lane": w.lane_state(70_000, 6),
    "negative lane (10 bytes)": w.lane_state(-3, 6),
    "state out of the enum": w.lane_state(5, 9),
    "state 127": w.lane_state(5, 127),
    "state 2 bytes": w.lane_state(5, 200),
    "no stop point": w.lane_state(5, 4, None),
    "stop point with x only": w.f_varint(1, 5) + w.f_varint(2, 4) + w.f_bytes(3, w.map_point(1.0)),
    "fields reversed": w.f_bytes(3, w.map_point(1.0, 2.0, 3.0)) + w.f_varint(2, 4) + w.f_varint(1, 5),
    "lane twice": w.lane_state(5, 4) + w.f_varint(1, 9),
    "overlong 2-byte lane (0x85 0x00)": b"\x08\x85\x00" + w.f_varint(2, 4) + w.f_bytes(3, w.map_point(1.0, 2.0, 0.0)),
}


@pytest.mark.parametrize("name", list(LANE_STATES))
def test_lane_state_layouts(name: str) -> None:
    other = w.lane_state(12, 3, (4.0, 5.0, 6.0))
    scene = decode_both(w.scenario(dynamic=[[LANE_STATES[name], other], [other, LANE_STATES[name]], []]))
    assert len(scene.signals.step) == 4


def test_map_points_fast_and_general_mixed() -> None:
    pts = [w.map_point(1.0, 2.0, 0.0), w.map_point(1.5, 2.0), w.map_point(2.0, 2.5, 0.25),
           w.map_point(z=1.0, x=3.0, y=0.0)]  # the last two: missing z, and fields out of order
    body = b"".join(w.f_bytes(8, p) for p in pts)
    decode_both(w.scenario(features=[w.map_feature(3, (w.LANE, body))]))


def test_truncated_state_length_is_an_error() -> None:
    payload = w.scenario(tracks=[w.track(7, 1, states=[full_state(1.0, 2.0)] * 3)])
    with pytest.raises(ValueError):
        decode_scenario(payload[:-40], "numba")
