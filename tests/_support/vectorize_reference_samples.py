"""Plain-numpy reference of the sample columns (`kemp_data.vectorize.sample.vectorize_scene`).

This is the vectorizer as it was before its per-target work was fused into numba kernels: the dense map
segments of `MapSegments.from_scene`, `segment_distances` for every segment and target, and numpy for the
rest. The fused path must give the same arrays bit for bit (signed zeros included).
"""

from __future__ import annotations

import numpy as np

from kemp_data.scene import Scene
from kemp_data.shards.schema import columns
from kemp_data.vectorize import _kernels
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import MapSegments, select_targets, wrap_angle


def vectorize_scene_reference(scene: Scene, config: VectorizeConfig) -> tuple[dict[str, np.ndarray], int]:
    """What `vectorize_scene` returns, computed the plain way."""
    targets, skipped = select_targets(scene, config)
    spec = columns(config)
    if len(targets) == 0:
        return {name: np.zeros((0, *shape), dtype) for name, (dtype, shape) in spec.items()}, skipped
    segments = MapSegments.from_scene(scene, config.points_per_polyline, config.break_distance_m)
    out = _samples(scene, targets, segments, config)
    return {name: np.ascontiguousarray(out[name], dtype=dtype) for name, (dtype, _) in spec.items()}, skipped


def _pad(a: np.ndarray, n: int, fill: int = 0) -> np.ndarray:
    """Pad (or cut) axis 1 of `a` (K, n0, ...) to length n."""
    out = np.full((a.shape[0], n, *a.shape[2:]), fill, a.dtype)
    m = min(n, a.shape[1])
    out[:, :m] = a[:, :m]
    return out


def _window(scene: Scene, start: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Step indices start..start+length-1 clipped to the scene, and which of them exist."""
    steps = np.arange(start, start + length)
    exists = (steps >= 0) & (steps < scene.tracks.num_steps)
    return np.clip(steps, 0, scene.tracks.num_steps - 1), exists


def _nearest(d: np.ndarray, k: int) -> np.ndarray:
    """(K, S) distances → (K, min(k, S)) column indices of the k smallest per row, by (distance, index).

    A partial selection, then a sort of only the selected: the full sort of S ~ 1,500 map segments per
    target is the costliest step otherwise. Ties at the cut keep the lowest indices, as a stable sort would.
    """
    s_count = d.shape[1]
    if k >= s_count:
        return np.argsort(d, axis=1, kind="stable")
    out = np.empty((d.shape[0], k), np.int64)
    for r, row in enumerate(d):
        kth = np.partition(row, k - 1)[k - 1]
        less = np.flatnonzero(row < kth)
        idx = np.concatenate([less, np.flatnonzero(row == kth)[: k - len(less)]])
        out[r] = idx[np.lexsort((idx, row[idx]))]
    return out


def _frame(xy: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(K, ..., 2) world points → each target's frame; origin (K, 2), heading (K,)."""
    extra = (1,) * (xy.ndim - 2)
    o = origin.reshape(len(origin), *extra, 2)
    c = np.cos(heading).reshape(-1, *extra)
    s = np.sin(heading).reshape(-1, *extra)
    dx, dy = xy[..., 0] - o[..., 0], xy[..., 1] - o[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy], axis=-1)


def _rot(v: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(K, ..., 2) vectors rotated into each target's frame."""
    extra = (1,) * (v.ndim - 2)
    c = np.cos(heading).reshape(-1, *extra)
    s = np.sin(heading).reshape(-1, *extra)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def _samples(scene: Scene, t: np.ndarray, segments: MapSegments, cfg: VectorizeConfig) -> dict[str, np.ndarray]:
    tr = scene.tracks
    cur = scene.current_index
    k = len(t)
    origin = tr.position[t, cur, :2]  # (K, 2)
    heading = tr.heading[t, cur].astype(np.float64)  # (K,)
    out: dict[str, np.ndarray] = {}

    out["scenario_id"] = np.full(k, scene.scenario_id)
    out["track_id"] = tr.ids[t]
    out["track_index"] = t
    out["object_type"] = tr.object_type[t]
    difficulty = np.zeros(tr.num_tracks, np.int8)
    difficulty[scene.tracks_to_predict] = scene.predict_difficulty
    out["difficulty"] = difficulty[t]
    out["is_sdc"] = t == scene.sdc_index
    out["origin_x"] = origin[:, 0]
    out["origin_y"] = origin[:, 1]
    out["origin_heading"] = heading

    def states(idx: np.ndarray, steps: np.ndarray, exists: np.ndarray, prefix: str, size: bool) -> None:
        """idx (K,) or (K, N) track indices; -1 is padding."""
        pad = idx < 0
        j = np.where(pad, 0, idx)
        valid = tr.valid[j][..., steps] & exists & ~pad[..., None]
        v2 = valid[..., None]
        out[f"{prefix}_xy"] = np.where(v2, _frame(tr.position[j][..., steps, :2], origin, heading), 0.0)
        h = tr.heading[j][..., steps] - heading.reshape(-1, *(1,) * (valid.ndim - 1))
        out[f"{prefix}_heading"] = np.where(valid, wrap_angle(h), 0.0)
        out[f"{prefix}_vel"] = np.where(v2, _rot(tr.velocity[j][..., steps, :], heading), 0.0)
        out[f"{prefix}_valid"] = valid
        if size:
            out[f"{prefix}_size"] = np.where(v2, tr.size[j][..., steps, :2], 0.0)

    hsteps, hexists = _window(scene, cur - cfg.num_history + 1, cfg.num_history)
    fsteps, fexists = _window(scene, cur + 1, cfg.num_future)
    states(t, hsteps, hexists, "hist", size=True)
    states(t, fsteps, fexists, "fut", size=False)

    # Neighbours: other agents seen during the history, nearest (at their last seen history position) first.
    hvalid = tr.valid[:, hsteps] & hexists
    cand = np.flatnonzero(hvalid.any(axis=1))
    last = hvalid.shape[1] - 1 - np.argmax(hvalid[cand][:, ::-1], axis=1)
    last_xy = tr.position[cand, hsteps[last], :2]  # (C, 2)
    dist = np.hypot(last_xy[None, :, 0] - origin[:, None, 0], last_xy[None, :, 1] - origin[:, None, 1])
    dist[cand[None, :] == t[:, None]] = np.inf  # never a target's own neighbour
    n_cap = cfg.max_neighbors
    order = _nearest(dist, n_cap)  # ties: lower track index first
    nbr = np.where(np.take_along_axis(dist, order, axis=1) < np.inf, cand[order], -1)
    nbr = _pad(nbr, n_cap, -1)
    states(nbr, hsteps, hexists, "nbr", size=True)
    out["nbr_track_id"] = np.where(nbr >= 0, tr.ids[np.maximum(nbr, 0)], -1)
    out["nbr_type"] = np.where(nbr >= 0, tr.object_type[np.maximum(nbr, 0)], 0)

    # Map: the segments nearest to a query point ahead of each agent, by their distance to the polyline.
    m_cap = cfg.max_polylines
    off = np.asarray(cfg.map_center_offset_m)
    q = origin + np.stack([np.cos(heading) * off[0] - np.sin(heading) * off[1],
                           np.sin(heading) * off[0] + np.cos(heading) * off[1]], axis=-1)
    s_count = len(segments.valid)
    if s_count:
        d = np.stack([_kernels.segment_distances(segments.xy, segments.valid, float(x), float(y)) for x, y in q])
        chosen = _nearest(d, m_cap)  # (K, min(M, S))
    else:
        chosen = np.zeros((k, 0), np.int64)
    sv = segments.valid[chosen]
    out["map_xy"] = _pad(np.where(sv[..., None], _frame(segments.xy[chosen], origin, heading), 0.0), m_cap)
    out["map_dir"] = _pad(_rot(segments.direction[chosen], heading), m_cap)
    out["map_valid"] = _pad(sv, m_cap)
    fi = segments.feature_index[chosen]
    out["map_type"] = _pad(scene.map.polyline_type[fi], m_cap)
    out["map_feature_id"] = _pad(scene.map.ids[fi], m_cap, -1)

    # Traffic lights: lanes with a signal observed during the history, nearest stop point first.
    sig = scene.signals
    first = cur - cfg.num_history + 1
    obs = np.flatnonzero((sig.step >= first) & (sig.step <= cur))
    lanes, lane_of_obs = np.unique(sig.lane_id[obs], return_inverse=True)
    l_cap, h = cfg.max_signals, cfg.num_history
    u = len(lanes)
    state_u = np.zeros((u, h), np.int8)
    valid_u = np.zeros((u, h), np.bool_)
    stop_u = np.zeros((u, 2))
    col = sig.step[obs] - first
    state_u[lane_of_obs, col] = sig.state[obs]
    valid_u[lane_of_obs, col] = True
    stop_u[lane_of_obs] = sig.stop_point[obs, :2]  # observations are in step order: the latest one wins
    d = np.hypot(stop_u[None, :, 0] - origin[:, None, 0], stop_u[None, :, 1] - origin[:, None, 1])
    pick = _nearest(d, l_cap)  # (K, min(L, U)); lanes are sorted by id
    out["tl_lane_id"] = _pad(lanes[pick], l_cap, -1)
    out["tl_state"] = _pad(state_u[pick], l_cap)
    out["tl_valid"] = _pad(valid_u[pick], l_cap)
    out["tl_stop_xy"] = _pad(_frame(stop_u[pick], origin, heading), l_cap)
    return out
