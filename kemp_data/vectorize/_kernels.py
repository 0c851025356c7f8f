"""numba kernels of the vectorizer. Plain-numpy references live in tests/_support/vectorize_reference.py."""

from __future__ import annotations

import numpy as np

from kemp_data.jit import njit
from kemp_data.sorting import kth_smallest, sorted_copy, stable_argsort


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


# ---------------------------------------------------------------------------------------------------------
# The fused per-scene path of `vectorize_scene`: the map's segments are described, not copied (a segment is
# a range of its feature's walk), the nearest segments are found with a bounding-box prune, and every output
# column is written once, in its final dtype. The values are those of the plain path (`MapSegments` +
# `segment_distances` + numpy): the same float64 operations, in the same order.

TWO_PI = 2.0 * np.pi


@njit
def segment_table(point_offsets, points, closed, break_distance, points_per_segment):
    """The segments of `split_segments` (same order), described instead of copied.

    Returns, for S segments: feature (S,) int64; first (S,) int64, the index of the segment's first point in
    its feature's walk (walk index j is point `point_offsets[f] + (j if j < n else j - n)`); length (S,)
    int64, its number of points; prev (S,) int64, the point index of the run point before its first point
    (-1 at the start of a run); geometry (6, S) float64, world frame, m: rows min x, max x, min y, max y of the
    segment's points, widened by a margin far above rounding (so that the squared distance to this box is a
    lower bound of `segment_distances`), then x, y of its first point.
    """
    nf = len(point_offsets) - 1
    cap = len(points) + nf  # at most one segment per walked point
    feature = np.empty(cap, np.int64)
    first = np.empty(cap, np.int64)
    length = np.empty(cap, np.int64)
    prev = np.empty(cap, np.int64)
    geo = np.empty((6, cap))
    bd2 = break_distance * break_distance
    k = 0
    for f in range(nf):
        s, e = point_offsets[f], point_offsets[f + 1]
        n = e - s
        if n == 0:
            continue
        m = _run_length(points, s, n, closed[f])
        run_start = 0
        for i in range(1, m + 1):
            brk = i == m
            if not brk and not closed[f]:  # a polyline's walk is its points (m = n): no wrap; inline, as below
                a = s + i  # (a numba call per point costs more than the work)
                brk = (points[a - 1, 0] - points[a, 0]) ** 2 + (points[a - 1, 1] - points[a, 1]) ** 2 > bd2
            if not brk:
                continue
            c0 = run_start
            while True:
                c1 = min(c0 + points_per_segment, i)
                feature[k] = f
                first[k] = c0
                length[k] = c1 - c0
                prev[k] = s + c0 - 1 if c0 > run_start else -1  # (c0 < n: no wrap)
                p = s + c0
                x0, x1, y0, y1 = points[p, 0], points[p, 0], points[p, 1], points[p, 1]
                for j in range(c0 + 1, c1):
                    p = s + j if j < n else s + j - n
                    x0 = min(x0, points[p, 0])
                    x1 = max(x1, points[p, 0])
                    y0 = min(y0, points[p, 1])
                    y1 = max(y1, points[p, 1])
                eps = 1e-7 * (1.0 + max(max(abs(x0), abs(x1)), max(abs(y0), abs(y1))))
                geo[0, k] = x0 - eps
                geo[1, k] = x1 + eps
                geo[2, k] = y0 - eps
                geo[3, k] = y1 + eps
                p = s + c0  # the first point (never a polygon's closing point: c0 < n)
                geo[4, k] = points[p, 0]
                geo[5, k] = points[p, 1]
                k += 1
                if c1 >= i:
                    break
                c0 = c1 - 1
            run_start = i
    return feature[:k], first[:k], length[:k], prev[:k], np.ascontiguousarray(geo[:, :k])


@njit
def _table_distance(point_offsets, points, f, j0, ln, qx, qy):
    """`segment_distances` of one described segment: the same terms, in the same order."""
    s = point_offsets[f]
    n = point_offsets[f + 1] - s
    best = np.inf
    p = s + _wrap(j0, n)
    for q in range(ln):
        ax, ay = points[p, 0], points[p, 1]
        d = (ax - qx) ** 2 + (ay - qy) ** 2
        if q + 1 < ln:
            p2 = s + _wrap(j0 + q + 1, n)
            bx, by = points[p2, 0] - ax, points[p2, 1] - ay
            ll = bx * bx + by * by
            if ll > 0:
                t = ((qx - ax) * bx + (qy - ay) * by) / ll
                if 0.0 < t < 1.0:
                    d = min(d, (ax + t * bx - qx) ** 2 + (ay + t * by - qy) ** 2)
            p = p2
        if d < best:
            best = d
    return best


@njit
def nearest_segments(point_offsets, points, feature, first, length, geometry, qx, qy, m_cap, chosen):
    """Per query point k, the min(m_cap, S) segments nearest to (qx[k], qy[k]) by (`segment_distances`, index):
    what a stable sort of all S distances would give. chosen: (K, m_cap) int64, filled with segment indices
    in that order (the rest is left as is); returns how many were chosen per query.

    Exact distances are computed only for segments whose bounding box is no farther than T, the m_cap-th
    smallest distance to a segment's first point: at least m_cap segments are within T, so a segment whose
    box is beyond T is never among the chosen. T itself is selected among the first points within a radius
    that holds at least m_cap of them (grown until it does), not among all S.
    """
    s_count = len(feature)
    cnt = min(m_cap, s_count)
    if cnt == 0:
        return 0
    x0, x1, y0, y1, fx, fy = geometry[0], geometry[1], geometry[2], geometry[3], geometry[4], geometry[5]
    ub = np.empty(s_count)
    near = np.empty(s_count)
    cand = np.empty(s_count, np.int64)
    dc = np.empty(s_count)
    r2 = 2500.0  # squared search radius for T, m; adapted to the previous query's T
    for k in range(len(qx)):
        x, y = qx[k], qy[k]
        thr = np.inf
        if s_count > m_cap:
            for g in range(s_count):
                ub[g] = (fx[g] - x) ** 2 + (fy[g] - y) ** 2
            while True:
                nn = 0
                for g in range(s_count):
                    if ub[g] <= r2:
                        near[nn] = ub[g]
                        nn += 1
                if nn >= m_cap:
                    break
                r2 *= 4.0
            thr = kth_smallest(near[:nn], m_cap - 1)
            r2 = max(4.0 * thr, 1.0)
        nc = 0
        for g in range(s_count):
            gx = max(max(x0[g] - x, x - x1[g]), 0.0)
            gy = max(max(y0[g] - y, y - y1[g]), 0.0)
            if (gx * gx + gy * gy) * (1.0 - 1e-9) <= thr:
                cand[nc] = g
                nc += 1
        for i in range(nc):
            g = cand[i]
            dc[i] = _table_distance(point_offsets, points, feature[g], first[g], length[g], x, y)
        order = stable_argsort(dc[:nc])  # ties keep the lower segment index
        for r in range(cnt):
            chosen[k, r] = cand[order[r]]
    return cnt


@njit
def _pad_segment(out_xy, out_dir, out_valid, out_type, out_id, k, r):
    """Row r of sample k of the per-sample map columns as padding: 0 points and directions, False, type 0, id -1."""
    for q in range(out_valid.shape[2]):
        out_xy[k, r, q, 0] = 0.0
        out_xy[k, r, q, 1] = 0.0
        out_dir[k, r, q, 0] = 0.0
        out_dir[k, r, q, 1] = 0.0
        out_valid[k, r, q] = False
    out_type[k, r] = 0
    out_id[k, r] = -1


@njit
def gather_segments(point_offsets, points, feature, first, length, prev, chosen, cnt, ox, oy, cos_h, sin_h,
                    feature_type, feature_id, out_xy, out_dir, out_valid, out_type, out_id):
    """Write the chosen segments in each target's frame: out_xy, out_dir (K, M, P, 2) float32, out_valid (K, M, P)
    bool, out_type (K, M) int8, out_id (K, M) int64. Rows past `cnt` are padding (0, False, 0, -1); points past
    a segment's length are 0 (xy) and the rotated zero vector (dir), as the plain path gives."""
    n_k, m_cap, p_cap = out_valid.shape
    for k in range(n_k):
        c, s, x0, y0 = cos_h[k], sin_h[k], ox[k], oy[k]
        for r in range(m_cap):
            if r >= cnt:
                _pad_segment(out_xy, out_dir, out_valid, out_type, out_id, k, r)
                continue
            g = chosen[k, r]
            f = feature[g]
            st = point_offsets[f]
            n = point_offsets[f + 1] - st
            j0, ln = first[g], length[g]
            out_type[k, r] = feature_type[f]
            out_id[k, r] = feature_id[f]
            for q in range(p_cap):
                ux, uy = 0.0, 0.0
                if q < ln:
                    p = st + j0 + q if j0 + q < n else st + j0 + q - n
                    px, py = points[p, 0], points[p, 1]
                    dx, dy = px - x0, py - y0
                    out_xy[k, r, q, 0] = c * dx + s * dy
                    out_xy[k, r, q, 1] = -s * dx + c * dy
                    out_valid[k, r, q] = True
                    if q > 0 or prev[g] >= 0:
                        o = st + j0 + q - 1 if q > 0 else prev[g]  # (j0 + q - 1 < n)
                        vx, vy = px - points[o, 0], py - points[o, 1]
                    elif ln > 1:
                        o = st + j0 + 1 if j0 + 1 < n else st + j0 + 1 - n
                        vx, vy = points[o, 0] - px, points[o, 1] - py
                    else:
                        vx, vy = 0.0, 0.0
                    norm = np.sqrt(vx * vx + vy * vy)
                    if norm > 0:
                        ux, uy = vx / norm, vy / norm
                else:
                    out_xy[k, r, q, 0] = 0.0
                    out_xy[k, r, q, 1] = 0.0
                    out_valid[k, r, q] = False
                out_dir[k, r, q, 0] = c * ux + s * uy
                out_dir[k, r, q, 1] = -s * ux + c * uy


@njit
def segment_rows(point_offsets, points, feature, first, length, prev, rows, out_xy, out_valid, out_prev,
                 out_has_prev):
    """The segments `rows` (U,) of `segment_table` as a world-frame table (the map table of a shard): out_xy
    (U, P, 2) float64, 0 past a segment's length; out_valid (U, P) bool; out_prev (U, 2) float64, the run's
    point before the segment's first (0 where there is none); out_has_prev (U,) bool. `expand_segments` turns
    rows of it into what `gather_segments` writes, bit for bit."""
    p_cap = out_valid.shape[1]
    for u in range(len(rows)):
        g = rows[u]
        f = feature[g]
        st = point_offsets[f]
        n = point_offsets[f + 1] - st
        j0, ln = first[g], length[g]
        for q in range(p_cap):
            if q < ln:
                p = st + j0 + q if j0 + q < n else st + j0 + q - n
                out_xy[u, q, 0] = points[p, 0]
                out_xy[u, q, 1] = points[p, 1]
                out_valid[u, q] = True
            else:
                out_xy[u, q, 0] = 0.0
                out_xy[u, q, 1] = 0.0
                out_valid[u, q] = False
        o = prev[g]
        out_has_prev[u] = o >= 0
        out_prev[u, 0] = points[o, 0] if o >= 0 else 0.0
        out_prev[u, 1] = points[o, 1] if o >= 0 else 0.0


@njit
def _row_directions(seg_xy, seg_valid, seg_prev, seg_has_prev, g, p_cap, out_dir, out_len):
    """Row g of a `segment_rows` table: out_dir[g] (P, 2) float64, each point's unit direction in the world frame as
    `gather_segments` computes it (from the previous point of its run; a run's first point towards its
    successor; (0, 0) past the segment's end, for a one-point run and for repeated points), and out_len[g] its
    number of points (its valid points are a prefix of the row)."""
    ln = 0
    while ln < p_cap and seg_valid[g, ln]:
        ln += 1
    out_len[g] = ln
    for q in range(p_cap):
        ux, uy = 0.0, 0.0
        if q < ln:
            px, py = seg_xy[g, q, 0], seg_xy[g, q, 1]
            if q > 0:
                vx, vy = px - seg_xy[g, q - 1, 0], py - seg_xy[g, q - 1, 1]
            elif seg_has_prev[g]:
                vx, vy = px - seg_prev[g, 0], py - seg_prev[g, 1]
            elif ln > 1:
                vx, vy = seg_xy[g, 1, 0] - px, seg_xy[g, 1, 1] - py
            else:
                vx, vy = 0.0, 0.0
            norm = np.sqrt(vx * vx + vy * vy)
            if norm > 0:
                ux, uy = vx / norm, vy / norm
        out_dir[g, q, 0] = ux
        out_dir[g, q, 1] = uy


@njit
def expand_segments(seg_xy, seg_valid, seg_prev, seg_has_prev, seg_type, seg_id, index, ox, oy, cos_h, sin_h,
                    seg_dir, seg_len, out_xy, out_dir, out_valid, out_type, out_id):
    """Rows of a `segment_rows` table in each sample's frame: index (K, M) int rows of the table (-1: padding),
    ox, oy, cos_h, sin_h (K,) the frames; writes out_xy, out_dir (K, M, P, 2) float32, out_valid (K, M, P),
    out_type (K, M) int8, out_id (K, M) int64 exactly as `gather_segments` does from the scene (the same
    arithmetic in the same order). seg_dir (U, P, 2) float64 and seg_len (U,) int64 are scratch: a row's world
    directions and length, computed where a sample first uses it (`_row_directions`; the row is then in the
    cache for the scene's other samples) and rotated for each."""
    n_k, m_cap, p_cap = out_valid.shape
    for g in range(len(seg_len)):
        seg_len[g] = -1
    for k in range(n_k):
        c, s, x0, y0 = cos_h[k], sin_h[k], ox[k], oy[k]
        for r in range(m_cap):
            g = index[k, r]
            if g < 0:
                _pad_segment(out_xy, out_dir, out_valid, out_type, out_id, k, r)
                continue
            if seg_len[g] < 0:
                _row_directions(seg_xy, seg_valid, seg_prev, seg_has_prev, g, p_cap, seg_dir, seg_len)
            out_type[k, r] = seg_type[g]
            out_id[k, r] = seg_id[g]
            ln = seg_len[g]
            for q in range(ln):  # (branch-free loops: numba vectorizes them)
                dx, dy = seg_xy[g, q, 0] - x0, seg_xy[g, q, 1] - y0
                out_xy[k, r, q, 0] = c * dx + s * dy
                out_xy[k, r, q, 1] = -s * dx + c * dy
                out_valid[k, r, q] = True
            for q in range(ln, p_cap):
                out_xy[k, r, q, 0] = 0.0
                out_xy[k, r, q, 1] = 0.0
                out_valid[k, r, q] = False
            for q in range(p_cap):
                ux, uy = seg_dir[g, q, 0], seg_dir[g, q, 1]
                out_dir[k, r, q, 0] = c * ux + s * uy
                out_dir[k, r, q, 1] = -s * ux + c * uy


@njit
def wrap_angle(a):
    """(a + pi) % (2 pi) - pi with numpy's floored remainder, bit for bit; the fmod only off [-3 pi, 3 pi)."""
    x = a + np.pi
    if 0.0 <= x < TWO_PI:
        m = x  # (x = -0.0: numpy gives +0.0; both give -pi below)
    elif -TWO_PI < x < 0.0:
        m = x + TWO_PI  # fmod(x) = x, then the sign fix-up
    elif TWO_PI <= x < 2.0 * TWO_PI:
        m = x - TWO_PI  # exact (Sterbenz), as fmod is
    else:
        m = x % TWO_PI
    return m - np.pi


@njit
def agent_states(valid, position, heading, velocity, size, idx, steps, exists, ox, oy, cos_h, sin_h, h0,
                 out_xy, out_heading, out_vel, out_valid, out_size, with_size):
    """States of tracks idx (K, N) (-1: padding) at steps (H,) (exists (H,): inside the scene), in target k's
    frame (origin (ox, oy)[k], heading h0[k], whose cos and sin are given). Writes out_xy, out_vel (K, N, H, 2)
    float32, out_heading (K, N, H) float32 (wrapped to [-pi, pi)), out_valid (K, N, H) bool and, if with_size,
    out_size (K, N, H, 2) float32 (length, width); invalid entries are 0."""
    n_k, n_n = idx.shape
    n_h = len(steps)
    for k in range(n_k):
        c, s, x0, y0, hk = cos_h[k], sin_h[k], ox[k], oy[k], h0[k]
        for i in range(n_n):
            j = idx[k, i]
            for h in range(n_h):
                t = steps[h]
                v = j >= 0 and exists[h] and valid[j, t]
                out_valid[k, i, h] = v
                if v:
                    dx, dy = position[j, t, 0] - x0, position[j, t, 1] - y0
                    out_xy[k, i, h, 0] = c * dx + s * dy
                    out_xy[k, i, h, 1] = -s * dx + c * dy
                    x = np.float64(heading[j, t]) - hk + np.pi  # wrap_angle, inline (see there)
                    if 0.0 <= x < TWO_PI:
                        wa = x
                    elif -TWO_PI < x < 0.0:
                        wa = x + TWO_PI
                    elif TWO_PI <= x < 2.0 * TWO_PI:
                        wa = x - TWO_PI
                    else:
                        wa = x % TWO_PI
                    out_heading[k, i, h] = wa - np.pi
                    vx, vy = np.float64(velocity[j, t, 0]), np.float64(velocity[j, t, 1])
                    out_vel[k, i, h, 0] = c * vx + s * vy
                    out_vel[k, i, h, 1] = -s * vx + c * vy
                    if with_size:
                        out_size[k, i, h, 0] = size[j, t, 0]
                        out_size[k, i, h, 1] = size[j, t, 1]
                else:
                    out_xy[k, i, h, 0] = 0.0
                    out_xy[k, i, h, 1] = 0.0
                    out_heading[k, i, h] = 0.0
                    out_vel[k, i, h, 0] = 0.0
                    out_vel[k, i, h, 1] = 0.0
                    if with_size:
                        out_size[k, i, h, 0] = 0.0
                        out_size[k, i, h, 1] = 0.0


@njit
def nearest_rows(d, k_cap, values, fill, out):
    """Per row of d (R, C): the min(k_cap, C) smallest entries by (distance, column), as a stable sort gives;
    out (R, k_cap) gets values[column] where the distance is finite, else fill; the rest of the row is fill.
    Returns the number of columns taken per row."""
    r_count, c_count = d.shape
    cnt = min(k_cap, c_count)
    for r in range(r_count):
        order = stable_argsort(d[r])
        for i in range(k_cap):
            if i < cnt and d[r, order[i]] < np.inf:
                out[r, i] = values[order[i]]
            else:
                out[r, i] = fill
    return cnt


@njit
def neighbours(valid, position, steps, exists, targets, ox, oy, n_cap, out):
    """The n_cap other tracks nearest to each target (K,) at their last seen step of the window steps (H,)
    (exists (H,): inside the scene), as `nearest_rows` orders them (ties: lower track index); out (K, n_cap)
    int64 track indices, -1 padding. Distances are np.hypot of the world-frame offsets, as numpy computes them."""
    n_a = valid.shape[0]
    cand = np.empty(n_a, np.int64)
    lx, ly = np.empty(n_a), np.empty(n_a)
    c = 0
    for a in range(n_a):
        last = -1
        for h in range(len(steps)):
            if exists[h] and valid[a, steps[h]]:
                last = h
        if last >= 0:
            cand[c] = a
            lx[c] = position[a, steps[last], 0]
            ly[c] = position[a, steps[last], 1]
            c += 1
    d = np.empty((len(targets), c))
    for k in range(len(targets)):
        for i in range(c):
            d[k, i] = np.inf if cand[i] == targets[k] else np.hypot(lx[i] - ox[k], ly[i] - oy[k])
    nearest_rows(d, n_cap, cand[:c], -1, out)


@njit
def signals(step, lane_id, state, stop_point, first, cur, ox, oy, cos_h, sin_h, out_lane, out_state, out_valid,
            out_stop):
    """Traffic lights of the history window first..cur: the signalized lanes observed in it, nearest stop point
    (np.hypot, world frame) first, ties by lane id; out_lane (K, L) int64 (-1 padding), out_state (K, L, H) int8,
    out_valid (K, L, H) bool, out_stop (K, L, 2) float32 (target frame). A lane's state at a step and its stop
    point are those of its last observation."""
    n_k, l_cap, n_h = out_state.shape
    n_obs = 0
    obs = np.empty(len(step), np.int64)
    for i in range(len(step)):
        if first <= step[i] <= cur:
            obs[n_obs] = i
            n_obs += 1
    obs = obs[:n_obs]
    lanes = sorted_copy(lane_id[obs])  # np.unique, without its compile time (kemp_data.sorting)
    u = 0
    for i in range(len(lanes)):
        if i == 0 or lanes[i] != lanes[u - 1]:
            lanes[u] = lanes[i]
            u += 1
    lanes = lanes[:u]
    state_u = np.zeros((u, n_h), np.int8)
    valid_u = np.zeros((u, n_h), np.bool_)
    stop_u = np.zeros((u, 2))
    for i in obs:
        j = np.searchsorted(lanes, lane_id[i])
        state_u[j, step[i] - first] = state[i]
        valid_u[j, step[i] - first] = True
        stop_u[j, 0] = stop_point[i, 0]
        stop_u[j, 1] = stop_point[i, 1]
    d = np.empty((n_k, u))
    for k in range(n_k):
        for j in range(u):
            d[k, j] = np.hypot(stop_u[j, 0] - ox[k], stop_u[j, 1] - oy[k])
    pick = np.empty((n_k, l_cap), np.int64)
    cnt = nearest_rows(d, l_cap, np.arange(u), -1, pick)
    for k in range(n_k):
        c, s = cos_h[k], sin_h[k]
        for r in range(l_cap):
            j = pick[k, r] if r < cnt else -1
            if j >= 0:
                out_lane[k, r] = lanes[j]
                dx, dy = stop_u[j, 0] - ox[k], stop_u[j, 1] - oy[k]
                out_stop[k, r, 0] = c * dx + s * dy
                out_stop[k, r, 1] = -s * dx + c * dy
            else:
                out_lane[k, r] = -1
                out_stop[k, r, 0] = 0.0
                out_stop[k, r, 1] = 0.0
            for h in range(n_h):
                out_state[k, r, h] = state_u[j, h] if j >= 0 else 0
                out_valid[k, r, h] = valid_u[j, h] if j >= 0 else False
