"""Fuzzing helpers for the Scenario decoders: byte mutations, schema-aware random Scenarios, and the oracle
that both decoders must satisfy on every payload.

The oracle (`check_agreement`): either both decoders reject a payload, or both accept it and give identical
Scenes; a scene that violates an invariant is rejected with the same `SceneError` by both. The only
accepted differences are the documented ones (`_wire.py`): the wire decoder does not parse the LaneCenter
sub-messages it does not use (neighbours, boundaries: fields 11-14), nor the map with `tracks_only`, and it
refuses proto2 groups (which WOMD never contains) where protobuf skips them.
"""

from __future__ import annotations

import random
import struct
from dataclasses import dataclass
from typing import Any

from google.protobuf.message import DecodeError
from hypothesis import strategies as st

from kemp_data.scene import Scene, SceneError
from kemp_data.womd.adapter import decode_scenario

from _support import protowire as w
from _support.scene_compare import scene_differences

# ---------------------------------------------------------------------------------------------------------
# Outcomes and the oracle


@dataclass
class Outcome:
    kind: str  # "scene", "scene-error" (a SceneError: the bytes decoded, the scene is invalid), "wire-error"
    scene: Scene | None = None
    message: str = ""


def outcome(payload: bytes, decoder: str, tracks_only: bool = False) -> Outcome:
    try:
        return Outcome("scene", decode_scenario(payload, decoder, tracks_only=tracks_only))  # type: ignore[arg-type]
    except SceneError as exc:
        return Outcome("scene-error", message=str(exc))
    except (ValueError, DecodeError) as exc:  # the wire decoder's ValueError, protobuf's DecodeError
        assert str(exc), f"{decoder}: an error without a message"
        return Outcome("wire-error", message=f"{type(exc).__name__}: {exc}")


def same(a: Outcome, b: Outcome) -> list[str]:
    """Why two outcomes differ; [] if they agree."""
    if a.kind != b.kind:
        return [f"numba {a.kind} ({a.message}) vs protobuf {b.kind} ({b.message})"]
    if a.kind == "scene":
        return scene_differences(a.scene, b.scene)
    if a.kind == "scene-error" and a.message != b.message:
        return [f"different scene errors: {a.message!r} vs {b.message!r}"]
    return []


GROUP_ERROR = "unsupported wire type"


def check_agreement(payload: bytes, tracks_only: bool = False) -> Outcome:
    """Assert the oracle for one payload; returns the numba decoder's outcome."""
    a = outcome(payload, "numba", tracks_only)
    b = outcome(payload, "protobuf", tracks_only)
    diffs = same(a, b)
    if not diffs:
        if a.kind == "scene":
            check_scene_invariants(a.scene)
        return a
    if a.kind == "wire-error" and GROUP_ERROR in a.message and has_group(payload):
        return a  # documented: groups are refused by the wire decoder
    if b.kind == "wire-error" and a.kind != "wire-error":
        # Documented: fields protobuf parses and the wire decoder skips. Without them protobuf must agree.
        stripped = strip_unparsed(payload, tracks_only)
        assert stripped is not None, f"wire decoder accepted bytes that are malformed: {diffs}"
        again = same(a, outcome(stripped, "protobuf", tracks_only))
        assert not again, f"decoders disagree on {payload.hex()}:\n  " + "\n  ".join(again[:10])
        return a
    raise AssertionError(f"decoders disagree on {payload.hex()}:\n  " + "\n  ".join(diffs[:10]))


def check_scene_invariants(scene: Scene) -> None:
    """What a converter relies on, checked independently of Scene.validate: an accepted scene is sound."""
    import numpy as np

    tr = scene.tracks
    a, t = tr.num_tracks, tr.num_steps
    assert tr.position.shape == (a, t, 3) and tr.size.shape == (a, t, 3) and tr.velocity.shape == (a, t, 2)
    assert 0 <= scene.current_index < t
    for arr in (tr.position, tr.size, tr.velocity, tr.heading[..., None]):
        assert np.isfinite(arr[tr.valid]).all()
    assert len(set(tr.ids.tolist())) == a
    assert ((scene.tracks_to_predict >= 0) & (scene.tracks_to_predict < a)).all()
    assert -1 <= scene.sdc_index < a
    assert np.isfinite(scene.map.points).all() and np.isfinite(scene.signals.stop_point).all()
    assert ((scene.signals.step >= 0) & (scene.signals.step < t)).all()
    assert scene.map.point_offsets[-1] == len(scene.map.points)


# ---------------------------------------------------------------------------------------------------------
# A small reference walker of the wire format (protobuf's rules: keys of at most 5 bytes below 2^32 and not
# field 0, lengths of at most 5 bytes), used to remove the fields the wire decoder deliberately skips.


class Malformed(Exception):
    pass


def _varint(b: bytes, pos: int, max_bytes: int = 10) -> tuple[int, int]:
    v = 0
    for i in range(max_bytes):
        if pos + i >= len(b):
            raise Malformed("truncated varint")
        v |= (b[pos + i] & 0x7F) << (7 * i)
        if b[pos + i] < 0x80:
            return v, pos + i + 1
    raise Malformed("over-long varint")


def _one_field(b: bytes, pos: int) -> tuple[int, int, int, bytes]:
    """(field number, wire type, end, value bytes) of the field at pos; Malformed("group") for a group key."""
    tag, pos = _varint(b, pos, 5)
    fn, wt = tag >> 3, tag & 7
    if fn == 0 or tag >= 1 << 32:
        raise Malformed("bad key")
    if wt == 0:
        _, end = _varint(b, pos)
        return fn, wt, end, b[pos:end]
    if wt in (1, 5):
        end = pos + (8 if wt == 1 else 4)
        if end > len(b):
            raise Malformed("truncated")
        return fn, wt, end, b[pos:end]
    if wt == 2:
        n, s = _varint(b, pos, 5)
        if s + n > len(b):
            raise Malformed("truncated")
        return fn, wt, s + n, b[s : s + n]
    raise Malformed("group")


def fields(b: bytes) -> list[tuple[int, int, bytes, bytes]]:
    """(field number, wire type, raw key+value bytes, value bytes) of each field of a message."""
    out = []
    pos = 0
    while pos < len(b):
        fn, wt, end, val = _one_field(b, pos)
        out.append((fn, wt, b[pos:end], val))
        pos = end
    return out


def has_group(payload: bytes, depth: int = 0) -> bool:
    """True if a group key (wire type 3 or 4) is met where a field key is read, at this or a nested level
    (length-delimited values are tried as messages: an over-approximation, enough for the oracle)."""
    pos = 0
    while pos < len(payload):
        try:
            _, wt, end, val = _one_field(payload, pos)
        except Malformed as exc:
            return str(exc) == "group"
        if wt == 2 and depth < 5 and has_group(val, depth + 1):
            return True
        pos = end
    return False


def strip_unparsed(payload: bytes, tracks_only: bool) -> bytes | None:
    """The payload without what the wire decoder skips unparsed; None if the bytes are malformed."""
    try:
        out = b""
        for fn, wt, raw, val in fields(payload):
            if tracks_only and fn in (7, 8) and wt == 2:
                continue
            if fn == 8 and wt == 2:
                feat = b""
                for f2, w2, raw2, val2 in fields(val):
                    if f2 == 3 and w2 == 2:
                        lane = b"".join(r for f3, w3, r, _ in fields(val2) if not (11 <= f3 <= 14 and w3 == 2))
                        raw2 = w.f_bytes(3, lane)
                    feat += raw2
                raw = w.f_bytes(8, feat)
            out += raw
        return out
    except Malformed:
        return None


# ---------------------------------------------------------------------------------------------------------
# Byte mutations


def mutate(data: bytes, rng: random.Random, rounds: int = 3) -> bytes:
    """Up to `rounds` random edits: bit flips, byte changes, deletions, insertions, truncation, duplication."""
    b = bytearray(data)
    for _ in range(rng.randint(1, rounds)):
        op = rng.randrange(7)
        i = rng.randrange(len(b) + 1)
        if op == 0 and i < len(b):
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1 and i < len(b):
            b[i] = rng.choice([0x00, 0x7F, 0x80, 0xFF, rng.randrange(256)])
        elif op == 2:
            del b[i : i + rng.randint(1, 8)]
        elif op == 3:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 8)))
        elif op == 4:
            del b[i:]
        elif op == 5:
            j = rng.randrange(len(b) + 1)
            b[i:i] = b[min(i, j) : max(i, j)][:64]
        else:  # an over-long varint or a huge length where a byte was
            b[i:i] = rng.choice([b"\xff" * 9 + b"\x01", b"\x80" * 5 + b"\x00", b"\xff\xff\xff\xff\x0f"])
    return bytes(b)


# ---------------------------------------------------------------------------------------------------------
# Structurally valid Scenarios with random contents, field order, encodings and unknown fields

_INTS = st.one_of(
    st.integers(0, 20),
    st.sampled_from([-1, -(2**31), 2**31 - 1, 2**31, 2**32, 2**32 + 1, 2**32 + 3, 2**63 - 1, -(2**63), 2**64 - 1]),
    st.integers(-(2**63), 2**64 - 1),
)
_FINITE = st.one_of(st.floats(-1e3, 1e3), st.sampled_from([0.0, -0.0, 1e30, -1e-310]))
_FLOATS = st.one_of(_FINITE, st.sampled_from([1e300, float("nan"), float("inf"), -float("inf")]))


@st.composite
def _varint_bytes(draw: Any, value: int) -> bytes:
    """A varint, sometimes over-long (padded with 0x80 continuation bytes, still at most 10 bytes)."""
    enc = w.varint(value)
    pad = draw(st.sampled_from([0, 0, 0, 1, 10 - len(enc)]))
    pad = max(0, min(pad, 10 - len(enc)))
    if pad:
        enc = bytes(x | 0x80 for x in enc) + b"\x80" * (pad - 1) + b"\x00"
    return enc


@st.composite
def _field(draw: Any, fn: int, kind: str, value: Any) -> bytes:
    if kind == "varint":
        return w.key(fn, w.VARINT) + draw(_varint_bytes(value))
    if kind == "double":
        return w.key(fn, w.I64) + struct.pack("<d", value)
    if kind == "float":
        v = value if not abs(value) < float("inf") or abs(value) < 3e38 else float("inf")  # float32 overflow
        return w.key(fn, w.I32) + struct.pack("<f", v)
    assert kind == "bytes"
    return w.key(fn, w.LEN) + draw(st.sampled_from([w.varint(len(value)), _padded_length(len(value))])) + value


def _padded_length(n: int) -> bytes:
    enc = w.varint(n)
    return enc if len(enc) >= 5 else bytes(x | 0x80 for x in enc) + b"\x80" * (4 - len(enc)) + b"\x00"


@st.composite
def _noise(draw: Any, known: tuple[int, ...]) -> list[bytes]:
    """Unknown fields and known fields of an unexpected wire type (protobuf keeps both as unknown)."""
    out = []
    for _ in range(draw(st.integers(0, 2))):
        fn = draw(st.one_of(st.sampled_from(known), st.integers(1, 40), st.integers(1, 2**29 - 1)))
        # a known field only with a wire type it does not have (so not as a packed list or a sub-message)
        wt = draw(st.sampled_from([w.VARINT, w.I64, w.I32] if fn in known else [w.VARINT, w.I64, w.LEN, w.I32]))
        if wt == w.VARINT:
            out.append(w.key(fn, wt) + w.varint(draw(_INTS)))
        elif wt == w.I64:
            out.append(w.key(fn, wt) + draw(st.binary(min_size=8, max_size=8)))
        elif wt == w.I32:
            out.append(w.key(fn, wt) + draw(st.binary(min_size=4, max_size=4)))
        else:
            out.append(w.f_bytes(fn, draw(st.binary(max_size=12))))
    return out


_WRONG_TYPE = {"varint": "double", "double": "float", "float": "varint", "bytes": "varint"}


@st.composite
def message(draw: Any, parts: list[bytes], known: tuple[int, ...]) -> bytes:
    """Fields in a random order (order is meaning for last-wins and oneofs: both decoders must agree) with noise."""
    parts = list(parts) + draw(_noise(known))
    if draw(st.booleans()):
        parts = draw(st.permutations(parts))
    return b"".join(parts)


@st.composite
def map_point(draw: Any, floats: st.SearchStrategy[float] = _FINITE) -> bytes:
    parts = [draw(_field(i, "double", draw(floats))) for i in (1, 2, 3) if draw(st.integers(0, 5))]
    return draw(message(parts, (1, 2, 3)))


@st.composite
def object_state(draw: Any, floats: st.SearchStrategy[float] = _FINITE) -> bytes:
    parts = [draw(_field(fn, "double", draw(floats))) for fn in (2, 3, 4) if draw(st.integers(0, 7))]
    parts += [draw(_field(fn, "float", draw(floats))) for fn in range(5, 11) if draw(st.integers(0, 7))]
    parts.append(draw(_field(11, "varint", draw(st.sampled_from([0, 1, 1, 1, 2, 2**40])))))
    if draw(st.integers(0, 9)) == 0:
        parts.append(draw(_field(2, "double", draw(floats))))  # a repeated singular field: the last wins
    if draw(st.booleans()):  # the usual 59-byte encoding, the wire decoder's fast path
        return w.object_state(draw(floats), draw(floats), valid=draw(st.booleans()))
    return draw(message(parts, (2, 11)))


@st.composite
def int64_list(draw: Any, fn: int) -> list[bytes]:
    values = draw(st.lists(_INTS, max_size=3))
    if draw(st.booleans()):
        return [w.packed_varints(fn, values)]
    return [draw(_field(fn, "varint", v)) for v in values]


@st.composite
def points(draw: Any, fn: int, floats: st.SearchStrategy[float]) -> list[bytes]:
    return [draw(_field(fn, "bytes", draw(map_point(floats)))) for _ in range(draw(st.integers(0, 3)))]


@st.composite
def map_feature(draw: Any, fid: int, floats: st.SearchStrategy[float] = _FINITE) -> bytes:
    parts = [draw(_field(1, "varint", fid))]
    for _ in range(draw(st.integers(0, 2))):  # no member, one, or two (the last wins, or the same one merged)
        member = draw(st.sampled_from([3, 4, 5, 7, 8, 9, 10]))
        if member == 3:
            body = [draw(_field(1, "double", draw(floats))), draw(_field(2, "varint", draw(_INTS)))]
            body += draw(points(8, floats)) + draw(int64_list(9)) + draw(int64_list(10))
            if draw(st.integers(0, 3)) == 0:  # a neighbour (parsed by protobuf only; well formed here)
                body.append(w.f_bytes(11, w.f_varint(1, 5) + w.f_varint(2, 0) + w.f_bytes(6, w.f_varint(3, 9))))
        elif member in (4, 5):
            body = [draw(_field(1, "varint", draw(_INTS)))] + draw(points(2, floats))
        elif member == 7:
            body = draw(int64_list(1))
            if draw(st.booleans()):
                body.append(draw(_field(2, "bytes", draw(map_point(floats)))))
        else:
            body = draw(points(1, floats))
        parts.append(draw(_field(member, "bytes", draw(message(body, (1, 2))))))
    return draw(message(parts, (1, 3)))


@st.composite
def _rare(draw: Any, usual: st.SearchStrategy[Any], rare: st.SearchStrategy[Any]) -> Any:
    """Mostly `usual`, one draw in ten `rare` (hypothesis favours small integers: the rare branch is 9)."""
    return draw(rare) if draw(st.integers(0, 9)) == 9 else draw(usual)


@st.composite
def scenario(draw: Any) -> bytes:
    """A Scenario whose every part is drawn; mostly a valid scene, sometimes one that violates an invariant."""
    floats = _FLOATS if draw(st.integers(0, 3)) == 0 else _FINITE  # non-finite values in one scene of four
    t = draw(st.integers(1, 4))
    a = draw(st.integers(1, 3))
    ids = draw(st.lists(_rare(st.integers(0, 50), _INTS), min_size=a, max_size=a, unique=True))
    sid = draw(_rare(st.sampled_from([b"fz", b"\xff\xfe", b"id-\xe2\x82\xac"]), st.just(b"")))
    parts = [draw(_field(5, "bytes", sid))]
    ts = [draw(floats) for _ in range(t)]
    if draw(st.booleans()):
        parts.append(w.packed_doubles(1, ts))
    else:
        parts += [draw(_field(1, "double", v)) for v in ts]
    if draw(st.integers(0, 5)):
        parts.append(draw(_field(10, "varint", draw(_rare(st.integers(0, t - 1), _INTS)))))
    for track_id in ids:
        n = draw(st.integers(0, t + 1)) if draw(st.integers(0, 19)) == 19 else t  # rare: a ragged track
        body = [draw(_field(1, "varint", track_id)), draw(_field(2, "varint", draw(st.one_of(st.integers(0, 5),
                                                                                              _INTS))))]
        body += [draw(_field(3, "bytes", draw(object_state(floats)))) for _ in range(n)]
        parts.append(draw(_field(2, "bytes", draw(message(body, (1, 2, 3))))))
    for _ in range(draw(st.integers(0, t))):
        states = []
        for _ in range(draw(st.integers(0, 2))):
            ls = [draw(_field(1, "varint", draw(_INTS))), draw(_field(2, "varint", draw(_INTS)))]
            if draw(st.booleans()):
                ls.append(draw(_field(3, "bytes", draw(map_point(floats)))))
            states.append(draw(_field(1, "bytes", draw(message(ls, (1, 2, 3))))))
        parts.append(draw(_field(7, "bytes", draw(message(states, (1,))))))
    for fid in range(draw(st.integers(0, 3))):
        parts.append(draw(_field(8, "bytes", draw(map_feature(100 + fid, floats)))))
    if draw(st.integers(0, 3)):
        parts.append(draw(_field(6, "varint", draw(_rare(st.integers(0, a - 1), _INTS)))))
    for k in draw(st.lists(st.integers(0, a - 1), max_size=a, unique=True)):
        body = [draw(_field(1, "varint", k)), draw(_field(2, "varint", draw(st.one_of(st.integers(0, 3), _INTS))))]
        parts.append(draw(_field(11, "bytes", draw(message(body, (1, 2))))))
    parts += draw(int64_list(4))
    return draw(message(parts, (1, 2, 4, 5, 6, 10, 11)))


def base_payloads() -> list[bytes]:
    """Small valid Scenarios with every part the decoders handle (every map kind, signals, packed lists)."""
    from kemp_data.womd.synthetic import make_scenario

    feats = [w.map_feature(41, (w.LANE, w.lane([(0, 0), (1, 0), (2, 0)], entry=[1, 2], exit_=[3]))),
             w.map_feature(42, (w.ROAD_LINE, w.line([(0, 1), (1, 1)]))),
             w.map_feature(43, (w.STOP_SIGN, w.f_varint(1, 41) + w.f_bytes(2, w.map_point(1, 2, 3)))),
             w.map_feature(44, (w.CROSSWALK, w.polygon([(0, 0), (1, 0), (1, 1)])))]
    hand = w.scenario(features=feats, dynamic=[[w.lane_state(41, 4)], [w.lane_state(41, 5)], []],
                      extra=w.packed_varints(4, [7, 8]))
    synth = make_scenario(3, num_tracks=3, num_map_points=40, num_to_predict=1)
    del synth.timestamps_seconds[4:]  # 4 steps keep the payload small
    for tr in synth.tracks:
        del tr.states[4:]
    del synth.dynamic_map_states[4:]
    synth.current_time_index = 2
    return [hand, synth.SerializeToString()]
