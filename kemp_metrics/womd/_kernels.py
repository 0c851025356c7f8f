"""Numba kernels of the WOMD motion metrics (private; call them through `metrics.py`).

Every kernel has a plain-numpy oracle in `reference.py`. Arithmetic follows the official C++:
displacements, box geometry and ADE in float64; ClassifyTrack's speeds and heading difference,
normalized confidences and precision/recall in float32 (WOMD spec §15, §5.3).
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from kemp_data.jit import njit

F32 = np.float32
_PI_6_F32 = np.float32(math.pi / 6.0)
# Priority of TrajectoryType values 0..7 for joint predictions (spec §5.1).
_TRAJ_PRIORITY = np.array([0, 1, 3, 2, 6, 5, 7, 4], dtype=np.int64)


# --------------------------------------------------------------------------------------------
# ClassifyTrack (spec §5.1)
# --------------------------------------------------------------------------------------------
@njit
def normalize_angle(a):
    w = np.fmod(a + math.pi, 2.0 * math.pi)
    if w < 0.0:
        w += 2.0 * math.pi
    return w - math.pi


@njit
def classify_one(states, valid, row, h, current_rules):
    n = valid.shape[1]
    last = -1
    for i in range(n - 1, h, -1):
        if valid[row, i]:
            last = i
            break
    if last == -1 or not valid[row, h]:
        return -1
    x_delta = np.float64(states[row, last, 0]) - np.float64(states[row, h, 0])
    y_delta = np.float64(states[row, last, 1]) - np.float64(states[row, h, 1])
    displacement = math.hypot(x_delta, y_delta)
    raw_diff = F32(F32(states[row, last, 4]) - F32(states[row, h, 4]))
    if current_rules:
        heading_diff = F32(normalize_angle(np.float64(raw_diff)))
    else:
        heading_diff = raw_diff
    h0 = np.float64(F32(states[row, h, 4]))
    c = math.cos(-h0)
    s = math.sin(-h0)
    lon = x_delta * c - y_delta * s
    lat = x_delta * s + y_delta * c
    v0 = F32(math.hypot(np.float64(F32(states[row, h, 5])), np.float64(F32(states[row, h, 6]))))
    v1 = F32(math.hypot(np.float64(F32(states[row, last, 5])), np.float64(F32(states[row, last, 6]))))
    vmax = max(v0, v1)
    dx = F32(lon)
    dy = F32(lat)
    if current_rules:
        stationary_m, straight_lat_m, u_turn_lon_m = 3.0, 2.5, 0.0
    else:
        stationary_m, straight_lat_m, u_turn_lon_m = 5.0, 5.0, -5.0
    if vmax < F32(2.0) and displacement < stationary_m:
        return 0  # STATIONARY
    if abs(heading_diff) < _PI_6_F32:
        if abs(lat) < straight_lat_m:
            return 1  # STRAIGHT
        return 3 if dy < 0 else 2  # STRAIGHT_RIGHT / STRAIGHT_LEFT
    if current_rules:
        right = dy < 0
    else:
        right = heading_diff < -_PI_6_F32 and dy < 0
    if right:
        return 6 if dx < u_turn_lon_m else 7  # RIGHT_U_TURN / RIGHT_TURN
    return 4 if dx < u_turn_lon_m else 5  # LEFT_U_TURN / LEFT_TURN


@njit(nogil=True)
def classify_rows(states, valid, rows, h, current_rules, out, start, stop):
    """out[i] = the trajectory type of track rows[i], for i in start:stop (`kemp_data.jit.run_split` ranges)."""
    for i in range(start, stop):
        out[i] = classify_one(states, valid, rows[i], h, current_rules)


@njit
def unit_trajectory_bucket(agent_types):
    """Highest-priority defined type over agents, RIGHT_U_TURN merged into RIGHT_TURN; -1 if none."""
    best = -1
    for t in agent_types:
        if t < 0:
            continue
        if best < 0 or _TRAJ_PRIORITY[t] > _TRAJ_PRIORITY[best]:
            best = t
    if best == 6:
        best = 7
    return best


# --------------------------------------------------------------------------------------------
# Oriented boxes and convex polygon clipping (spec §6)
# --------------------------------------------------------------------------------------------
@njit
def box_corners(cx, cy, heading, length, width, out):
    """Corners of an oriented box, counter-clockwise, into out (4, 2); length is along heading."""
    c = math.cos(heading)
    s = math.sin(heading)
    hl = 0.5 * length
    hw = 0.5 * width
    out[0, 0] = cx + c * hl - s * hw
    out[0, 1] = cy + s * hl + c * hw
    out[1, 0] = cx - c * hl - s * hw
    out[1, 1] = cy - s * hl + c * hw
    out[2, 0] = cx - c * hl + s * hw
    out[2, 1] = cy - s * hl - c * hw
    out[3, 0] = cx + c * hl + s * hw
    out[3, 1] = cy + s * hl - c * hw


@njit
def convex_intersection_area(a, na, b, nb_, buf1, buf2):
    """Area of the intersection of convex CCW polygons a (na vertices) and b (nb_ vertices).

    Sutherland–Hodgman: clip a by each edge of b. buf1/buf2 are (na + nb_ + 1, 2) scratch buffers.
    """
    n = na
    for i in range(na):
        buf1[i, 0] = a[i, 0]
        buf1[i, 1] = a[i, 1]
    cur = buf1
    nxt = buf2
    for e in range(nb_):
        x1 = b[e, 0]
        y1 = b[e, 1]
        ex = b[(e + 1) % nb_, 0] - x1
        ey = b[(e + 1) % nb_, 1] - y1
        m = 0
        for i in range(n):
            px = cur[i, 0]
            py = cur[i, 1]
            j = i + 1 if i + 1 < n else 0
            qx = cur[j, 0]
            qy = cur[j, 1]
            sp = ex * (py - y1) - ey * (px - x1)  # >= 0: left of (inside) the CCW edge
            sq = ex * (qy - y1) - ey * (qx - x1)
            if sp >= 0.0:
                nxt[m, 0] = px
                nxt[m, 1] = py
                m += 1
                if sq < 0.0:
                    t = sp / (sp - sq)
                    nxt[m, 0] = px + t * (qx - px)
                    nxt[m, 1] = py + t * (qy - py)
                    m += 1
            elif sq >= 0.0:
                t = sp / (sp - sq)
                nxt[m, 0] = px + t * (qx - px)
                nxt[m, 1] = py + t * (qy - py)
                m += 1
        n = m
        tmp = cur
        cur = nxt
        nxt = tmp
        if n < 3:
            return 0.0
    area = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        area += cur[i, 0] * cur[j, 1] - cur[j, 0] * cur[i, 1]
    return 0.5 * area


@njit
def boxes_overlap(ax, ay, ah, al, aw, bx, by, bh, bl, bw, ca, cb, buf1, buf2):
    """True when two oriented boxes intersect with area > 0 (touching does not count).

    Sizes are taken by absolute value: a box with length and width both negative (the -1 fill of
    invalid tf.Example states) has the same corners as its positive twin in the official Box2d.
    Zero-size boxes never overlap.
    """
    al = abs(al)
    aw = abs(aw)
    bl = abs(bl)
    bw = abs(bw)
    if not (al > 0.0 and aw > 0.0 and bl > 0.0 and bw > 0.0):
        return False
    # Circumscribed circles apart => boxes apart (cheap reject before clipping).
    r = 0.5 * (math.hypot(al, aw) + math.hypot(bl, bw))
    dx = ax - bx
    dy = ay - by
    if dx * dx + dy * dy > r * r:
        return False
    box_corners(ax, ay, ah, al, aw, ca)
    box_corners(bx, by, bh, bl, bw, cb)
    return convex_intersection_area(ca, 4, cb, 4, buf1, buf2) > 0.0


@njit
def predicted_heading(traj, s, circular):
    """Heading of the predicted box at point s (spec §6); traj is (P, 2)."""
    p = traj.shape[0]
    if s == 0:
        return math.atan2(traj[1, 1] - traj[0, 1], traj[1, 0] - traj[0, 0])
    if s == p - 1:
        return math.atan2(traj[s, 1] - traj[s - 1, 1], traj[s, 0] - traj[s - 1, 0])
    a = math.atan2(traj[s + 1, 1] - traj[s, 1], traj[s + 1, 0] - traj[s, 0])
    b = math.atan2(traj[s, 1] - traj[s - 1, 1], traj[s, 0] - traj[s - 1, 0])
    if circular:
        return math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))
    return 0.5 * (a + b)


# --------------------------------------------------------------------------------------------
# The per-unit evaluation (spec §3, §4, §5.2, §6)
# --------------------------------------------------------------------------------------------
@njit
def speed_scale(speed, lo, hi, s_lo, s_hi):
    if speed < lo:
        return s_lo
    if speed > hi:
        return s_hi
    return s_lo + (s_hi - s_lo) * (speed - lo) / (hi - lo)


@njit
def select_overlap_mode(scores, n_modes, k_max):
    """argmax of the float32-normalized confidences over the first K (first index wins ties)."""
    total = F32(0.0)
    for k in range(n_modes):
        total = F32(total + scores[k])
    kk = min(n_modes, k_max)
    best = 0
    best_v = F32(-1.0)
    nominal = F32(F32(1.0) / F32(n_modes))
    for k in range(kk):
        v = nominal if total == 0.0 else F32(scores[k] / total)
        if v > best_v:
            best_v = v
            best = k
    return best


@njit
def first_overlap_step(states, valid, track_id, rows, c0, c1, traj_mode, h, r, last_step, circular):
    """Smallest s <= last_step where an agent's predicted box overlaps a GT box; last_step + 1 if none.

    traj_mode: (N, P, 2) predicted points of the selected joint prediction; rows: (N,) GT rows.
    Candidates are the scenario rows [c0, c1) valid at the current index h (spec §6).
    """
    ca = np.empty((4, 2))
    cb = np.empty((4, 2))
    buf1 = np.empty((9, 2))
    buf2 = np.empty((9, 2))
    for s in range(last_step + 1):
        t = (s + 1) * r + h
        for a in range(rows.shape[0]):
            row = rows[a]
            own_id = track_id[row]
            px = np.float64(traj_mode[a, s, 0])
            py = np.float64(traj_mode[a, s, 1])
            ph = predicted_heading(traj_mode[a], s, circular)
            # Box size from the agent's GT state at this step, validity not checked (spec §6).
            pl = np.float64(states[row, t, 2])
            pw = np.float64(states[row, t, 3])
            for c in range(c0, c1):
                if not valid[c, h] or not valid[c, t] or track_id[c] == own_id:
                    continue
                if boxes_overlap(
                    px,
                    py,
                    ph,
                    pl,
                    pw,
                    np.float64(states[c, t, 0]),
                    np.float64(states[c, t, 1]),
                    np.float64(states[c, t, 4]),
                    np.float64(states[c, t, 2]),
                    np.float64(states[c, t, 3]),
                    ca,
                    cb,
                    buf1,
                    buf2,
                ):
                    return s
    return last_step + 1


@njit
def unit_speed_scales(states, rows, h, speed_lo, speed_hi, scale_lo, scale_hi):
    """(N,) the miss thresholds' speed scale of each agent of a unit, from the GT speed at the current index,
    valid or not (spec §4)."""
    scale = np.empty(rows.shape[0])
    for a in range(rows.shape[0]):
        row = rows[a]
        v = F32(math.hypot(np.float64(states[row, h, 5]), np.float64(states[row, h, 6])))
        scale[a] = speed_scale(np.float64(v), speed_lo, speed_hi, scale_lo, scale_hi)
    return scale


@njit
def modes_by_confidence(scores, kk):
    """The first kk modes in descending confidence, a stable insertion sort (spec §5.2; the order of ties does
    not change the mAP samples)."""
    order = np.empty(kk, dtype=np.int64)
    for k in range(kk):
        order[k] = k
    for i in range(1, kk):
        cur = order[i]
        q = i - 1
        while q >= 0 and scores[order[q]] < scores[cur]:
            order[q + 1] = order[q]
            q -= 1
        order[q + 1] = cur
    return order


@njit
def displacement_at_step(states, valid, rows, traj, kk, m, r, h, lat_thr, lon_thr, scale, is_match):
    """One unit at one measurement step m (spec §2, §4): the best mode by ADE and by FDE (over its agents, each
    ADE over the valid steps up to m), whether the GT is valid at m for every agent (`defined`), and the first
    mode whose every agent is within the speed-scaled lateral and longitudinal thresholds (is_match[k] is set
    for every mode when defined). Returns (best_ade, ade_mode, best_fde, fde_mode, first_match, defined)."""
    n_agents = rows.shape[0]
    tm = (m + 1) * r + h
    best_ade = np.inf
    best_ade_k = -1
    best_fde = np.inf
    best_fde_k = -1
    defined = True
    for a in range(n_agents):
        if not valid[rows[a], tm]:
            defined = False
    first_match = -1
    for k in range(kk):
        ade_sum = 0.0
        ade_ok = True
        fde_sum = 0.0
        match = True
        for a in range(n_agents):
            row = rows[a]
            acc = 0.0
            cnt = 0
            for i in range(m + 1):
                t = (i + 1) * r + h
                if valid[row, t]:
                    acc += math.hypot(
                        np.float64(traj[k, a, i, 0]) - np.float64(states[row, t, 0]),
                        np.float64(traj[k, a, i, 1]) - np.float64(states[row, t, 1]),
                    )
                    cnt += 1
            if cnt == 0:
                ade_ok = False
            else:
                ade_sum += acc / cnt
            if defined:
                ex = np.float64(traj[k, a, m, 0]) - np.float64(states[row, tm, 0])
                ey = np.float64(traj[k, a, m, 1]) - np.float64(states[row, tm, 1])
                fde_sum += math.hypot(ex, ey)
                g = np.float64(F32(states[row, tm, 4]))
                c = math.cos(-g)
                sn = math.sin(-g)
                lon = ex * c - ey * sn
                lat = ex * sn + ey * c
                if abs(lat) / scale[a] > lat_thr or abs(lon) / scale[a] > lon_thr:
                    match = False
        if ade_ok:
            val = ade_sum / n_agents
            if val < best_ade:
                best_ade = val
                best_ade_k = k
        if defined:
            val = fde_sum / n_agents
            if val < best_fde:
                best_fde = val
                best_fde_k = k
            is_match[k] = match
            if match and first_match < 0:
                first_match = k
    return best_ade, best_ade_k, best_fde, best_fde_k, first_match, defined


@njit
def ap_codes(order, is_match, kk, hard, soft):
    """The mAP true-positive codes of a unit's modes at one step, in confidence order (spec §5.2): hard 1 for
    the first matching mode, 0 for the others; soft the same, but later matches left out (-1)."""
    found = False
    for q in range(kk):
        k = order[q]
        mt = is_match[k]
        hard[k] = 1 if (mt and not found) else 0
        if mt and found:
            soft[k] = -1  # soft mAP ignores later matches (spec §5.2)
        else:
            soft[k] = hard[k]
        found = found or mt


# The bundles `evaluate_units` takes (namedtuples: numba resolves their fields when it compiles).
TrackArrays = namedtuple("TrackArrays", ["states", "valid", "track_id"])
UnitArrays = namedtuple("UnitArrays", ["rows", "c0", "c1", "traj", "scores", "num_modes"])
StepRules = namedtuple("StepRules", ["msteps", "lat_thr", "lon_thr", "h", "r", "k_max", "speed_lo", "speed_hi",
                                     "scale_lo", "scale_hi", "circular"])
UnitValues = namedtuple("UnitValues", ["min_ade", "ade_mode", "min_fde", "fde_mode", "miss", "match_mode",
                                       "overlap", "overlap_mode", "hard", "soft", "ap_defined"])


@njit(nogil=True)
def evaluate_units(tracks, units, rules, values, start, stop):
    """Every per-unit value of the units start:stop (`kemp_data.jit.run_split` ranges): displacement and miss
    (`displacement_at_step`), the mAP codes (`ap_codes`) at each measurement step, and the overlap of the most
    confident mode.

    tracks: `TrackArrays` of the pooled ground truth; units: `UnitArrays` (each unit's GT rows, its scenario's
    row range c0:c1, trajectories, scores, number of modes); rules: `StepRules` (measurement steps, miss
    thresholds, current index h, step ratio r, modes kept, speed scaling, overlap heading); values: the
    `UnitValues` arrays, filled here.
    """
    states, valid, track_id = tracks.states, tracks.valid, tracks.track_id
    unit_rows, unit_c0, unit_c1, traj, scores, num_modes = (units.rows, units.c0, units.c1, units.traj,
                                                            units.scores, units.num_modes)
    msteps, lat_thr, lon_thr, h, r, k_max = rules.msteps, rules.lat_thr, rules.lon_thr, rules.h, rules.r, rules.k_max
    speed_lo, speed_hi, scale_lo, scale_hi, circular = (rules.speed_lo, rules.speed_hi, rules.scale_lo,
                                                        rules.scale_hi, rules.circular)
    min_ade, ade_mode, min_fde, fde_mode, miss, match_mode = (values.min_ade, values.ade_mode, values.min_fde,
                                                              values.fde_mode, values.miss, values.match_mode)
    overlap, overlap_mode, hard, soft, ap_defined = (values.overlap, values.overlap_mode, values.hard, values.soft,
                                                     values.ap_defined)
    n_steps = msteps.shape[0]
    last_step = np.int64(0)  # not the literal 0: numba would compile first_overlap_step for it as well
    for j in range(n_steps):
        last_step = max(last_step, msteps[j])
    for u in range(start, stop):
        kk = min(num_modes[u], k_max)
        scale = unit_speed_scales(states, unit_rows[u], h, speed_lo, speed_hi, scale_lo, scale_hi)
        order = modes_by_confidence(scores[u], kk)
        is_match = np.zeros(kk, dtype=np.bool_)
        for j in range(n_steps):
            best_ade, best_ade_k, best_fde, best_fde_k, first_match, defined = displacement_at_step(
                states, valid, unit_rows[u], traj[u], kk, msteps[j], r, h, lat_thr[j], lon_thr[j], scale, is_match)
            min_ade[u, j] = best_ade if best_ade_k >= 0 else np.nan
            ade_mode[u, j] = best_ade_k
            min_fde[u, j] = best_fde if best_fde_k >= 0 else np.nan
            fde_mode[u, j] = best_fde_k
            match_mode[u, j] = first_match
            for k in range(hard.shape[2]):
                hard[u, j, k] = -1
                soft[u, j, k] = -1
            if defined and kk > 0:
                miss[u, j] = 0 if first_match >= 0 else 1
                ap_defined[u, j] = True
                ap_codes(order, is_match, kk, hard[u, j], soft[u, j])
            else:
                miss[u, j] = -1
                ap_defined[u, j] = False
        # Overlap (spec §6): one joint prediction, every step up to the largest measurement step.
        sel = select_overlap_mode(scores[u], num_modes[u], k_max)
        overlap_mode[u] = sel
        s_first = first_overlap_step(states, valid, track_id, unit_rows[u], unit_c0[u], unit_c1[u], traj[u, sel],
                                     h, r, last_step, circular)
        for j in range(n_steps):
            overlap[u, j] = 1 if s_first <= msteps[j] else 0


# --------------------------------------------------------------------------------------------
# Average precision of one pooled bucket (spec §5.3)
# --------------------------------------------------------------------------------------------
@njit
def average_precision_sorted(tp, num_gt):
    """AP of samples already sorted (confidence desc, FPs first on ties); tp: (n,) bool."""
    n = tp.shape[0]
    if n == 0:
        return 0.0
    precision = np.empty(n, dtype=np.float32)
    recall = np.empty(n, dtype=np.float32)
    count = 0
    for i in range(n):
        if tp[i]:
            count += 1
        precision[i] = F32(F32(count) / F32(i + 1))
        recall[i] = F32(F32(count) / F32(num_gt))
    hp = np.float64(precision[n - 1])
    hr = np.float64(recall[n - 1])
    area = 0.0
    for i in range(n - 1, -1, -1):
        if np.float64(precision[i]) > hp:
            area += hp * (hr - np.float64(recall[i]))
            hp = np.float64(precision[i])
            hr = np.float64(recall[i])
    return area + hr * hp
