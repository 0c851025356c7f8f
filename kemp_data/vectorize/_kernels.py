"""numba kernels of the vectorizer. Plain-numpy references live in tests/vectorize/reference.py."""

from __future__ import annotations

import numpy as np

from kemp_data._numba import njit


@njit
def _wrap(i, n):
    """i mod n for 0 <= i <= n (a polygon's closing point), without an integer division."""
    return i if i < n else i - n


@njit
def _run_length(points, s, n, closed):
    """Points to walk for a feature: a polygon not already closed gets its first point again at the end."""
    if closed and n >= 3:
        if points[s, 0] != points[s + n - 1, 0] or points[s, 1] != points[s + n - 1, 1]:
            return n + 1
    return n


@njit
def count_segments(point_offsets, points, closed, break_distance, points_per_segment):
    """Number of fixed-length segments `split_segments` will produce (see there)."""
    step = points_per_segment - 1
    total = 0
    for f in range(len(point_offsets) - 1):
        s, e = point_offsets[f], point_offsets[f + 1]
        n = e - s
        if n == 0:
            continue
        m = _run_length(points, s, n, closed[f])
        run_start = 0
        for i in range(1, m + 1):
            brk = i == m
            if not brk and not closed[f]:  # a polygon's vertices are joined by its edges, however long
                a, b = s + _wrap(i - 1, n), s + _wrap(i, n)  # (scalar indexing: row views would allocate)
                brk = ((points[a, 0] - points[b, 0]) ** 2 + (points[a, 1] - points[b, 1]) ** 2
                       > break_distance * break_distance)
            if brk:
                length = i - run_start
                total += 1 if length <= points_per_segment else (length - 2) // step + 1
                run_start = i
    return total


@njit
def split_segments(point_offsets, points, closed, break_distance, points_per_segment,
                   seg_xy, seg_dir, seg_valid, seg_feature):
    """Split every map feature into segments of at most `points_per_segment` points (world frame).

    A polyline is first cut into runs wherever consecutive points are more than `break_distance` apart
    (sampling gaps); a polygon (closed[f]) is one run, whose vertices may be far apart, with its first
    point appended so its closing edge is kept. Each run is cut into
    chunks of `points_per_segment` points that share their boundary point, so no edge is lost between
    chunks; no segment ever spans two features. `seg_dir` is the unit vector from the previous point of
    the run to this point (the first point of a run takes the direction to its successor; a one-point
    feature, such as a stop sign, gets (0, 0)).
    Outputs (S = count_segments(...), P = points_per_segment): seg_xy (S, P, 2), seg_dir (S, P, 2),
    seg_valid (S, P), seg_feature (S,) the feature index. Padding is zero with valid False.
    """
    k = 0
    for f in range(len(point_offsets) - 1):
        s, e = point_offsets[f], point_offsets[f + 1]
        n = e - s
        if n == 0:
            continue
        m = _run_length(points, s, n, closed[f])
        run_start = 0
        for i in range(1, m + 1):
            brk = i == m
            if not brk and not closed[f]:  # a polygon's vertices are joined by its edges, however long
                a, b = s + _wrap(i - 1, n), s + _wrap(i, n)  # (scalar indexing: row views would allocate)
                brk = ((points[a, 0] - points[b, 0]) ** 2 + (points[a, 1] - points[b, 1]) ** 2
                       > break_distance * break_distance)
            if not brk:
                continue
            length = i - run_start
            c0 = run_start
            while True:
                c1 = min(c0 + points_per_segment, i)
                for j in range(c0, c1):
                    p = s + _wrap(j, n)
                    q = j - c0
                    seg_xy[k, q, 0] = points[p, 0]
                    seg_xy[k, q, 1] = points[p, 1]
                    seg_valid[k, q] = True
                    # direction: from the previous run point, or to the next for the run's first point
                    if j > run_start:
                        o = s + _wrap(j - 1, n)
                        dx, dy = points[p, 0] - points[o, 0], points[p, 1] - points[o, 1]
                    elif length > 1:
                        o = s + _wrap(j + 1, n)
                        dx, dy = points[o, 0] - points[p, 0], points[o, 1] - points[p, 1]
                    else:
                        dx, dy = 0.0, 0.0
                    norm = np.sqrt(dx * dx + dy * dy)
                    if norm > 0:
                        seg_dir[k, q, 0] = dx / norm
                        seg_dir[k, q, 1] = dy / norm
                seg_feature[k] = f
                k += 1
                if c1 >= i:
                    break
                c0 = c1 - 1  # share the boundary point
            run_start = i
    return k


@njit
def segment_distances(seg_xy, seg_valid, qx, qy):
    """(S,) squared distance from (qx, qy) to each segment's polyline (its valid points and the edges between
    consecutive valid points; inf if it has none). Edges matter for polygons, whose vertices can be far apart."""
    s_count, p_count = seg_valid.shape
    out = np.full(s_count, np.inf)
    for s in range(s_count):
        best = np.inf
        for p in range(p_count):
            if not seg_valid[s, p]:
                continue
            ax, ay = seg_xy[s, p, 0], seg_xy[s, p, 1]
            d = (ax - qx) ** 2 + (ay - qy) ** 2
            if p + 1 < p_count and seg_valid[s, p + 1]:
                bx, by = seg_xy[s, p + 1, 0] - ax, seg_xy[s, p + 1, 1] - ay
                ll = bx * bx + by * by
                if ll > 0:
                    t = ((qx - ax) * bx + (qy - ay) * by) / ll
                    if 0.0 < t < 1.0:
                        d = min(d, (ax + t * bx - qx) ** 2 + (ay + t * by - qy) ** 2)
            if d < best:
                best = d
        out[s] = best
    return out
