"""A numba decoder of the Scenario protobuf wire format that fills numpy arrays directly.

Reading fields through Python protobuf objects costs ~20 ms per WOMD scenario (7,500 object states and
20,000 map points, each an attribute access); this walks the bytes once, filling
arrays sized from the scenarios seen before (a second pass where they were too small), in about a millisecond.
It follows protobuf's parsing rules for what WOMD files contain: unknown fields and fields of an
unexpected wire type are skipped, the last value of a singular field wins, a singular sub-message that
appears twice is merged, repeated scalars are accepted packed or unpacked, and a `oneof` keeps its last
member. Tested field by field against the protobuf-object path (`decode="protobuf"`).

Field numbers: WOMD spec §10 (see scenario.proto). Only Scenario is decoded here.
"""

from __future__ import annotations

import inspect
import sys
from typing import Any, NamedTuple

import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from kemp_data.jit import in_cache, njit

# Indices into the counters array: how many rows of each kind a scenario has (`_SPEC` names their arrays).
(N_TIMESTAMPS, N_TRACKS, N_STATES, N_OBJECTS_OF_INTEREST, N_TRACKS_TO_PREDICT, N_MAP_FEATURES, N_MAP_POINTS,
 N_ENTRY_LANES, N_EXIT_LANES, N_STOP_SIGN_LANES, N_DYNAMIC_STATES, N_LANE_STATES) = range(12)
# Scalars array.
S_ID_POS, S_ID_LEN, S_CUR, S_SDC, S_HAS_CUR, S_HAS_SDC = range(6)

_WT_VARINT, _WT_I64, _WT_LEN, _WT_I32 = 0, 1, 2, 5
# The row argument that means "no room: check the bytes only". A numpy integer, like the np.int64(...) around
# the counter indices below: numba types a Python int constant as a literal (Literal[int](-1)) and compiles the
# callee once more for it (each extra compile: ~0.1-0.4 s of a cold start).
_NO_ROW = np.int64(-1)


class _Scratch(NamedTuple):
    """One word seen as uint64/float64 and uint32/float32: a little-endian value is assembled as an integer
    and stored once, then read back as a float (byte-wise copies would stall store forwarding)."""

    u64: np.ndarray
    f64: np.ndarray
    u32: np.ndarray
    f32: np.ndarray

    @classmethod
    def make(cls) -> _Scratch:
        u64 = np.zeros(1, np.uint64)
        u32 = np.zeros(1, np.uint32)
        return cls(u64, u64.view(np.float64), u32, u32.view(np.float32))


def _unaligned_load(ll_type: ir.Type, nb_type: types.Type) -> Any:
    """A numba intrinsic `load(buf, pos)`: the little-endian value at byte `pos` of a uint8 array, read with one
    unaligned load (no bounds check: the caller has checked that the bytes are inside the message)."""

    @intrinsic
    def load(typingctx, arr, pos):  # numba intrinsic protocol
        def codegen(context, builder, sig, args):
            data = context.make_array(sig.args[0])(context, builder, args[0]).data
            ptr = builder.bitcast(builder.gep(data, [args[1]]), ll_type.as_pointer())
            return builder.load(ptr, align=1, typ=ll_type)

        return nb_type(arr, types.intp), codegen

    return load


if sys.byteorder == "little":  # one load per value
    _ld_f64 = _unaligned_load(ir.DoubleType(), types.float64)
    _ld_f32 = _unaligned_load(ir.FloatType(), types.float32)
else:  # pragma: no cover - big-endian hosts: assemble the bytes

    @njit
    def _ld_f64(buf, pos):
        u = np.zeros(1, np.uint64)
        for k in range(8):
            u[0] |= np.uint64(buf[pos + k]) << np.uint64(8 * k)
        return u.view(np.float64)[0]

    @njit
    def _ld_f32(buf, pos):
        u = np.zeros(1, np.uint32)
        for k in range(4):
            u[0] |= np.uint32(buf[pos + k]) << np.uint32(8 * k)
        return u.view(np.float32)[0]


@njit
def _varint(buf, pos, end):
    if pos < end and buf[pos] < 0x80:  # fast path: tags and small values are one byte
        return np.int64(buf[pos]), pos + 1
    result = 0
    shift = 0
    while pos < end and shift < 64:  # at most 10 bytes
        b = np.int64(buf[pos])
        pos += 1
        result |= (b & 0x7F) << shift
        if b < 0x80:
            return result, pos
        shift += 7
    raise ValueError("truncated or over-long varint")


@njit
def _tag(buf, pos, end):
    """A field key, checked as protobuf does: at most 5 bytes, below 2^32, field number not 0."""
    if pos < end and 8 <= buf[pos] < 0x80:  # fast path: a one-byte key of field 1..15
        return np.int64(buf[pos]), pos + 1
    tag, p = _varint(buf, pos, end)
    if tag < 8 or tag > 0xFFFFFFFF or p - pos > 5:
        raise ValueError("invalid field key (field number 0, above 2^29 - 1, or a key longer than 5 bytes)")
    return tag, p


@njit
def _skip(buf, pos, end, wt):
    if wt == _WT_VARINT:
        _, pos = _varint(buf, pos, end)
    elif wt == _WT_I64:
        pos += 8
    elif wt == _WT_LEN:
        _, pos = _len(buf, pos, end)
    elif wt == _WT_I32:
        pos += 4
    else:  # groups (3, 4) do not occur in these messages; codes 6, 7 are invalid
        raise ValueError("unsupported wire type (a group, or an invalid code 6 or 7)")
    if pos <= end:
        return pos
    raise ValueError("fixed-width field runs past its message")


@njit
def _len(buf, pos, end):
    n, p = _varint(buf, pos, end)
    if 0 <= n <= end - p and p - pos <= 5:  # protobuf reads a length as a varint of at most 5 bytes
        return p, p + n
    raise ValueError("length-delimited field runs past its message or its length is over-long")


@njit
def _f64(buf, pos, end, scr):
    """The little-endian double at pos, and the position after it."""
    if pos + 8 <= end:
        u = np.uint64(0)
        for k in range(8):
            u |= np.uint64(buf[pos + k]) << np.uint64(8 * k)
        scr.u64[0] = u
        return scr.f64[0], pos + 8
    raise ValueError("truncated fixed64 field")


@njit
def _f32(buf, pos, end, scr):
    if pos + 4 <= end:
        u = np.uint32(0)
        for k in range(4):
            u |= np.uint32(buf[pos + k]) << np.uint32(8 * k)
        scr.u32[0] = u
        return scr.f32[0], pos + 4
    raise ValueError("truncated fixed32 field")


@njit
def _count_varints(buf, pos, end):
    n = 0
    for i in range(pos, end):
        if buf[i] < 0x80:
            n += 1
    return n


@njit
def _map_point(buf, pos, end, out, row, scr):
    """Merge a MapPoint into out[row] (fields absent in the bytes keep their value)."""
    while pos < end:
        tag, pos = _tag(buf, pos, end)
        fn, wt = tag >> 3, tag & 7
        if 1 <= fn <= 3 and wt == _WT_I64:
            v, pos = _f64(buf, pos, end, scr)
            if row >= 0:
                out[row, fn - 1] = v
        else:
            pos = _skip(buf, pos, end, wt)


@njit
def _int64s(buf, pos, end, wt, cnt, ci, out):
    """A repeated int64 field occurrence, packed or not: append to out at cnt[ci] (the values that fit; all are
    counted)."""
    if wt == _WT_VARINT:
        v, pos = _varint(buf, pos, end)
        if cnt[ci] < out.shape[0]:
            out[cnt[ci]] = v
        cnt[ci] += 1
        return pos, 1
    s, e = _len(buf, pos, end)
    if cnt[ci] + (e - s) > out.shape[0]:  # may not fit (a varint has at least one byte): count them only
        k = _count_varints(buf, s, e)
        if cnt[ci] + k > out.shape[0]:
            cnt[ci] += k
            return e, k
    k = 0
    p = s
    while p < e:
        v, p = _varint(buf, p, e)
        out[cnt[ci]] = v
        cnt[ci] += 1
        k += 1
    return e, k


@njit
def _state_layout(buf, pos):
    """True if the 59 bytes at pos are tags 2..11 in order with one value each (the usual encoding)."""
    return ((buf[pos] == 0x11) & (buf[pos + 9] == 0x19) & (buf[pos + 18] == 0x21) & (buf[pos + 27] == 0x2D)
            & (buf[pos + 32] == 0x35) & (buf[pos + 37] == 0x3D) & (buf[pos + 42] == 0x45)
            & (buf[pos + 47] == 0x4D) & (buf[pos + 52] == 0x55) & (buf[pos + 57] == 0x58) & (buf[pos + 58] < 0x80))


@njit
def _object_state(buf, pos, end, row, st_f64, st_f32, st_valid, scr):
    """General ObjectState decoding (any field order, missing or repeated fields) into row `row`, or only a
    walk over the fields if row < 0."""
    fill = row >= 0
    if fill:
        for k in range(3):
            st_f64[row, k] = 0.0
        for k in range(6):
            st_f32[row, k] = 0.0
        st_valid[row] = False
    while pos < end:
        tag, pos = _tag(buf, pos, end)
        fn, wt = tag >> 3, tag & 7
        if 2 <= fn <= 4 and wt == _WT_I64:
            v, pos = _f64(buf, pos, end, scr)
            if fill:
                st_f64[row, fn - 2] = v
        elif 5 <= fn <= 10 and wt == _WT_I32:
            f, pos = _f32(buf, pos, end, scr)
            if fill:
                st_f32[row, fn - 5] = f
        elif fn == 11 and wt == _WT_VARINT:
            v, pos = _varint(buf, pos, end)
            if fill:
                st_valid[row] = v != 0
        else:
            pos = _skip(buf, pos, end, wt)


@njit
def _state_run(buf, p, e, row0, st_f64, st_f32, st_valid, scr):
    """Decode consecutive `states` fields of a Track (the first tag already read) in a tight loop."""
    k = 0
    while True:
        if p < e and buf[p] < 0x80 and buf[p] < e - p:  # a one-byte length inside the message (inline: a call
            s3 = p + 1  # per state costs more than the whole fast path)
            e3 = s3 + buf[p]
        else:
            s3, e3 = _len(buf, p, e)
        r = row0 + k
        if r >= st_f64.shape[0]:
            _object_state(buf, s3, e3, _NO_ROW, st_f64, st_f32, st_valid, scr)  # no room: check the bytes only
        elif e3 - s3 == 59 and _state_layout(buf, s3):
            # fast path, kept in this loop (numba inlining of the general decoder is slower than a call)
            for j in range(3):
                st_f64[r, j] = _ld_f64(buf, s3 + 1 + 9 * j)
            for j in range(6):
                st_f32[r, j] = _ld_f32(buf, s3 + 28 + 5 * j)
            st_valid[r] = buf[s3 + 58] != 0
        elif (e3 - s3 == 2 and buf[s3] == 0x58 and buf[s3 + 1] < 0x80) or (
                e3 - s3 == 11 and buf[s3] == 0x21 and buf[s3 + 9] == 0x58 and buf[s3 + 10] < 0x80):
            # an invalid step: `valid` alone, or center_z and `valid` (how WOMD writes the steps of a track
            # before it appears and after it leaves); every other field is 0
            for j in range(3):
                st_f64[r, j] = 0.0
            for j in range(6):
                st_f32[r, j] = 0.0
            if e3 - s3 == 11:
                st_f64[r, 2] = _ld_f64(buf, s3 + 1)
            st_valid[r] = buf[e3 - 1] != 0
        else:
            _object_state(buf, s3, e3, r, st_f64, st_f32, st_valid, scr)
        k += 1
        p = e3
        if p >= e or buf[p] != 0x1A:  # next field is not another state (field 3, length-delimited)
            return p, k
        p += 1


@njit
def _point_run(buf, q, e, tag, row0, pts, scr):
    """Decode consecutive MapPoint fields with the same one-byte tag (the first tag already read)."""
    k = 0
    while True:
        if q < e and buf[q] < 0x80 and buf[q] < e - q:  # a one-byte length inside the message, inline
            s4 = q + 1
            e4 = s4 + buf[q]
        else:
            s4, e4 = _len(buf, q, e)
        r = row0 + k
        if r >= pts.shape[0]:
            _map_point(buf, s4, e4, pts, _NO_ROW, scr)  # no room: check the bytes only
        elif e4 - s4 == 27 and (buf[s4] == 0x09) & (buf[s4 + 9] == 0x11) & (buf[s4 + 18] == 0x19):
            # fast path: x, y, z present once each, in field order (how WOMD files are written)
            pts[r, 0] = _ld_f64(buf, s4 + 1)
            pts[r, 1] = _ld_f64(buf, s4 + 10)
            pts[r, 2] = _ld_f64(buf, s4 + 19)
        else:
            pts[r, 0] = 0.0
            pts[r, 1] = 0.0
            pts[r, 2] = 0.0
            _map_point(buf, s4, e4, pts, r, scr)
        k += 1
        q = e4
        if q >= e or buf[q] != tag:
            return q, k
        q += 1


@njit
def _decode(buf, scr, skip_map, cnt, sc,
            timestamps, track_id, track_type, track_num_states, state_f64, state_f32, state_valid,
            objects_of_interest, tracks_to_predict,
            map_id, map_kind, map_subtype, map_speed_limit, map_num_points, map_num_entry, map_num_exit,
            map_num_stop_lanes, map_points, entry_lanes, exit_lanes, stop_sign_lanes,
            dyn_num_lane_states, lane_state_lane, lane_state_state, lane_state_stop_point):
    end = len(buf)
    pos = np.int64(0)  # not the literal 0: numba would compile _tag for it as well
    while pos < end:
        tag, pos = _tag(buf, pos, end)
        fn, wt = tag >> 3, tag & 7
        if fn == 1 and wt == _WT_I64:  # timestamps_seconds, unpacked
            v, pos = _f64(buf, pos, end, scr)
            if cnt[N_TIMESTAMPS] < timestamps.shape[0]:
                timestamps[cnt[N_TIMESTAMPS]] = v
            cnt[N_TIMESTAMPS] += 1
        elif fn == 1 and wt == _WT_LEN:  # timestamps_seconds, packed
            s, e = _len(buf, pos, end)
            if (e - s) % 8 != 0:
                raise ValueError("packed double field length is not a multiple of 8")
            for p in range(s, e, 8):
                v, _ = _f64(buf, p, e, scr)
                if cnt[N_TIMESTAMPS] < timestamps.shape[0]:
                    timestamps[cnt[N_TIMESTAMPS]] = v
                cnt[N_TIMESTAMPS] += 1
            pos = e
        elif fn == 2 and wt == _WT_LEN:  # tracks
            s, e = _len(buf, pos, end)
            t = cnt[N_TRACKS]
            nst = 0
            fill = t < track_id.shape[0]
            if fill:
                track_id[t] = 0
                track_type[t] = 0
            p = s
            while p < e:
                tg, p = _tag(buf, p, e)
                f2, w2 = tg >> 3, tg & 7
                if f2 == 1 and w2 == _WT_VARINT:
                    v, p = _varint(buf, p, e)
                    if fill:
                        track_id[t] = np.int32(v)
                elif f2 == 2 and w2 == _WT_VARINT:
                    v, p = _varint(buf, p, e)
                    if fill and 0 <= np.int32(v) <= 4:  # proto2 closed enum (an int32): unknown values are not stored
                        track_type[t] = np.int32(v)
                elif f2 == 3 and w2 == _WT_LEN:
                    p, k = _state_run(buf, p, e, cnt[N_STATES], state_f64, state_f32, state_valid, scr)
                    cnt[N_STATES] += k
                    nst += k
                else:
                    p = _skip(buf, p, e, w2)
            if fill:
                track_num_states[t] = nst
            cnt[N_TRACKS] += 1
            pos = e
        elif fn == 4:  # objects_of_interest (int32, packed or not)
            if wt == _WT_VARINT or wt == _WT_LEN:
                pos, _ = _int64s(buf, pos, end, wt, cnt, np.int64(N_OBJECTS_OF_INTEREST), objects_of_interest)
            else:
                pos = _skip(buf, pos, end, wt)
        elif fn == 5 and wt == _WT_LEN:  # scenario_id
            s, e = _len(buf, pos, end)
            sc[S_ID_POS] = s
            sc[S_ID_LEN] = e - s
            pos = e
        elif fn == 6 and wt == _WT_VARINT:
            v, pos = _varint(buf, pos, end)
            sc[S_SDC] = np.int32(v)
            sc[S_HAS_SDC] = 1
        elif fn == 10 and wt == _WT_VARINT:
            v, pos = _varint(buf, pos, end)
            sc[S_CUR] = np.int32(v)
            sc[S_HAS_CUR] = 1
        elif fn == 11 and wt == _WT_LEN:  # tracks_to_predict
            s, e = _len(buf, pos, end)
            r = cnt[N_TRACKS_TO_PREDICT]
            fill = r < tracks_to_predict.shape[0]
            if fill:
                tracks_to_predict[r, 0] = 0
                tracks_to_predict[r, 1] = 0
            p = s
            while p < e:
                tg, p = _tag(buf, p, e)
                f2, w2 = tg >> 3, tg & 7
                if (f2 == 1 or f2 == 2) and w2 == _WT_VARINT:
                    v, p = _varint(buf, p, e)
                    if fill and (f2 == 1 or 0 <= np.int32(v) <= 2):
                        tracks_to_predict[r, f2 - 1] = np.int32(v)
                else:
                    p = _skip(buf, p, e, w2)
            cnt[N_TRACKS_TO_PREDICT] += 1
            pos = e
        elif fn == 7 and wt == _WT_LEN and not skip_map:  # dynamic_map_states
            s, e = _len(buf, pos, end)
            d = cnt[N_DYNAMIC_STATES]
            n = 0
            fill_d = d < dyn_num_lane_states.shape[0]
            p = s
            while p < e:
                tg, p = _tag(buf, p, e)
                f2, w2 = tg >> 3, tg & 7
                if f2 == 1 and w2 == _WT_LEN:
                    s3, e3 = _len(buf, p, e)
                    r = cnt[N_LANE_STATES]
                    fill = r < lane_state_lane.shape[0]
                    if fill:
                        lane_state_lane[r] = 0
                        lane_state_state[r] = 0
                        lane_state_stop_point[r, 0] = 0.0
                        lane_state_stop_point[r, 1] = 0.0
                        lane_state_stop_point[r, 2] = 0.0
                    q = s3
                    # fast path: lane (a 1- or 2-byte varint), state (1 byte), stop_point (27 bytes: x, y, z),
                    # once each and in field order, how WOMD writes them; then nothing is left to parse
                    q2 = -1
                    if e3 - s3 >= 33 and buf[s3] == 0x08:
                        if buf[s3 + 1] < 0x80:
                            q2 = s3 + 2
                        elif buf[s3 + 2] < 0x80:
                            q2 = s3 + 3
                    if (q2 >= 0 and q2 + 31 == e3 and buf[q2] == 0x10 and buf[q2 + 1] < 0x80 and buf[q2 + 2] == 0x1A
                            and buf[q2 + 3] == 27 and buf[q2 + 4] == 0x09 and buf[q2 + 13] == 0x11
                            and buf[q2 + 22] == 0x19):
                        if fill:
                            lane = np.int64(buf[s3 + 1])
                            if q2 == s3 + 3:
                                lane = (lane & 0x7F) | (np.int64(buf[s3 + 2]) << 7)
                            lane_state_lane[r] = lane
                            if buf[q2 + 1] <= 8:
                                lane_state_state[r] = np.int32(buf[q2 + 1])
                            lane_state_stop_point[r, 0] = _ld_f64(buf, q2 + 5)
                            lane_state_stop_point[r, 1] = _ld_f64(buf, q2 + 14)
                            lane_state_stop_point[r, 2] = _ld_f64(buf, q2 + 23)
                        q = e3
                    while q < e3:
                        tg3, q = _tag(buf, q, e3)
                        f3, w3 = tg3 >> 3, tg3 & 7
                        if f3 == 1 and w3 == _WT_VARINT:
                            v, q = _varint(buf, q, e3)
                            if fill:
                                lane_state_lane[r] = v
                        elif f3 == 2 and w3 == _WT_VARINT:
                            v, q = _varint(buf, q, e3)
                            if fill and 0 <= np.int32(v) <= 8:
                                lane_state_state[r] = np.int32(v)
                        elif f3 == 3 and w3 == _WT_LEN:
                            s4, e4 = _len(buf, q, e3)
                            _map_point(buf, s4, e4, lane_state_stop_point, r if fill else _NO_ROW, scr)
                            q = e4
                        else:
                            q = _skip(buf, q, e3, w3)
                    cnt[N_LANE_STATES] += 1
                    n += 1
                    p = e3
                else:
                    p = _skip(buf, p, e, w2)
            if fill_d:
                dyn_num_lane_states[d] = n
            cnt[N_DYNAMIC_STATES] += 1
            pos = e
        elif fn == 8 and wt == _WT_LEN and not skip_map:  # map_features
            s, e = _len(buf, pos, end)
            pos = e
            m = cnt[N_MAP_FEATURES]
            fill = m < map_id.shape[0]
            kind = 0
            pt0, en0, ex0, sl0 = cnt[N_MAP_POINTS], cnt[N_ENTRY_LANES], cnt[N_EXIT_LANES], cnt[N_STOP_SIGN_LANES]
            single_pt = -1  # row of the stop sign position, merged if it appears twice
            fid = 0
            sub = 0
            speed = np.nan
            p = s
            while p < e:
                tg, p = _tag(buf, p, e)
                f2, w2 = tg >> 3, tg & 7
                if f2 == 1 and w2 == _WT_VARINT:
                    fid, p = _varint(buf, p, e)
                    continue
                if not ((3 <= f2 <= 5 or 7 <= f2 <= 10) and w2 == _WT_LEN):
                    p = _skip(buf, p, e, w2)
                    continue
                if f2 != kind:  # a new oneof member replaces the previous one
                    kind = f2
                    # its rows go
                    cnt[N_MAP_POINTS], cnt[N_ENTRY_LANES] = pt0, en0
                    cnt[N_EXIT_LANES], cnt[N_STOP_SIGN_LANES] = ex0, sl0
                    single_pt = -1
                    sub = 0
                    speed = np.nan
                    if kind == 3:
                        speed = 0.0
                s3, e3 = _len(buf, p, e)
                p = e3
                q = s3
                while q < e3:
                    tg3, q = _tag(buf, q, e3)
                    f3, w3 = tg3 >> 3, tg3 & 7
                    if kind == 3 and f3 == 1 and w3 == _WT_I64:
                        speed, q = _f64(buf, q, e3, scr)
                    elif (kind == 3 or kind == 4 or kind == 5) and f3 == (2 if kind == 3 else 1) and w3 == _WT_VARINT:
                        v, q = _varint(buf, q, e3)
                        if 0 <= np.int32(v) <= (3 if kind == 3 else (8 if kind == 4 else 2)):
                            sub = np.int32(v)
                    elif ((kind == 3 and f3 == 8) or ((kind == 4 or kind == 5) and f3 == 2)
                          or (kind >= 8 and f3 == 1)) and w3 == _WT_LEN:
                        q, k = _point_run(buf, q, e3, tg3, cnt[N_MAP_POINTS], map_points, scr)
                        cnt[N_MAP_POINTS] += k
                    elif kind == 3 and f3 == 9 and (w3 == _WT_VARINT or w3 == _WT_LEN):
                        q, _ = _int64s(buf, q, e3, w3, cnt, np.int64(N_ENTRY_LANES), entry_lanes)
                    elif kind == 3 and f3 == 10 and (w3 == _WT_VARINT or w3 == _WT_LEN):
                        q, _ = _int64s(buf, q, e3, w3, cnt, np.int64(N_EXIT_LANES), exit_lanes)
                    elif kind == 7 and f3 == 1 and (w3 == _WT_VARINT or w3 == _WT_LEN):
                        q, _ = _int64s(buf, q, e3, w3, cnt, np.int64(N_STOP_SIGN_LANES), stop_sign_lanes)
                    elif kind == 7 and f3 == 2 and w3 == _WT_LEN:
                        s4, e4 = _len(buf, q, e3)
                        if single_pt < 0:
                            single_pt = cnt[N_MAP_POINTS]
                            if single_pt < map_points.shape[0]:
                                map_points[single_pt, 0] = 0.0
                                map_points[single_pt, 1] = 0.0
                                map_points[single_pt, 2] = 0.0
                            cnt[N_MAP_POINTS] += 1
                        row = single_pt if single_pt < map_points.shape[0] else _NO_ROW
                        _map_point(buf, s4, e4, map_points, row, scr)
                        q = e4
                    else:
                        q = _skip(buf, q, e3, w3)
            if fill:
                map_id[m] = fid
                map_kind[m] = kind
                map_subtype[m] = sub
                map_speed_limit[m] = speed
                map_num_points[m] = cnt[N_MAP_POINTS] - pt0
                map_num_entry[m] = cnt[N_ENTRY_LANES] - en0
                map_num_exit[m] = cnt[N_EXIT_LANES] - ex0
                map_num_stop_lanes[m] = cnt[N_STOP_SIGN_LANES] - sl0
            cnt[N_MAP_FEATURES] += 1
        else:
            pos = _skip(buf, pos, end, wt)
    return 0


_SPEC = {  # output key: (counter, row shape, dtype)
    "timestamps": (N_TIMESTAMPS, (), np.float64),
    "track_id": (N_TRACKS, (), np.int64),
    "track_type": (N_TRACKS, (), np.int32),
    "track_num_states": (N_TRACKS, (), np.int64),
    "state_f64": (N_STATES, (3,), np.float64),
    "state_f32": (N_STATES, (6,), np.float32),
    "state_valid": (N_STATES, (), np.bool_),
    "objects_of_interest": (N_OBJECTS_OF_INTEREST, (), np.int64),
    "tracks_to_predict": (N_TRACKS_TO_PREDICT, (2,), np.int64),
    "map_id": (N_MAP_FEATURES, (), np.int64),
    "map_kind": (N_MAP_FEATURES, (), np.int32),
    "map_subtype": (N_MAP_FEATURES, (), np.int32),
    "map_speed_limit": (N_MAP_FEATURES, (), np.float64),
    "map_num_points": (N_MAP_FEATURES, (), np.int64),
    "map_num_entry": (N_MAP_FEATURES, (), np.int64),
    "map_num_exit": (N_MAP_FEATURES, (), np.int64),
    "map_num_stop_lanes": (N_MAP_FEATURES, (), np.int64),
    "map_points": (N_MAP_POINTS, (3,), np.float64),
    "entry_lanes": (N_ENTRY_LANES, (), np.int64),
    "exit_lanes": (N_EXIT_LANES, (), np.int64),
    "stop_sign_lanes": (N_STOP_SIGN_LANES, (), np.int64),
    "dyn_num_lane_states": (N_DYNAMIC_STATES, (), np.int64),
    "lane_state_lane": (N_LANE_STATES, (), np.int64),
    "lane_state_state": (N_LANE_STATES, (), np.int32),
    "lane_state_stop_point": (N_LANE_STATES, (3,), np.float64),
}
# `_decode` takes the arrays by the names of `_SPEC`: the call passes them in the order of its parameters.
_DECODE_ARRAYS = tuple(inspect.signature(_decode.py_func).parameters)[5:]
assert sorted(_DECODE_ARRAYS) == sorted(_SPEC), "_decode's parameters must be the keys of _SPEC"


def decode_scenario_arrays(payload: bytes, tracks_only: bool = False) -> dict[str, np.ndarray | int | str | bool]:
    """Decode one serialized Scenario into flat arrays (see `_SPEC` for the keys). Raises ValueError on bad bytes.

    The array sizes are guessed from the densest scenarios decoded so far in this process (rows per payload byte
    of each kind, plus slack), which makes one pass over the bytes the usual case; the output does not depend
    on the guess.
    """
    cap = (_DENSITY * (len(payload) * _SLACK)).astype(np.int64)
    absurd = int(cap @ _ROW_BYTES) > _MAX_GUESS_FACTOR * len(payload) + (1 << 20)
    if absurd:  # an odd scenario before (rows of a few bytes each) made the guess absurd: count first, and
        cap[:] = 0  # let this scenario's density replace it
    out, cnt = _decode_arrays(payload, cap, tracks_only)
    if len(payload):
        if absurd:
            _DENSITY[:] = cnt / len(payload)
        else:
            np.maximum(_DENSITY, cnt / len(payload), out=_DENSITY)
    return out


# Rows per payload byte of each counter, the most seen so far in this process: the first guess of the array sizes
# of the next scenario. Only a guess: a scenario denser than any before takes a second pass.
_DENSITY = np.zeros(12)
_SLACK = 1.125
# Bytes of one row of each counter's arrays, and the most the guessed arrays may take per payload byte (real
# scenarios need ~1.3; rows of a few bytes each, as in fuzzed or odd files, could push a density-based guess
# to tens of times the payload, which a memory limit on the address space would refuse).
_ROW_BYTES = np.zeros(12, np.int64)
for _c, _shape, _dtype in _SPEC.values():
    _ROW_BYTES[_c] += int(np.prod(_shape, dtype=np.int64)) * np.dtype(_dtype).itemsize
_MAX_GUESS_FACTOR = 8


def _decode_arrays(payload: bytes, cap: np.ndarray, tracks_only: bool) -> tuple[dict[str, Any], np.ndarray]:
    """Decode into arrays of cap[counter] rows first. The decoder writes the rows that fit and counts them all;
    if a count exceeds its array, the counts are exact (the rows of a oneof member replaced by a later one are
    taken back), so a second pass into arrays of exactly those sizes fills everything. np.empty is safe: the
    decoder writes every field of every row it keeps (defaults included). Returns (arrays, counts)."""
    buf = np.frombuffer(payload, np.uint8)
    scr = _Scratch.make()
    cnt = np.zeros(12, np.int64)
    sc = np.zeros(6, np.int64)
    out: dict[str, Any] = {k: np.empty((cap[c], *shape), dtype) for k, (c, shape, dtype) in _SPEC.items()}
    _decode(buf, scr, tracks_only, cnt, sc, *[out[k] for k in _DECODE_ARRAYS])
    if (cnt > cap).any():
        exact = cnt.copy()
        cnt[:] = 0
        sc[:] = 0
        out = {k: np.empty((exact[c], *shape), dtype) for k, (c, shape, dtype) in _SPEC.items()}
        _decode(buf, scr, tracks_only, cnt, sc, *[out[k] for k in _DECODE_ARRAYS])
    out = {k: out[k][: cnt[c]] for k, (c, _, _) in _SPEC.items()}
    # objects_of_interest is int32 on the wire: protobuf keeps the low 32 bits of the varint, as for track ids.
    out["objects_of_interest"] = out["objects_of_interest"].astype(np.int32).astype(np.int64)
    out["scenario_id"] = bytes(payload[sc[S_ID_POS] : sc[S_ID_POS] + sc[S_ID_LEN]]).decode("utf-8", "replace")
    out["current_time_index"] = int(sc[S_CUR])
    out["sdc_track_index"] = int(sc[S_SDC])
    out["has_current_time_index"] = bool(sc[S_HAS_CUR])
    out["has_sdc_track_index"] = bool(sc[S_HAS_SDC])
    return out, cnt


__all__ = ["decode_scenario_arrays"]


def decoder_in_cache() -> bool:
    """Whether the wire decoder, the largest kernel of a WOMD command, is in numba's on-disk cache (a first run on
    this machine compiles it: kemp_cli._warm)."""
    return in_cache(_decode)
