"""Scene → agent-centric samples: one per target agent, every array in that agent's frame.

The agent frame of a target has its origin at the target's (x, y) at the current step and its +x axis
along the target's heading at that step. `to_agent_frame` / `to_world_frame` convert between frames;
each sample keeps `origin_x`, `origin_y`, `origin_heading` (world frame) to go back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kemp_data.scene import POLYGON_KINDS, ObjectType, Scene
from kemp_data.vectorize import _kernels
from kemp_data.vectorize.config import VectorizeConfig


def to_agent_frame(xy: np.ndarray, origin_xy: np.ndarray, heading: float) -> np.ndarray:
    """(..., 2) world-frame points → the frame at origin_xy rotated by heading (float64)."""
    c, s = np.cos(heading), np.sin(heading)
    d = np.asarray(xy, np.float64) - origin_xy
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_world_frame(xy: np.ndarray, origin_xy: np.ndarray, heading: float) -> np.ndarray:
    """Inverse of `to_agent_frame` (float64)."""
    c, s = np.cos(heading), np.sin(heading)
    p = np.asarray(xy, np.float64)
    return np.stack([c * p[..., 0] - s * p[..., 1], s * p[..., 0] + c * p[..., 1]], axis=-1) + origin_xy


def _rotate(v: np.ndarray, heading: float) -> np.ndarray:
    c, s = np.cos(heading), np.sin(heading)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True, eq=False)
class MapSegments:
    """A scene's map split into fixed-length segments, world frame. S segments of P points."""

    xy: np.ndarray  # (S, P, 2) float64
    direction: np.ndarray  # (S, P, 2) float64, unit vectors
    valid: np.ndarray  # (S, P) bool
    feature_index: np.ndarray  # (S,) int64, index into scene.map

    @staticmethod
    def from_scene(scene: Scene, points_per_segment: int, break_distance_m: float) -> MapSegments:
        m = scene.map
        closed = np.isin(m.kind, [int(k) for k in POLYGON_KINDS])
        pts = np.ascontiguousarray(m.points)
        n = _kernels.count_segments(m.point_offsets, pts, closed, break_distance_m, points_per_segment)
        xy = np.zeros((n, points_per_segment, 2))
        direction = np.zeros((n, points_per_segment, 2))
        valid = np.zeros((n, points_per_segment), np.bool_)
        feat = np.zeros(n, np.int64)
        k = _kernels.split_segments(m.point_offsets, pts, closed, break_distance_m, points_per_segment,
                                    xy, direction, valid, feat)
        assert k == n
        return MapSegments(xy, direction, valid, feat)


def select_targets(scene: Scene, config: VectorizeConfig) -> tuple[np.ndarray, int]:
    """Track indices to make samples for, and how many requested targets were skipped (invalid now)."""
    valid_now = scene.tracks.valid[:, scene.current_index]
    if config.targets == "tracks_to_predict":
        idx = scene.tracks_to_predict.astype(np.int64)
    else:
        idx = np.arange(scene.tracks.num_tracks)
    if config.target_types:
        idx = idx[np.isin(scene.tracks.object_type[idx], [int(t) for t in config.target_types])]
    keep = valid_now[idx]
    skipped = int((~keep).sum()) if config.targets == "tracks_to_predict" else 0
    return idx[keep], skipped


def vectorize_scene(scene: Scene, config: VectorizeConfig) -> tuple[dict[str, np.ndarray], int]:
    """All samples of one scene as column arrays with a leading sample axis, and the skipped-target count.

    Column names, dtypes and shapes are those of `kemp_data.shards.schema.columns(config)`.
    """
    targets, skipped = select_targets(scene, config)
    segments = MapSegments.from_scene(scene, config.points_per_polyline, config.break_distance_m)
    rows = [_sample(scene, int(t), segments, config) for t in targets]
    from kemp_data.shards.schema import columns

    spec = columns(config)
    out = {}
    for name, (dtype, shape) in spec.items():
        if rows:
            out[name] = np.stack([r[name] for r in rows]).astype(dtype, copy=False)
        else:
            out[name] = np.zeros((0, *shape), dtype)
    return out, skipped


def _pad(a: np.ndarray, n: int, fill: int = 0) -> np.ndarray:
    """Pad (or keep) the leading axis of `a` to length n."""
    out = np.full((n, *a.shape[1:]), fill, a.dtype)
    out[: len(a)] = a[:n]
    return out


def _window(scene: Scene, start: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Step indices start..start+length-1 clipped to the scene, and which of them exist."""
    steps = np.arange(start, start + length)
    exists = (steps >= 0) & (steps < scene.tracks.num_steps)
    return np.clip(steps, 0, scene.tracks.num_steps - 1), exists


def _sample(scene: Scene, t: int, segments: MapSegments, cfg: VectorizeConfig) -> dict[str, np.ndarray]:
    tr = scene.tracks
    cur = scene.current_index
    origin = tr.position[t, cur, :2].copy()
    heading = float(tr.heading[t, cur])
    out: dict[str, np.ndarray] = {}

    out["scenario_id"] = np.array(scene.scenario_id)
    out["track_id"] = np.array(tr.ids[t], np.int64)
    out["track_index"] = np.array(t, np.int32)
    out["object_type"] = np.array(tr.object_type[t], np.int8)
    hit = np.flatnonzero(scene.tracks_to_predict == t)
    out["difficulty"] = np.array(scene.predict_difficulty[hit[0]] if len(hit) else 0, np.int8)
    out["is_sdc"] = np.array(t == scene.sdc_index)
    out["origin_x"] = np.array(origin[0])
    out["origin_y"] = np.array(origin[1])
    out["origin_heading"] = np.array(heading)

    def states(track_idx: np.ndarray | int, steps: np.ndarray, exists: np.ndarray, prefix: str) -> None:
        valid = tr.valid[track_idx][..., steps] & exists
        xy = to_agent_frame(tr.position[track_idx][..., steps, :2], origin, heading)
        out[f"{prefix}_xy"] = np.where(valid[..., None], xy, 0.0)
        out[f"{prefix}_heading"] = np.where(valid, wrap_angle(tr.heading[track_idx][..., steps] - heading), 0.0)
        out[f"{prefix}_vel"] = np.where(valid[..., None], _rotate(tr.velocity[track_idx][..., steps, :], heading), 0.0)
        out[f"{prefix}_valid"] = valid

    hsteps, hexists = _window(scene, cur - cfg.num_history + 1, cfg.num_history)
    fsteps, fexists = _window(scene, cur + 1, cfg.num_future)
    states(t, hsteps, hexists, "hist")
    out["hist_size"] = np.where(out["hist_valid"][:, None], tr.size[t][hsteps, :2], 0.0)
    states(t, fsteps, fexists, "fut")

    # Neighbours: other agents seen during the history, nearest (at their last seen history position) first.
    hvalid = tr.valid[:, hsteps] & hexists
    seen = hvalid.any(axis=1)
    seen[t] = False
    cand = np.flatnonzero(seen)
    last = hvalid[cand].shape[1] - 1 - np.argmax(hvalid[cand][:, ::-1], axis=1)
    last_xy = tr.position[cand, hsteps[last], :2]
    dist = np.hypot(*(last_xy - origin).T)
    order = cand[np.lexsort((cand, dist))][: cfg.max_neighbors]
    states(order, hsteps, hexists, "nbr")
    out["nbr_size"] = np.where(out["nbr_valid"][..., None], tr.size[order][:, hsteps, :2], 0.0)
    for key in ("nbr_xy", "nbr_heading", "nbr_vel", "nbr_valid", "nbr_size"):
        out[key] = _pad(out[key], cfg.max_neighbors)
    out["nbr_track_id"] = _pad(tr.ids[order], cfg.max_neighbors, -1)
    out["nbr_type"] = _pad(tr.object_type[order], cfg.max_neighbors)

    # Map: the nearest segments to a query point ahead of the agent, by their closest valid point.
    q = to_world_frame(np.asarray(cfg.map_center_offset_m), origin, heading)
    m_cap = cfg.max_polylines
    if len(segments.valid):
        dmin = _kernels.segment_distances(segments.xy, segments.valid, float(q[0]), float(q[1]))
        k = min(m_cap, len(dmin))
        part = np.argpartition(dmin, k - 1)[:k] if k < len(dmin) else np.arange(len(dmin))
        chosen = part[np.lexsort((part, dmin[part]))]
    else:
        chosen = np.zeros(0, np.int64)
    sv = segments.valid[chosen]
    out["map_xy"] = _pad(np.where(sv[..., None], to_agent_frame(segments.xy[chosen], origin, heading), 0.0), m_cap)
    out["map_dir"] = _pad(_rotate(segments.direction[chosen], heading), m_cap)
    out["map_valid"] = _pad(sv, m_cap)
    fi = segments.feature_index[chosen]
    out["map_type"] = _pad(scene.map.polyline_type[fi], m_cap)
    out["map_feature_id"] = _pad(scene.map.ids[fi], m_cap, -1)

    # Traffic lights: lanes with a signal observed during the history, nearest stop point first.
    sig = scene.signals
    first = cur - cfg.num_history + 1
    obs = np.flatnonzero((sig.step >= first) & (sig.step <= cur))
    lanes = np.unique(sig.lane_id[obs])
    l_cap = cfg.max_signals
    tl_state = np.zeros((l_cap, cfg.num_history), np.int8)
    tl_valid = np.zeros((l_cap, cfg.num_history), np.bool_)
    tl_xy = np.zeros((l_cap, 2))
    tl_lane = np.full(l_cap, -1, np.int64)
    if len(lanes) and l_cap:
        last_obs = {int(sig.lane_id[i]): i for i in obs}  # the latest observation gives the stop point
        stops = np.array([sig.stop_point[last_obs[int(ln)], :2] for ln in lanes])
        pick = np.lexsort((lanes, np.hypot(*(stops - origin).T)))[:l_cap]
        tl_lane[: len(pick)] = lanes[pick]
        tl_xy[: len(pick)] = to_agent_frame(stops[pick], origin, heading)
        row_of = {int(lanes[j]): r for r, j in enumerate(pick)}
        for i in obs:
            r = row_of.get(int(sig.lane_id[i]))
            if r is not None:
                tl_state[r, sig.step[i] - first] = sig.state[i]
                tl_valid[r, sig.step[i] - first] = True
    out["tl_lane_id"] = tl_lane
    out["tl_state"] = tl_state
    out["tl_valid"] = tl_valid
    out["tl_stop_xy"] = tl_xy
    return out


__all__ = ["MapSegments", "ObjectType", "select_targets", "to_agent_frame", "to_world_frame", "vectorize_scene"]
