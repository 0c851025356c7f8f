"""Plain-numpy references of the vectorizer's kernels, written for clarity, not speed.

`split_segments_reference` restates the documented rule of `kemp_data.vectorize._kernels.split_segments`:

1. a polygon (closed) of >= 3 points whose last point differs from its first gets the first point appended,
   so its closing edge is kept;
2. a polyline's points are cut into runs wherever two consecutive points are more than `break_distance`
   apart (in x, y); a polygon is a single run, however far apart its vertices are;
3. each run is cut into chunks of at most P points; consecutive chunks share their boundary point;
4. each point's direction is the unit vector from the previous point of its run (the run's first point:
   to its successor; a one-point run: (0, 0); a zero-length step: (0, 0)).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Segments:
    xy: np.ndarray  # (S, P, 2) float64, world frame, zero padding
    direction: np.ndarray  # (S, P, 2) float64
    valid: np.ndarray  # (S, P) bool
    feature: np.ndarray  # (S,) int64, feature index
    run: np.ndarray  # (S,) int64, which run of its feature the segment belongs to (0, 1, ...)


def feature_walk(points_xy: np.ndarray, closed: bool) -> np.ndarray:
    """(n, 2) → the points to walk: a polygon not already closed gets its first point again at the end."""
    if closed and len(points_xy) >= 3 and not np.array_equal(points_xy[0], points_xy[-1]):
        return np.concatenate([points_xy, points_xy[:1]])
    return points_xy


def split_runs(walk: np.ndarray, break_distance: float) -> list[np.ndarray]:
    """Cut a walk of points into runs at every step longer than break_distance."""
    if len(walk) == 0:
        return []
    step_sq = (np.diff(walk, axis=0) ** 2).sum(axis=1)  # squared, as the rule is stated: |a - b|^2 > d^2
    cuts = np.flatnonzero(step_sq > break_distance**2) + 1
    return np.split(walk, cuts)


def chunk_run(run: np.ndarray, p: int) -> list[tuple[int, int]]:
    """(start, end) index ranges of a run's chunks: at most p points, neighbours sharing one point."""
    if len(run) <= p:
        return [(0, len(run))]
    chunks, start = [], 0
    while True:
        end = min(start + p, len(run))
        chunks.append((start, end))
        if end == len(run):
            return chunks
        start = end - 1


def run_directions(run: np.ndarray) -> np.ndarray:
    """(n, 2) unit directions along a run (see the module docstring)."""
    d = np.zeros_like(run, dtype=np.float64)
    if len(run) > 1:
        d[1:] = run[1:] - run[:-1]
        d[0] = run[1] - run[0]
    norm = np.hypot(d[:, 0], d[:, 1])
    return np.divide(d, norm[:, None], out=np.zeros_like(d), where=norm[:, None] > 0)


def split_segments_reference(point_offsets: np.ndarray, points: np.ndarray, closed: np.ndarray,
                             break_distance: float, points_per_segment: int) -> Segments:
    p = points_per_segment
    xy, dirs, valid, feature, run_ids = [], [], [], [], []
    for f in range(len(point_offsets) - 1):
        pts = points[point_offsets[f] : point_offsets[f + 1], :2].astype(np.float64)
        walk = feature_walk(pts, bool(closed[f]))
        runs = ([walk] if len(walk) else []) if closed[f] else split_runs(walk, break_distance)
        for r, run in enumerate(runs):
            d = run_directions(run)
            for start, end in chunk_run(run, p):
                n = end - start
                seg_xy, seg_dir, seg_valid = np.zeros((p, 2)), np.zeros((p, 2)), np.zeros(p, bool)
                seg_xy[:n], seg_dir[:n], seg_valid[:n] = run[start:end], d[start:end], True
                xy.append(seg_xy)
                dirs.append(seg_dir)
                valid.append(seg_valid)
                feature.append(f)
                run_ids.append(r)
    if not xy:
        return Segments(np.zeros((0, p, 2)), np.zeros((0, p, 2)), np.zeros((0, p), bool), np.zeros(0, np.int64),
                        np.zeros(0, np.int64))
    return Segments(np.stack(xy), np.stack(dirs), np.stack(valid), np.array(feature, np.int64),
                    np.array(run_ids, np.int64))


def map_query_distance(seg_xy: np.ndarray, seg_valid: np.ndarray, query_xy: np.ndarray) -> np.ndarray:
    """(S,) distance from a point to each segment's polyline: its valid points and the edges between
    consecutive valid points (inf for an all-padding segment)."""
    d = np.hypot(seg_xy[..., 0] - query_xy[0], seg_xy[..., 1] - query_xy[1])
    d = np.where(seg_valid, d, np.inf)
    if seg_xy.shape[1] > 1:
        a, b = seg_xy[:, :-1], seg_xy[:, 1:]
        edge = b - a
        ll = (edge**2).sum(-1)
        t = np.divide(((query_xy - a) * edge).sum(-1), ll, out=np.zeros_like(ll), where=ll > 0)
        inside = (t > 0) & (t < 1) & seg_valid[:, :-1] & seg_valid[:, 1:]
        foot = a + t[..., None] * edge
        d_edge = np.where(inside, np.hypot(foot[..., 0] - query_xy[0], foot[..., 1] - query_xy[1]), np.inf)
        d = np.minimum(d[:, :-1], d_edge).min(axis=1, initial=np.inf) if d.shape[1] else d
        d = np.minimum(d, np.where(seg_valid[:, -1], np.hypot(seg_xy[:, -1, 0] - query_xy[0],
                                                              seg_xy[:, -1, 1] - query_xy[1]), np.inf))
        return d
    return d.min(axis=1) if seg_xy.shape[1] else np.full(len(seg_xy), np.inf)
