"""WOMD adapter: Scenario TFRecord files → `Scene`.

Two decoders give identical scenes: "numba" (default; the wire-format decoder in `_wire.py`) and
"protobuf" (attribute access on parsed protobuf objects: the plain, slow reference).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from google.protobuf.message import DecodeError

from kemp_data.io.fs import InputPath, as_input
from kemp_data.io.tfrecord import ReadStats, Span, TFRecordError, read_tfrecord
from kemp_data.jit import njit
from kemp_data.scene import (
    NO_MAP,
    NO_SIGNALS,
    MapFeatures,
    MapKind,
    PolylineType,
    Ragged,
    Scene,
    SceneError,
    Tracks,
    TrafficSignals,
)
from kemp_data.womd._wire import decode_scenario_arrays
from kemp_data.womd.proto import parse_scenario
from kemp_data.womd.tf_example import scene_from_tf_example

Decoder = Literal["numba", "protobuf"]

# MapFeature oneof field number → MapKind (spec §10).
_KIND_OF_FIELD = {3: MapKind.LANE, 4: MapKind.ROAD_LINE, 5: MapKind.ROAD_EDGE, 7: MapKind.STOP_SIGN,
                  8: MapKind.CROSSWALK, 9: MapKind.SPEED_BUMP, 10: MapKind.DRIVEWAY}
_FIELD_OF_MEMBER = {"lane": 3, "road_line": 4, "road_edge": 5, "stop_sign": 7, "crosswalk": 8,
                    "speed_bump": 9, "driveway": 10}
_FIXED_TYPE = {7: PolylineType.STOP_SIGN, 8: PolylineType.CROSSWALK, 9: PolylineType.SPEED_BUMP,
               10: PolylineType.DRIVEWAY}


class WomdFormatError(ValueError):
    """A record is not a readable WOMD Scenario; the message names the file and record."""


def polyline_type(field_number: int, subtype: int) -> int:
    """PolylineType code of a WOMD map feature from its oneof field number and its type enum value."""
    if field_number == 3:  # LaneCenter.LaneType: UNDEFINED 0 → own code
        return int(PolylineType.LANE_UNDEFINED) if subtype == 0 else subtype
    if field_number == 4:  # RoadLineType 0..8 → 5..13
        return int(PolylineType.ROAD_LINE_UNKNOWN) + subtype
    if field_number == 5:  # RoadEdgeType 0..2 → 14..16
        return int(PolylineType.ROAD_EDGE_UNKNOWN) + subtype
    return int(_FIXED_TYPE[field_number])


# Lookup tables over (oneof field number, type enum value), for whole arrays of features at once.
_KIND_TABLE = np.zeros(11, np.int8)
_PTYPE_TABLE = np.zeros((11, 9), np.int8)
for _f, _k in _KIND_OF_FIELD.items():
    _KIND_TABLE[_f] = int(_k)
    for _s in range(9):
        _PTYPE_TABLE[_f, _s] = polyline_type(_f, min(_s, {3: 3, 4: 8, 5: 2}.get(_f, 0)))


def _ragged(counts: np.ndarray, values: np.ndarray) -> Ragged:
    offsets = np.zeros(len(counts) + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    return Ragged(offsets, values.astype(np.int64, copy=False))


@njit
def _split_f32(f32, size, heading, velocity):
    """The float32 fields of N object states, f32 (N, 6), into size (N, 3), heading (N,), velocity (N, 2)."""
    for i in range(f32.shape[0]):
        size[i, 0] = f32[i, 0]
        size[i, 1] = f32[i, 1]
        size[i, 2] = f32[i, 2]
        heading[i] = f32[i, 3]
        velocity[i, 0] = f32[i, 4]
        velocity[i, 1] = f32[i, 5]


def _tracks_from_flat(where: str, ids, types, nstates, f64, f32, valid, num_ts: int) -> tuple[Tracks, int]:
    a = len(ids)
    t = num_ts if num_ts > 0 else (int(nstates[0]) if a else 0)
    bad = np.flatnonzero(nstates != t)
    if len(bad):
        raise SceneError(f"{where}: track id {ids[bad[0]]} has {nstates[bad[0]]} states, expected {t} "
                         f"(one per timestamp)")
    f64 = f64.reshape(a, t, 3)
    size, heading, velocity = np.empty((a, t, 3), np.float32), np.empty((a, t), np.float32), \
        np.empty((a, t, 2), np.float32)
    _split_f32(np.ascontiguousarray(f32, np.float32).reshape(a * t, 6), size.reshape(a * t, 3),
               heading.reshape(a * t), velocity.reshape(a * t, 2))
    return Tracks(
        ids=ids.astype(np.int64, copy=False),
        object_type=types.astype(np.int8),
        position=np.ascontiguousarray(f64),
        size=size,
        heading=heading,
        velocity=velocity,
        valid=valid.reshape(a, t),
    ), t


def _map_from_arrays(d: dict[str, Any]) -> MapFeatures:
    """The map features of `_wire.decode_scenario_arrays`'s arrays."""
    kinds = d["map_kind"]
    keep = kinds != 0  # a feature with no oneof member carries no geometry
    npts = d["map_num_points"]
    pt_off = np.zeros(len(kinds) + 1, np.int64)
    np.cumsum(npts, out=pt_off[1:])
    if not keep.all():
        pt_keep = np.repeat(keep, npts)
        d = dict(d)
        for key, cnt_key in (("entry_lanes", "map_num_entry"), ("exit_lanes", "map_num_exit"),
                             ("stop_sign_lanes", "map_num_stop_lanes")):
            d[key] = d[key][np.repeat(keep, d[cnt_key])]
            d[cnt_key] = d[cnt_key][keep]
        d["map_points"] = d["map_points"][pt_keep]
        npts = npts[keep]
    kinds_k = kinds[keep]
    subs = d["map_subtype"][keep]
    ptypes = _PTYPE_TABLE[kinds_k, np.clip(subs, 0, _PTYPE_TABLE.shape[1] - 1)]
    with np.errstate(over="ignore"):  # a double speed limit beyond float32 becomes inf, as in scene_from_proto
        speed = d["map_speed_limit"][keep].astype(np.float32)
    return MapFeatures(
        ids=d["map_id"][keep],
        kind=_KIND_TABLE[kinds_k],
        polyline_type=ptypes,
        point_offsets=_ragged(npts, np.zeros(0)).offsets,
        points=np.ascontiguousarray(d["map_points"]),
        speed_limit_mph=speed,
        entry_lanes=_ragged(d["map_num_entry"], d["entry_lanes"]),
        exit_lanes=_ragged(d["map_num_exit"], d["exit_lanes"]),
        controlled_lanes=_ragged(d["map_num_stop_lanes"], d["stop_sign_lanes"]),
    )


def scene_from_arrays(d: dict[str, Any], *, tracks_only: bool = False) -> Scene:
    """Build a Scene from the flat arrays of `_wire.decode_scenario_arrays` (`tracks_only`: decoded without map
    and signals; the scene then shares kemp_data.scene's read-only `NO_MAP` and `NO_SIGNALS`)."""
    sid = d["scenario_id"]
    where = f"scenario {sid!r}"
    tracks, t = _tracks_from_flat(where, d["track_id"], d["track_type"], d["track_num_states"], d["state_f64"],
                                  d["state_f32"], d["state_valid"], len(d["timestamps"]))
    timestamps = d["timestamps"] if len(d["timestamps"]) else np.arange(t, dtype=np.float64) * 0.1

    mf = NO_MAP if tracks_only else _map_from_arrays(d)
    signals = NO_SIGNALS if tracks_only else TrafficSignals(
        step=np.repeat(np.arange(len(d["dyn_num_lane_states"]), dtype=np.int32), d["dyn_num_lane_states"]),
        lane_id=d["lane_state_lane"],
        state=d["lane_state_state"].astype(np.int8),
        stop_point=d["lane_state_stop_point"],
    )
    ttp = d["tracks_to_predict"]
    return Scene(
        dataset="womd",
        scenario_id=sid,
        timestamps_s=timestamps,
        current_index=d["current_time_index"],
        tracks=tracks,
        tracks_to_predict=ttp[:, 0].astype(np.int32),
        predict_difficulty=ttp[:, 1].astype(np.int8),
        sdc_index=d["sdc_track_index"] if d["has_sdc_track_index"] else -1,
        objects_of_interest=d["objects_of_interest"],
        map=mf,
        signals=signals,
    )


def scene_from_proto(msg: Any, *, tracks_only: bool = False) -> Scene:
    """Build a Scene from a parsed Scenario message by plain attribute access (the reference path)."""
    sid = msg.scenario_id
    if isinstance(sid, bytes):  # protobuf hands back a proto2 string that is not valid UTF-8 as bytes
        sid = sid.decode("utf-8", "replace")  # as the wire decoder does
    where = f"scenario {sid!r}"
    tr = msg.tracks
    states = [s for track in tr for s in track.states]
    tracks, t = _tracks_from_flat(
        where,
        np.array([x.id for x in tr], np.int64),
        np.array([x.object_type for x in tr], np.int32),
        np.array([len(x.states) for x in tr], np.int64),
        np.array([(s.center_x, s.center_y, s.center_z) for s in states], np.float64).reshape(-1, 3),
        np.array([(s.length, s.width, s.height, s.heading, s.velocity_x, s.velocity_y) for s in states],
                 np.float32).reshape(-1, 6),
        np.array([s.valid for s in states], np.bool_),
        len(msg.timestamps_seconds),
    )
    timestamps = (np.array(msg.timestamps_seconds, np.float64) if len(msg.timestamps_seconds)
                  else np.arange(t, dtype=np.float64) * 0.1)
    ids, kinds, ptypes, speeds, offsets = [], [], [], [], [0]
    points: list[tuple[float, float, float]] = []
    entry, exit_, controlled = [], [], []
    for f in msg.map_features:
        member = f.WhichOneof("feature_data")
        if member is None:
            continue
        data = getattr(f, member)
        fnum = _FIELD_OF_MEMBER[member]
        if member == "lane":
            pts, sub, speed = data.polyline, data.type, data.speed_limit_mph
        elif member in ("road_line", "road_edge"):
            pts, sub, speed = data.polyline, data.type, np.nan
        elif member == "stop_sign":
            pts, sub, speed = ([data.position] if data.HasField("position") else []), 0, np.nan
        else:
            pts, sub, speed = data.polygon, 0, np.nan
        ids.append(f.id)
        kinds.append(int(_KIND_OF_FIELD[fnum]))
        ptypes.append(polyline_type(fnum, sub))
        speeds.append(speed)
        points.extend((p.x, p.y, p.z) for p in pts)
        offsets.append(len(points))
        entry.append(list(data.entry_lanes) if member == "lane" else [])
        exit_.append(list(data.exit_lanes) if member == "lane" else [])
        controlled.append(list(data.lane) if member == "stop_sign" else [])
    with np.errstate(over="ignore"):  # a double speed limit beyond float32 becomes inf, as in scene_from_arrays
        speed_f32 = np.array(speeds, np.float32)
    mf = MapFeatures(
        ids=np.array(ids, np.int64),
        kind=np.array(kinds, np.int8),
        polyline_type=np.array(ptypes, np.int8),
        point_offsets=np.array(offsets, np.int64),
        points=np.array(points, np.float64).reshape(-1, 3),
        speed_limit_mph=speed_f32,
        entry_lanes=Ragged.from_lists(entry),
        exit_lanes=Ragged.from_lists(exit_),
        controlled_lanes=Ragged.from_lists(controlled),
    )
    steps, lanes, sstates, stops = [], [], [], []
    for i, dyn in enumerate(msg.dynamic_map_states):
        for ls in dyn.lane_states:
            steps.append(i)
            lanes.append(ls.lane)
            sstates.append(ls.state)
            stops.append((ls.stop_point.x, ls.stop_point.y, ls.stop_point.z))
    signals = TrafficSignals(np.array(steps, np.int32), np.array(lanes, np.int64), np.array(sstates, np.int8),
                             np.array(stops, np.float64).reshape(-1, 3))
    return Scene(
        dataset="womd",
        scenario_id=sid,
        timestamps_s=timestamps,
        current_index=msg.current_time_index,
        tracks=tracks,
        tracks_to_predict=np.array([r.track_index for r in msg.tracks_to_predict], np.int32),
        predict_difficulty=np.array([r.difficulty for r in msg.tracks_to_predict], np.int8),
        sdc_index=msg.sdc_track_index if msg.HasField("sdc_track_index") else -1,
        objects_of_interest=np.array(list(msg.objects_of_interest), np.int64),
        map=NO_MAP if tracks_only else mf,
        signals=NO_SIGNALS if tracks_only else signals,
    )


def looks_like_tf_example(payload: bytes) -> bool:
    """True if the payload parses as a tf.train.Example with WOMD's feature keys (the tf_example/ release).

    A tf.Example is `Features features = 1` holding `map<string, Feature> feature = 1`, so it starts with
    tag 0x0A (field 1, length-delimited), whereas a Scenario's field 1 (timestamps) is a double.
    """
    if not payload or payload[0] != 0x0A:
        return False
    head = payload[:4096]  # the first feature key sits right after two short headers
    return any(key in head for key in (b"roadgraph_samples/", b"state/", b"traffic_light_state/",
                                       b"scenario/id"))


def decode_scenario(payload: bytes, decoder: Decoder = "numba", *, tracks_only: bool = False) -> Scene:
    """Decode one serialized Scenario. Raises ValueError (DecodeError, SceneError) on bad bytes.

    `tracks_only` skips the map features and traffic signals (the scene's are kemp_data.scene's shared, read-only
    `NO_MAP` and `NO_SIGNALS`): what scoring needs, at a fraction of the cost, since the map is most of a
    scenario's bytes.
    """
    if decoder == "numba":
        return scene_from_arrays(decode_scenario_arrays(payload, tracks_only), tracks_only=tracks_only)
    if decoder == "protobuf":
        msg = parse_scenario(payload)
        if tracks_only:
            msg.ClearField("map_features")
            msg.ClearField("dynamic_map_states")
        return scene_from_proto(msg, tracks_only=tracks_only)
    raise ValueError(f"unknown decoder {decoder!r} (choose 'numba' or 'protobuf')")


@dataclass(frozen=True)
class SceneRecord:
    path: InputPath  # a local Path, or the URL it was read from
    index: int  # record index in the file
    offset: int  # byte offset of the record
    num_bytes: int  # payload size
    scene: Scene


def _first_record_format(path: InputPath) -> str:
    """"Scenario" or "tf.Example": what record 0 of a file holds ("" where it cannot be read: the reader of the
    span that holds it reports why)."""
    try:
        with contextlib.closing(read_tfrecord(path)) as records:
            first = next(records, None)
    except TFRecordError:
        return ""
    if first is None:
        return ""
    return "tf.Example" if looks_like_tf_example(first.payload) else "Scenario"


def read_womd_file(
    path: str | os.PathLike[str],
    *,
    decoder: Decoder = "numba",
    skip_corrupt: bool = False,
    stats: ReadStats | None = None,
    tracks_only: bool = False,
    span: Span | None = None,
) -> Iterator[SceneRecord]:
    """Stream the scenes of one WOMD Scenario TFRecord file (`tracks_only`: without map and signals).

    Framing errors raise `TFRecordError`; a record that is not a valid Scenario raises `WomdFormatError`
    naming the file, the record and its byte offset (with `skip_corrupt`, such records are skipped and
    counted in `stats.skipped`). `span` reads only part of the file (see `read_tfrecord`).
    Files of the tf.Example release are recognised and converted too (`kemp_data.womd.tf_example`);
    `stats.payload_format` says which format a file held. A file holds one format: a span after the first
    record also reads record 0 to learn the file's (so a file that mixes the two is an error read whole or in
    spans).
    """
    path = as_input(path)
    stats = stats if stats is not None else ReadStats()
    if span is not None and span.first_record > 0 and not stats.payload_format:
        stats.payload_format = _first_record_format(path)
    for rec in read_tfrecord(path, skip_corrupt=skip_corrupt, stats=stats, span=span):
        is_example = looks_like_tf_example(rec.payload)
        fmt = "tf.Example" if is_example else "Scenario"
        if stats.payload_format and stats.payload_format != fmt:
            raise WomdFormatError(f"{path}: record {rec.index} is a {fmt} but earlier records are "
                                  f"{stats.payload_format}s; a file holds one format")
        stats.payload_format = fmt
        try:
            scene = (scene_from_tf_example(rec.payload) if is_example
                     else decode_scenario(rec.payload, decoder, tracks_only=tracks_only))
        except (ValueError, DecodeError, IndexError) as exc:
            if skip_corrupt:
                stats.skip(rec.offset, f"record {rec.index} is not a valid {fmt}: {exc}")
                continue
            raise WomdFormatError(
                f"{path}: record {rec.index} at byte {rec.offset} is not a valid {fmt}: {exc}"
            ) from exc
        yield SceneRecord(path, rec.index, rec.offset, len(rec.payload), scene)
