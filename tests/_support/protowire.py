"""A tiny protobuf wire-format encoder, for building Scenario bytes by hand (packed fields, unknown fields,
repeated oneof members, out-of-range enums), which the generated message classes cannot always produce.

Field numbers are those of WOMD spec §10 (kemp_data/womd/scenario.proto).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

VARINT, I64, LEN, I32, SGROUP, EGROUP = 0, 1, 2, 5, 3, 4


def varint(n: int) -> bytes:
    """Base-128 varint; negative numbers as their 64-bit two's complement (10 bytes), as protobuf does."""
    n &= (1 << 64) - 1
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def key(field: int, wire_type: int) -> bytes:
    return varint(field << 3 | wire_type)


def f_varint(field: int, value: int) -> bytes:
    return key(field, VARINT) + varint(value)


def f_bytes(field: int, payload: bytes) -> bytes:
    return key(field, LEN) + varint(len(payload)) + payload


def f_double(field: int, value: float) -> bytes:
    return key(field, I64) + struct.pack("<d", value)


def f_float(field: int, value: float) -> bytes:
    return key(field, I32) + struct.pack("<f", value)


def packed_varints(field: int, values: list[int]) -> bytes:
    return f_bytes(field, b"".join(varint(v) for v in values))


def packed_doubles(field: int, values: list[float]) -> bytes:
    return f_bytes(field, struct.pack(f"<{len(values)}d", *values))


def unknown_fields(first_field: int = 900) -> bytes:
    """One unknown field of each wire type a parser must skip (varint, fixed64, length-delimited, fixed32)."""
    return (f_varint(first_field, 12345) + f_double(first_field + 1, 2.5)
            + f_bytes(first_field + 2, b"\x08\x01 nested-looking bytes") + f_float(first_field + 3, 1.5))


# --- messages ---------------------------------------------------------------------------------------------


def map_point(x: float | None = None, y: float | None = None, z: float | None = None) -> bytes:
    return b"".join(f_double(i + 1, v) for i, v in enumerate((x, y, z)) if v is not None)


def object_state(x: float, y: float, *, valid: bool = True, heading: float = 0.25, extra: bytes = b"") -> bytes:
    """ObjectState: center_x 2, center_y 3, center_z 4 (double); length 5 ... velocity_y 10 (float); valid 11."""
    if not valid:
        return f_varint(11, 0) + extra
    return (f_double(2, x) + f_double(3, y) + f_double(4, 0.5) + f_float(5, 4.5) + f_float(6, 1.9)
            + f_float(7, 1.5) + f_float(8, heading) + f_float(9, 1.0) + f_float(10, -0.5) + f_varint(11, 1) + extra)


def track(track_id: int, object_type: int = 1, num_states: int = 3, *, extra: bytes = b"",
          states: list[bytes] | None = None) -> bytes:
    """Track: id 1, object_type 2, states 3."""
    if states is None:
        states = [object_state(float(track_id) + t, 2.0 * t) for t in range(num_states)]
    return f_varint(1, track_id) + f_varint(2, object_type) + b"".join(f_bytes(3, s) for s in states) + extra


def lane(points: list[tuple[float, float]], *, lane_type: int | None = 2, speed: float | None = 25.0,
         entry: Sequence[int] = (), exit_: Sequence[int] = (), packed: bool = True) -> bytes:
    """LaneCenter: speed_limit_mph 1, type 2, polyline 8, entry_lanes 9, exit_lanes 10 (packed in the schema)."""
    out = b""
    if speed is not None:
        out += f_double(1, speed)
    if lane_type is not None:
        out += f_varint(2, lane_type)
    out += b"".join(f_bytes(8, map_point(x, y, 0.0)) for x, y in points)
    for fnum, ids in ((9, entry), (10, exit_)):
        if ids:
            out += packed_varints(fnum, list(ids)) if packed else b"".join(f_varint(fnum, v) for v in ids)
    return out


def line(points: list[tuple[float, float]], line_type: int = 1) -> bytes:
    """RoadLine / RoadEdge: type 1, polyline 2."""
    return f_varint(1, line_type) + b"".join(f_bytes(2, map_point(x, y, 0.0)) for x, y in points)


def polygon(points: list[tuple[float, float]]) -> bytes:
    """Crosswalk / SpeedBump / Driveway: polygon 1."""
    return b"".join(f_bytes(1, map_point(x, y, 0.0)) for x, y in points)


LANE, ROAD_LINE, ROAD_EDGE, STOP_SIGN, CROSSWALK, SPEED_BUMP, DRIVEWAY = 3, 4, 5, 7, 8, 9, 10


def map_feature(feature_id: int, *members: tuple[int, bytes]) -> bytes:
    """MapFeature: id 1 and any sequence of oneof members (field number, member bytes)."""
    return f_varint(1, feature_id) + b"".join(f_bytes(fnum, body) for fnum, body in members)


def lane_state(lane_id: int, state: int, stop: tuple[float, float, float] | None = (1.0, 2.0, 0.0)) -> bytes:
    """TrafficSignalLaneState: lane 1, state 2, stop_point 3."""
    return f_varint(1, lane_id) + f_varint(2, state) + (f_bytes(3, map_point(*stop)) if stop else b"")


def scenario(*, scenario_id: bytes = b"hand-built", num_steps: int = 3, current: int | None = 1,
             tracks: list[bytes] | None = None, timestamps: bytes | None = None, features: Sequence[bytes] = (),
             dynamic: Sequence[Sequence[bytes]] = (), sdc: int | None = 0,
             ttp: Sequence[tuple[int, int]] = ((1, 1),),
             extra: bytes = b"") -> bytes:
    """A small valid Scenario; every part can be replaced. `extra` is appended (last wins, merges...)."""
    out = f_bytes(5, scenario_id)
    out += timestamps if timestamps is not None else b"".join(f_double(1, 0.1 * t) for t in range(num_steps))
    if current is not None:
        out += f_varint(10, current)
    for t in tracks if tracks is not None else [track(7, 1, num_steps), track(8, 2, num_steps)]:
        out += f_bytes(2, t)
    for states in dynamic:
        out += f_bytes(7, b"".join(f_bytes(1, s) for s in states))
    for f in features:
        out += f_bytes(8, f)
    if sdc is not None:
        out += f_varint(6, sdc)
    for index, difficulty in ttp:
        out += f_bytes(11, f_varint(1, index) + f_varint(2, difficulty))
    return out + extra
