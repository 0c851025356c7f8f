"""Scene → agent-centric samples: one per target agent, every array in that agent's frame.

The agent frame of a target has its origin at the target's (x, y) at the current step and its +x axis
along the target's heading at that step. `to_agent_frame` / `to_world_frame` convert between frames;
each sample keeps `origin_x`, `origin_y`, `origin_heading` (world frame) to go back.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from kemp_data.jit import in_cache
from kemp_data.scene import POLYGON_KINDS, ObjectType, Scene
from kemp_data.vectorize import _kernels
from kemp_data.vectorize.columns import PER_SAMPLE_MAP, columns, segment_columns, stored_columns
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


_POLYGON_CODES = np.array(sorted(int(k) for k in POLYGON_KINDS), np.int8)
_IS_POLYGON = np.zeros(256, np.bool_)  # MapKind code -> closed (codes are validated to be 1..8)
_IS_POLYGON[_POLYGON_CODES] = True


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
    skipped = len(keep) - int(np.count_nonzero(keep)) if config.targets == "tracks_to_predict" else 0
    return idx[keep], skipped


def vectorize_scene(scene: Scene, config: VectorizeConfig) -> tuple[dict[str, np.ndarray], int]:
    """All samples of one scene as column arrays with a leading sample axis K, and the skipped-target count.

    Column names, dtypes and shapes are those of `kemp_data.shards.schema.columns(config)`. Every target of
    the scene is processed at once by the numba kernels of `_kernels`, which write each column in its final
    dtype; the map is segmented once per scene, as a table of index ranges (no copy of its points).
    """
    targets, skipped = select_targets(scene, config)
    spec = _columns(config)
    if len(targets) == 0:
        return {name: np.zeros((0, *shape), dtype) for name, (dtype, shape) in spec.items()}, skipped
    out = _samples(scene, targets, config)
    return {name: np.ascontiguousarray(out[name], dtype=dtype) for name, (dtype, _) in spec.items()}, skipped


def vectorize_scene_table(scene: Scene, config: VectorizeConfig) -> tuple[dict[str, np.ndarray],
                                                                           dict[str, np.ndarray], int]:
    """The samples of one scene with the map as a table (`--map-layout table`): the samples' stored columns
    (`stored_columns(config, "table")`: `map_segment` instead of the map arrays), the scene's map table (the
    segments any sample uses, in map order, world frame: `segment_columns(config)`), and the skipped-target
    count. `expand_map` gives back exactly the map columns `vectorize_scene` writes."""
    targets, skipped = select_targets(scene, config)
    spec, seg_spec = _stored(config), _segment_spec(config)
    if len(targets) == 0:
        return ({name: np.zeros((0, *shape), dtype) for name, (dtype, shape) in spec.items()},
                {name: np.zeros((0, *shape), dtype) for name, (dtype, shape) in seg_spec.items()}, skipped)
    segments: dict[str, np.ndarray] = {}
    out = _samples(scene, targets, config, segments)
    return ({name: np.ascontiguousarray(out[name], dtype=dtype) for name, (dtype, _) in spec.items()},
            {name: np.ascontiguousarray(segments[name], dtype=dtype) for name, (dtype, _) in seg_spec.items()},
            skipped)


def expand_map(rows: np.ndarray, origin_x: np.ndarray, origin_y: np.ndarray, origin_heading: np.ndarray,
               segments: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The per-sample map columns (map_xy, map_dir, map_valid, map_type, map_feature_id) of K samples from a map
    table: rows (K, M) the table rows each sample uses (-1: padding), the samples' frames (origin_* columns) and
    the table (`segment_columns`: xy, valid, prev_xy, has_prev, type, feature_id). Bit for bit what
    `vectorize_scene` writes (tested)."""
    k, m = rows.shape
    p = segments["valid"].shape[1] if segments["valid"].ndim == 2 else 0
    heading = np.asarray(origin_heading, np.float64)
    out = {"map_xy": np.empty((k, m, p, 2), np.float32), "map_dir": np.empty((k, m, p, 2), np.float32),
           "map_valid": np.empty((k, m, p), np.bool_), "map_type": np.empty((k, m), np.int8),
           "map_feature_id": np.empty((k, m), np.int64)}
    seg = {name: np.ascontiguousarray(segments[name]) for name in ("xy", "valid", "prev_xy", "has_prev", "type",
                                                                    "feature_id")}
    u = len(seg["valid"])
    _kernels.expand_segments(seg["xy"], seg["valid"], seg["prev_xy"], seg["has_prev"], seg["type"], seg["feature_id"],
                             np.ascontiguousarray(rows), np.ascontiguousarray(origin_x, np.float64),
                             np.ascontiguousarray(origin_y, np.float64), np.cos(heading), np.sin(heading),
                             np.empty((u, p, 2)), np.empty(u, np.int64), out["map_xy"], out["map_dir"],
                             out["map_valid"], out["map_type"], out["map_feature_id"])
    return out


@functools.lru_cache(maxsize=16)
def _columns(config: VectorizeConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """`columns(config)`, computed once per config (it is needed for every scene)."""
    return columns(config)


@functools.lru_cache(maxsize=16)
def _stored(config: VectorizeConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    return stored_columns(config, "table")


@functools.lru_cache(maxsize=16)
def _segment_spec(config: VectorizeConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    return segment_columns(config)


def _window(scene: Scene, start: int, length: int) -> tuple[np.ndarray, np.ndarray]:
    """Step indices start..start+length-1 clipped to the scene, and which of them exist (read-only arrays,
    shared by every scene of the same length)."""
    return _window_of(start, length, scene.tracks.num_steps)


@functools.lru_cache(maxsize=64)
def _window_of(start: int, length: int, num_steps: int) -> tuple[np.ndarray, np.ndarray]:
    steps = np.arange(start, start + length)
    exists = (steps >= 0) & (steps < num_steps)
    steps = np.clip(steps, 0, num_steps - 1)
    steps.flags.writeable = exists.flags.writeable = False
    return steps, exists


def _samples(scene: Scene, t: np.ndarray, cfg: VectorizeConfig,
             segments: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The columns of the samples of targets t (K,) (see `vectorize_scene`), written by the numba kernels of
    `_kernels` in their final dtypes. With `segments` (a dict, filled here) the map goes into it as a table
    instead (`vectorize_scene_table`): the samples get `map_segment`, not the map arrays. The plain-numpy
    statement of the same rules (dense `MapSegments`, `segment_distances` for every segment) is
    tests/_support/vectorize_reference_samples.py; both give the same bytes."""
    tr = scene.tracks
    cur = scene.current_index
    k = len(t)
    origin = tr.position[t, cur, :2]  # (K, 2)
    ox, oy = np.ascontiguousarray(origin[:, 0]), np.ascontiguousarray(origin[:, 1])
    heading = tr.heading[t, cur].astype(np.float64)  # (K,)
    cos_h, sin_h = np.cos(heading), np.sin(heading)
    h, f, n_cap, m_cap, p_cap = cfg.num_history, cfg.num_future, cfg.max_neighbors, cfg.max_polylines, \
        cfg.points_per_polyline
    out: dict[str, np.ndarray] = {}

    out["scenario_id"] = np.full(k, scene.scenario_id)
    out["track_id"] = tr.ids[t]
    out["track_index"] = t.astype(np.int32)
    out["object_type"] = tr.object_type[t]
    difficulty = np.zeros(tr.num_tracks, np.int8)
    difficulty[scene.tracks_to_predict] = scene.predict_difficulty
    out["difficulty"] = difficulty[t]
    out["is_sdc"] = t == scene.sdc_index
    out["origin_x"] = ox
    out["origin_y"] = oy
    out["origin_heading"] = heading

    def states(idx: np.ndarray, steps: np.ndarray, exists: np.ndarray, prefix: str, size: bool,
               squeeze: bool = False) -> None:
        """idx (K, N) track indices (-1 is padding) at steps (S,): columns (K, N, S, ...), or (K, S, ...) if
        `squeeze` (N = 1: the target itself). Agent frame of each target; invalid entries are 0."""
        n, s = idx.shape[1], len(steps)
        lead = (k, s) if squeeze else (k, n, s)
        xy, vel = np.empty((*lead, 2), np.float32), np.empty((*lead, 2), np.float32)
        hd, valid = np.empty(lead, np.float32), np.empty(lead, np.bool_)
        sz = np.empty((*lead, 2), np.float32) if size else np.empty((1, 1, 1, 2), np.float32)
        view = (k, n, s)
        _kernels.agent_states(tr.valid, tr.position, tr.heading, tr.velocity, tr.size, idx, steps, exists, ox, oy,
                              cos_h, sin_h, heading, xy.reshape(*view, 2), hd.reshape(view), vel.reshape(*view, 2),
                              valid.reshape(view), sz.reshape(*view, 2) if size else sz, size)
        out[f"{prefix}_xy"], out[f"{prefix}_heading"], out[f"{prefix}_vel"], out[f"{prefix}_valid"] = xy, hd, vel, valid
        if size:
            out[f"{prefix}_size"] = sz

    hsteps, hexists = _window(scene, cur - h + 1, h)
    fsteps, fexists = _window(scene, cur + 1, f)
    t2 = t.reshape(k, 1)
    states(t2, hsteps, hexists, "hist", size=True, squeeze=True)
    states(t2, fsteps, fexists, "fut", size=False, squeeze=True)

    # Neighbours: other agents seen during the history, nearest (at their last seen history position) first.
    nbr = np.empty((k, n_cap), np.int64)
    _kernels.neighbours(tr.valid, tr.position, hsteps, hexists, t, ox, oy, n_cap, nbr)  # ties: lower index first
    states(nbr, hsteps, hexists, "nbr", size=True)
    out["nbr_track_id"] = np.where(nbr >= 0, tr.ids[np.maximum(nbr, 0)], -1)
    out["nbr_type"] = np.where(nbr >= 0, tr.object_type[np.maximum(nbr, 0)], 0).astype(np.int8)

    # Map: the segments nearest to a query point ahead of each agent, by their distance to the polyline.
    m = scene.map
    closed = _IS_POLYGON[m.kind]
    pts = np.ascontiguousarray(m.points)
    feat, first, length, prev, geometry = _kernels.segment_table(m.point_offsets, pts, closed, cfg.break_distance_m,
                                                              p_cap)
    off = cfg.map_center_offset_m
    qx = ox + (cos_h * off[0] - sin_h * off[1])
    qy = oy + (sin_h * off[0] + cos_h * off[1])
    chosen = np.empty((k, m_cap), np.int64)
    cnt = _kernels.nearest_segments(m.point_offsets, pts, feat, first, length, geometry, qx, qy, m_cap, chosen)
    if segments is not None:
        mark = np.zeros(len(feat) + 1, np.int32)  # every segment a sample uses, in map order
        mark[chosen[:, :cnt]] = 1
        used = np.flatnonzero(mark)
        row_of = np.cumsum(mark, dtype=np.int32) - 1  # a used segment's row in the table
        rows = np.full((k, m_cap), -1, np.int32)
        rows[:, :cnt] = row_of[chosen[:, :cnt]]
        out["map_segment"] = rows
        u = len(used)
        seg_xy, seg_valid = np.empty((u, p_cap, 2)), np.empty((u, p_cap), np.bool_)
        seg_prev, seg_has_prev = np.empty((u, 2)), np.empty(u, np.bool_)
        _kernels.segment_rows(m.point_offsets, pts, feat, first, length, prev, used, seg_xy, seg_valid, seg_prev,
                              seg_has_prev)
        segments.update({"scenario_id": np.full(u, scene.scenario_id), "segment": np.arange(u, dtype=np.int32),
                         "feature_id": m.ids[feat[used]], "type": m.polyline_type[feat[used]], "xy": seg_xy,
                         "valid": seg_valid, "prev_xy": seg_prev, "has_prev": seg_has_prev})
    else:
        map_xy, map_dir = np.empty((k, m_cap, p_cap, 2), np.float32), np.empty((k, m_cap, p_cap, 2), np.float32)
        map_valid = np.empty((k, m_cap, p_cap), np.bool_)
        map_type, map_id = np.empty((k, m_cap), np.int8), np.empty((k, m_cap), np.int64)
        _kernels.gather_segments(m.point_offsets, pts, feat, first, length, prev, chosen, cnt, ox, oy, cos_h, sin_h,
                                 m.polyline_type, m.ids, map_xy, map_dir, map_valid, map_type, map_id)
        out["map_xy"], out["map_dir"], out["map_valid"] = map_xy, map_dir, map_valid
        out["map_type"], out["map_feature_id"] = map_type, map_id

    # Traffic lights: lanes with a signal observed during the history, nearest stop point first.
    sig, l_cap = scene.signals, cfg.max_signals
    out["tl_lane_id"], out["tl_stop_xy"] = np.empty((k, l_cap), np.int64), np.empty((k, l_cap, 2), np.float32)
    out["tl_state"], out["tl_valid"] = np.empty((k, l_cap, h), np.int8), np.empty((k, l_cap, h), np.bool_)
    _kernels.signals(sig.step, sig.lane_id, sig.state, sig.stop_point, cur - h + 1, cur, ox, oy, cos_h, sin_h,
                     out["tl_lane_id"], out["tl_state"], out["tl_valid"], out["tl_stop_xy"])
    return out


__all__ = ["MapSegments", "ObjectType", "select_targets", "to_agent_frame", "to_world_frame", "vectorize_scene",
           "vectorize_scene_table", "expand_map", "PER_SAMPLE_MAP"]


def kernels_in_cache() -> bool:
    """Whether the vectorizer's kernels are in numba's on-disk cache (judged by its neighbour search; a first
    run compiles them: kemp_cli._warm)."""
    return in_cache(_kernels.neighbours)
