"""Dataset-neutral polyline helpers for adapters: densification and arc-length resampling.

Adapters whose maps store sparse vertices (Argoverse centerlines are ~2 m apart, WOMD's 0.5 m) densify
them so the vectorizer's break distance (1 m, MTR's) and 20-point segments mean the same on every dataset.
All arrays are in the world frame, metres.
"""

from __future__ import annotations

import numpy as np


def densify(points: np.ndarray, offsets: np.ndarray, spacing_m: float,
            closed: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Insert points on straight lines so that consecutive points are at most `spacing_m` apart.

    points (P, D) float64, offsets (F + 1,) int64: polyline i is `points[offsets[i]:offsets[i + 1]]`.
    closed (F,) bool: polygons, whose closing edge (last → first point) is densified too; the first
    point is not repeated at the end (polygons stay implicitly closed). Every original vertex is kept,
    and an edge of length L gets ceil(L / spacing_m) - 1 new points evenly spaced on it.
    Returns (points (P', D) float64, offsets (F + 1,) int64).
    """
    if not spacing_m > 0:
        raise ValueError("spacing_m must be > 0")
    points = np.asarray(points, np.float64)
    offsets = np.asarray(offsets, np.int64)
    f = len(offsets) - 1
    closed = np.zeros(f, np.bool_) if closed is None else np.asarray(closed, np.bool_)
    counts = np.diff(offsets)
    if len(points) == 0:
        return points.reshape(0, points.shape[1] if points.ndim == 2 else 3), offsets.copy()
    feat = np.repeat(np.arange(f), counts)  # feature of every point
    # Each point starts an edge to the next point of its feature; the last point of an open polyline has
    # none, the last point of a closed one wraps to its first.
    nxt = np.arange(1, len(points) + 1)
    last = offsets[1:] - 1
    has_pts = counts > 0
    nxt[last[has_pts]] = np.where(closed[has_pts] & (counts[has_pts] > 1), offsets[:-1][has_pts], -1)
    edge = nxt >= 0
    d = np.zeros(len(points))
    d[edge] = np.linalg.norm(points[nxt[edge]] - points[edge], axis=1)
    pieces = np.ones(len(points), np.int64)  # points emitted per original point: itself + inserted ones
    pieces[edge] = np.maximum(1, np.ceil(d[edge] / spacing_m - 1e-9).astype(np.int64))
    src = np.repeat(np.arange(len(points)), pieces)
    start = np.repeat(np.cumsum(pieces) - pieces, pieces)
    frac = (np.arange(len(src)) - start) / pieces[src]
    target = np.where(nxt[src] >= 0, nxt[src], src)
    out = points[src] + frac[:, None] * (points[target] - points[src])
    new_counts = np.bincount(feat, weights=pieces, minlength=f).astype(np.int64)
    new_offsets = np.zeros(f + 1, np.int64)
    np.cumsum(new_counts, out=new_offsets[1:])
    return out, new_offsets


def resample_arc(points: np.ndarray, num: int) -> np.ndarray:
    """(N, D) polyline → (num, D) points evenly spaced by arc length, first and last kept.

    A polyline of one point (or of zero length) gives that point repeated.
    """
    points = np.asarray(points, np.float64)
    if num < 2 or len(points) == 0:
        raise ValueError("resample_arc needs num >= 2 and at least one point")
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        return np.repeat(points[:1], num, axis=0)
    q = np.linspace(0.0, s[-1], num)
    return np.stack([np.interp(q, s, points[:, k]) for k in range(points.shape[1])], axis=1)
