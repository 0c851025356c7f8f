"""Numba kernels of the Argoverse forecasting metrics (private; call them through `metrics.py`).

Every kernel has a plain-numpy/Python oracle in `reference.py`. Arithmetic is float64 throughout and follows
argoverse-api's `eval_forecasting.py` step by step (spec §2.2): errors are ``sqrt(dx * dx + dy * dy)``, ADE sums
the per-step errors in step order, the top-K probabilities are summed in rank order. So a per-agent value equals
the official one to the last bit; only the final means over agents are summed pairwise (numpy) rather than
left to right.
"""

from __future__ import annotations

import math

import numpy as np

from kemp_data.jit import njit


@njit
def _renormalised(probs, row, order, n, pick):
    """probs[row, pick] over the sum of the top-n kept modes `order[:n]` (the official top-K renormalisation)."""
    total = 0.0
    for j in range(n):
        total += probs[row, order[j]]
    return probs[row, pick] / total


@njit
def rank_modes(probs, u, m, has_probs, order):
    """order[:m] = mode slots by descending probability, ties in list order (the official stable
    argsort of -p, spec §2.2 step 2); list order without probabilities."""
    for j in range(m):
        order[j] = j
    if not has_probs:
        return
    for j in range(1, m):  # insertion sort: stable, and m is small (a handful of modes)
        cur = order[j]
        pc = probs[u, cur]
        i = j - 1
        while i >= 0 and probs[u, order[i]] < pc:
            order[i + 1] = order[i]
            i -= 1
        order[i + 1] = cur


@njit
def last_valid(valid, row, horizon):
    for t in range(horizon - 1, -1, -1):
        if valid[row, t]:
            return t
    return -1


@njit
def point_error(traj, u, s, t, gt, g):
    dx = traj[u, s, t, 0] - gt[g, t, 0]
    dy = traj[u, s, t, 1] - gt[g, t, 1]
    return math.sqrt(dx * dx + dy * dy)


@njit
def masked_ade(traj, u, s, gt, valid, g, horizon):
    acc = 0.0
    n = 0
    for t in range(horizon):
        if valid[g, t]:
            acc += point_error(traj, u, s, t, gt, g)
            n += 1
    return acc / n


@njit(nogil=True)
def single_agent(traj, gt, valid, probs, has_probs, num_modes, k, horizon, best_mode, ade, fde, p_best, start,
                 stop):
    """Per agent u in start:stop: the best of the top-min(k, m) modes by FDE (strict <, first wins), its ADE and FDE,
    and its probability renormalised over the kept modes (spec §2.2 steps 1-6).

    traj (U, M, T, 2), gt (U, T, 2), valid (U, T); FDE is taken at the last valid step below `horizon`
    and ADE averages the valid steps (every step is valid in the official setting).
    """
    for u in range(start, stop):
        m = num_modes[u]
        n = min(k, m)
        order = np.empty(m, np.int64)
        rank_modes(probs, u, m, has_probs, order)
        last = last_valid(valid, u, horizon)
        best_j = 0
        best_f = np.inf
        for j in range(n):
            f = point_error(traj, u, order[j], last, gt, u)
            if f < best_f:
                best_f = f
                best_j = j
        s = order[best_j]
        best_mode[u] = s
        fde[u] = best_f
        ade[u] = masked_ade(traj, u, s, gt, valid, u, horizon)
        p_best[u] = _renormalised(probs, u, order, n, s) if has_probs else np.nan


@njit(nogil=True)
def trajectory_errors(traj, gt, valid, num_modes, horizon, ade, fde, start, stop):
    """(U, M) ADE and FDE of every mode slot (NaN past num_modes) of the agents start:stop; av2's compute_ade /
    compute_fde."""
    n_modes = traj.shape[1]
    for u in range(start, stop):
        last = last_valid(valid, u, horizon)
        for s in range(n_modes):
            if s < num_modes[u]:
                ade[u, s] = masked_ade(traj, u, s, gt, valid, u, horizon)
                fde[u, s] = point_error(traj, u, s, last, gt, u)
            else:
                ade[u, s] = np.nan
                fde[u, s] = np.nan


# ------------------------------------------------------------------------------------------------
# Drivable-area compliance (spec §2.3): the first min(k, m) modes in list order, all points drivable
# ------------------------------------------------------------------------------------------------
@njit(nogil=True)
def raster_compliance(traj, units, num_modes, k, drivable, rot, trans, out, start, stop):
    """argoverse-api `get_raster_layer_points_boolean` per point: round the city x, y (half to even, as
    np.round), apply image_T_city, truncate to int64; valid iff 0 < col < W and 0 < row < H; drivable[row, col].
    out[g] = compliant / n for agent units[g], g in start:stop."""
    h, w = drivable.shape
    n_points = traj.shape[2]
    for g in range(start, stop):
        u = units[g]
        n = min(k, num_modes[u])
        good = 0
        for j in range(n):
            ok = True
            for t in range(n_points):
                cx = np.rint(traj[u, j, t, 0])
                cy = np.rint(traj[u, j, t, 1])
                col = np.int64(cx * rot[0, 0] + cy * rot[0, 1] + trans[0])
                row = np.int64(cx * rot[1, 0] + cy * rot[1, 1] + trans[1])
                if not (0 < col < w and 0 < row < h and drivable[row, col]):
                    ok = False
                    break
            if ok:
                good += 1
        out[g] = good / n


@njit
def in_ring(points, start, stop, x, y):
    """Even-odd rule (crossing number) for the implicitly closed ring points[start:stop]."""
    inside = False
    j = stop - 1
    for i in range(start, stop):
        xi, yi = points[i, 0], points[i, 1]
        xj, yj = points[j, 0], points[j, 1]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
        j = i
    return inside


@njit(nogil=True)
def polygon_compliance(traj, units, num_modes, k, unit_set, set_offsets, ring_offsets, ring_box, points, out, start,
                       stop):
    """As raster_compliance, with 'drivable' = inside any ring of the agent's polygon set."""
    n_points = traj.shape[2]
    for g in range(start, stop):
        u = units[g]
        n = min(k, num_modes[u])
        s = unit_set[u]
        r0, r1 = set_offsets[s], set_offsets[s + 1]
        good = 0
        for j in range(n):
            ok = True
            for t in range(n_points):
                x = traj[u, j, t, 0]
                y = traj[u, j, t, 1]
                found = False
                for r in range(r0, r1):
                    if x < ring_box[r, 0] or y < ring_box[r, 1] or x > ring_box[r, 2] or y > ring_box[r, 3]:
                        continue
                    if in_ring(points, ring_offsets[r], ring_offsets[r + 1], x, y):
                        found = True
                        break
                if not found:
                    ok = False
                    break
            if ok:
                good += 1
        out[g] = good / n


# ------------------------------------------------------------------------------------------------
# Multi-world (spec §4.1, §4.3): one world = one joint future of all scored actors of a scenario
# ------------------------------------------------------------------------------------------------
@njit(nogil=True)
def multi_world(traj, gt, valid, probs, has_probs, num_worlds, offsets, k, horizon, collision_threshold,
                best_world, world_ade, world_fde, p_best, actor_ade, actor_fde, actor_collided, start, stop):
    """Per scenario s in start:stop (actors offsets[s]:offsets[s + 1]): among the top-min(k, W_s) worlds, the
    one with the lowest mean FDE over actors (strict <, first wins); its mean ADE and FDE, renormalised
    probability, and per actor ADE, FDE and collision (distance < threshold to another actor at the same step,
    av2's compute_world_collisions) in that world."""
    for s in range(start, stop):
        a0, a1 = offsets[s], offsets[s + 1]
        m = num_worlds[s]
        n = min(k, m)
        order = np.empty(m, np.int64)
        rank_modes(probs, s, m, has_probs, order)
        best_j = 0
        best_f = np.inf
        for j in range(n):
            w = order[j]
            acc = 0.0
            for a in range(a0, a1):
                acc += point_error(traj, a, w, last_valid(valid, a, horizon), gt, a)
            f = acc / (a1 - a0)
            if f < best_f:
                best_f = f
                best_j = j
        w = order[best_j]
        best_world[s] = w
        world_fde[s] = best_f
        acc = 0.0
        for a in range(a0, a1):
            actor_fde[a] = point_error(traj, a, w, last_valid(valid, a, horizon), gt, a)
            actor_ade[a] = masked_ade(traj, a, w, gt, valid, a, horizon)
            acc += actor_ade[a]
        world_ade[s] = acc / (a1 - a0)
        for a in range(a0, a1):
            hit = False
            for b in range(a0, a1):
                if b == a:
                    continue
                for t in range(horizon):
                    dx = traj[a, w, t, 0] - traj[b, w, t, 0]
                    dy = traj[a, w, t, 1] - traj[b, w, t, 1]
                    if math.sqrt(dx * dx + dy * dy) < collision_threshold:
                        hit = True
                        break
                if hit:
                    break
            actor_collided[a] = hit
        p_best[s] = _renormalised(probs, s, order, n, w) if has_probs else np.nan
