"""WOMD's other release format, tf.train.Example (the `tf_example/` folders), → `Scene`.

Each record is a flat feature map: 128 agent slots with `state/{past,current,future}/<field>` (10 + 1 + 80
steps), `roadgraph_samples/{xyz,dir,id,type,valid}` (20,000 sampled map points, ~0.5 m apart) and
`traffic_light_state/{past,current,future}/<field>` (16 signal slots per step). Unused agent slots have id
-1 and no valid step; they are dropped. The roadgraph's consecutive samples of one id become one map
feature; its type codes are WOMD's roadgraph types (1-3 lanes, 6-13 road lines, 15-16 road edges, 17 stop
sign, 18 crosswalk, 19 speed bump, 20 driveway), which are also kemp's PolylineType codes. What this
release does not carry is left empty: lane speed limits (NaN), entry/exit lanes, the lanes a stop sign
controls.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from kemp_data.scene import MapFeatures, MapKind, Ragged, Scene, SceneError, Tracks, TrafficSignals
from kemp_data.womd.proto import message_class

_PARTS = (("past", 10), ("current", 1), ("future", 80))


def _kind_of_type(t: np.ndarray) -> np.ndarray:
    """Roadgraph type codes → MapKind (0 where the code is not one WOMD defines)."""
    kind = np.zeros(len(t), np.int8)
    kind[(t >= 1) & (t <= 3)] = MapKind.LANE
    kind[(t >= 6) & (t <= 13)] = MapKind.ROAD_LINE
    kind[(t >= 15) & (t <= 16)] = MapKind.ROAD_EDGE
    kind[t == 17] = MapKind.STOP_SIGN
    kind[t == 18] = MapKind.CROSSWALK
    kind[t == 19] = MapKind.SPEED_BUMP
    kind[t == 20] = MapKind.DRIVEWAY
    return kind


def _features(payload: bytes) -> dict[str, np.ndarray]:
    ex = message_class("Example").FromString(payload)
    out = {}
    for key, f in ex.features.feature.items():
        kind = f.WhichOneof("kind")
        if kind == "float_list":
            out[key] = np.array(f.float_list.value, np.float32)
        elif kind == "int64_list":
            out[key] = np.array(f.int64_list.value, np.int64)
        elif kind == "bytes_list":
            out[key] = np.array(list(f.bytes_list.value), dtype=object)
    return out


def _get(feat: dict[str, np.ndarray], key: str, shape: tuple[int, ...]) -> np.ndarray:
    if key not in feat:
        raise SceneError(f"tf.Example has no feature {key!r}")
    a = feat[key]
    if a.size != int(np.prod(shape)):
        raise SceneError(f"tf.Example feature {key!r} has {a.size} values, expected {int(np.prod(shape))}")
    return a.reshape(shape)


def scene_from_tf_example(payload: bytes) -> Scene:
    """Decode one serialized tf.Example of the WOMD tf_example/ release."""
    feat = _features(payload)
    sid = feat.get("scenario/id")
    scenario_id = sid[0].decode() if sid is not None and len(sid) else ""
    n = len(feat.get("state/id", ()))
    if n == 0:
        raise SceneError("tf.Example has no state/id feature")

    def state(field: str, dtype: Any = np.float32) -> np.ndarray:
        return np.concatenate([_get(feat, f"state/{p}/{field}", (n, k)) for p, k in _PARTS], axis=1).astype(dtype)

    valid = state("valid", np.int64) > 0
    ids = _get(feat, "state/id", (n,)).astype(np.int64)
    keep = valid.any(axis=1) & (ids >= 0)
    idx = np.flatnonzero(keep)
    steps = valid.shape[1]
    v = valid[idx]

    def masked(a: np.ndarray) -> np.ndarray:  # the release writes -1 at invalid states; store 0 as Scenario does
        return np.where(v.reshape(v.shape + (1,) * (a.ndim - 2)), a, 0)

    position = masked(np.stack([state("x"), state("y"), state("z")], -1)[idx].astype(np.float64))
    size = masked(np.stack([state("length"), state("width"), state("height")], -1)[idx])
    tracks = Tracks(
        ids=ids[idx], object_type=_get(feat, "state/type", (n,)).astype(np.int8)[idx],
        position=position, size=size.astype(np.float32),
        heading=masked(state("bbox_yaw")[idx]).astype(np.float32),
        velocity=masked(np.stack([state("velocity_x"), state("velocity_y")], -1)[idx]).astype(np.float32),
        valid=v,
    )
    new = np.full(n, -1, np.int64)
    new[idx] = np.arange(len(idx))
    ttp = np.flatnonzero((_get(feat, "state/tracks_to_predict", (n,)) > 0) & keep)
    sdc = np.flatnonzero((_get(feat, "state/is_sdc", (n,)) > 0) & keep)
    ooi = np.flatnonzero((feat.get("state/objects_of_interest", np.zeros(n)) > 0) & keep)
    difficulty = feat.get("state/difficulty_level", np.zeros(n, np.int64))[ttp].astype(np.int8)

    stamps = [feat.get(f"traffic_light_state/{p}/timestamp_micros") for p, _ in _PARTS]
    found = [s for s in stamps if s is not None]
    if len(found) == len(stamps) and sum(len(s) for s in found) == steps:
        timestamps = np.concatenate(found).astype(np.float64) / 1e6
    else:
        timestamps = np.arange(steps, dtype=np.float64) * 0.1

    # Roadgraph: runs of consecutive valid samples with one id become one feature.
    m = len(feat.get("roadgraph_samples/id", ()))
    xyz = _get(feat, "roadgraph_samples/xyz", (m, 3)).astype(np.float64)
    rid = _get(feat, "roadgraph_samples/id", (m,))
    rtype = _get(feat, "roadgraph_samples/type", (m,))
    rvalid = _get(feat, "roadgraph_samples/valid", (m,)) > 0
    kind = _kind_of_type(rtype)
    ok = rvalid & (kind > 0)
    xyz, rid, rtype, kind = xyz[ok], rid[ok], rtype[ok], kind[ok]
    new_run = np.ones(len(rid), np.bool_)
    new_run[1:] = (rid[1:] != rid[:-1]) | (rtype[1:] != rtype[:-1])
    starts = np.flatnonzero(new_run)
    offsets = np.r_[starts, len(rid)].astype(np.int64)
    f_type = rtype[starts]
    f_kind = kind[starts]
    ptype = f_type.astype(np.int8)  # kemp's PolylineType equals the roadgraph code for every kept type
    nf = len(starts)
    mf = MapFeatures(
        ids=rid[starts].astype(np.int64), kind=f_kind, polyline_type=ptype, point_offsets=offsets, points=xyz,
        speed_limit_mph=np.full(nf, np.nan, np.float32), entry_lanes=Ragged.empty(nf), exit_lanes=Ragged.empty(nf),
        controlled_lanes=Ragged.empty(nf),
    )

    # Traffic lights: (steps, 16) slots per part.
    def tl(field: str) -> np.ndarray:
        parts = []
        for p, k in _PARTS:
            a = feat.get(f"traffic_light_state/{p}/{field}")
            if a is None:
                return np.zeros((0, 0))
            parts.append(a.reshape(k, -1))
        return np.concatenate(parts, axis=0)

    tl_valid = tl("valid") > 0
    if tl_valid.size:
        step, slot = np.nonzero(tl_valid)
        stop = np.stack([tl("x"), tl("y"), tl("z")], -1)[step, slot].astype(np.float64)
        signals = TrafficSignals(step.astype(np.int32), tl("id")[step, slot].astype(np.int64),
                                 tl("state")[step, slot].astype(np.int8), stop)
    else:
        signals = TrafficSignals.empty()
    return Scene(
        dataset="womd", scenario_id=scenario_id, timestamps_s=timestamps, current_index=10, tracks=tracks,
        tracks_to_predict=new[ttp].astype(np.int32), predict_difficulty=difficulty,
        sdc_index=int(new[sdc[0]]) if len(sdc) else -1, objects_of_interest=ids[ooi], map=mf, signals=signals,
    )
