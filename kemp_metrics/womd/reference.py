"""Plain-numpy oracle of the WOMD motion metrics, written for clarity, not speed.

Each function follows one paragraph of the WOMD spec (cited). The numba kernels in `_kernels.py`
are tested against these functions; nothing here imports the kernels.
"""

from __future__ import annotations

import math

import numpy as np

from kemp_metrics.womd.config import MotionMetricsConfig
from kemp_metrics.womd.trajectory_type import (
    TRAJECTORY_PRIORITY,
    UNDEFINED,
    TrajectoryType,
    classify_track,
    merge_right_u_turn,
)
from kemp_metrics.womd.types import BREAKDOWN_TYPES, OBJECT_TYPE_NAMES, BreakdownMetrics

__all__ = [
    "aggregate",
    "average_angle",
    "average_precision",
    "box_polygon",
    "compute_pr_curve",
    "evaluate_units",
    "intersection_area",
    "polygon_area",
    "prediction_to_polygon",
    "speed_scale",
]

_F32 = np.float32


# ---------------------------------------------------------------- §4 speed scale and displacements
def speed_scale(speed: float, cfg: MotionMetricsConfig) -> float:
    lo, hi = float(_F32(cfg.speed_lower_bound)), float(_F32(cfg.speed_upper_bound))
    s_lo, s_hi = float(_F32(cfg.speed_scale_lower)), float(_F32(cfg.speed_scale_upper))
    if speed < lo:
        return s_lo
    if speed > hi:
        return s_hi
    return s_lo + (s_hi - s_lo) * (speed - lo) / (hi - lo)


def displacement(pred_xy: np.ndarray, gt_state: np.ndarray) -> tuple[float, float, float]:
    """(L2, longitudinal, lateral) error of a predicted point against one GT state (spec §2)."""
    ex = float(pred_xy[0]) - float(gt_state[0])
    ey = float(pred_xy[1]) - float(gt_state[1])
    heading = float(_F32(gt_state[4]))
    lon = ex * math.cos(-heading) - ey * math.sin(-heading)
    lat = ex * math.sin(-heading) + ey * math.cos(-heading)
    return math.hypot(ex, ey), lon, lat


# ---------------------------------------------------------------- §6 polygons
def average_angle(a: float, b: float) -> float:
    """Circular mean of two angles."""
    return math.atan2(math.sin(a) + math.sin(b), math.cos(a) + math.cos(b))


def box_polygon(cx: float, cy: float, heading: float, length: float, width: float) -> np.ndarray:
    """(4, 2) corners, counter-clockwise; length along the heading."""
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64) * [length / 2, width / 2]
    rot = np.array([[math.cos(heading), -math.sin(heading)], [math.sin(heading), math.cos(heading)]])
    return local @ rot.T + [cx, cy]


def polygon_area(poly: np.ndarray) -> float:
    """Signed shoelace area."""
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _inside(point: np.ndarray, poly: np.ndarray) -> bool:
    """Point in a convex CCW polygon, boundary included."""
    for i in range(len(poly)):
        a, b = poly[i], poly[(i + 1) % len(poly)]
        if (b[0] - a[0]) * (point[1] - a[1]) - (b[1] - a[1]) * (point[0] - a[0]) < 0:
            return False
    return True


def intersection_area(a: np.ndarray, b: np.ndarray) -> float:
    """Area of the intersection of two convex CCW polygons.

    Different algorithm from the kernel's Sutherland–Hodgman: collect a's vertices inside b, b's
    inside a and all edge crossings, order them by angle about their centroid, take the shoelace area.
    """
    pts = [p for p in a if _inside(p, b)] + [p for p in b if _inside(p, a)]
    for i in range(len(a)):
        p, r = a[i], a[(i + 1) % len(a)] - a[i]
        for j in range(len(b)):
            q, s = b[j], b[(j + 1) % len(b)] - b[j]
            denom = r[0] * s[1] - r[1] * s[0]
            if denom == 0:
                continue
            t = ((q[0] - p[0]) * s[1] - (q[1] - p[1]) * s[0]) / denom
            w = ((q[0] - p[0]) * r[1] - (q[1] - p[1]) * r[0]) / denom
            if 0 <= t <= 1 and 0 <= w <= 1:
                pts.append(p + t * r)
    if len(pts) < 3:
        return 0.0
    poly = np.array(pts)
    center = poly.mean(axis=0)
    order = np.argsort(np.arctan2(poly[:, 1] - center[1], poly[:, 0] - center[0]))
    return max(polygon_area(poly[order]), 0.0)


def prediction_heading(traj: np.ndarray, s: int, circular: bool = True) -> float:
    """Heading of the predicted box at point s of a (P, 2) trajectory (spec §6)."""

    def direction(i: int, j: int) -> float:
        return math.atan2(traj[j, 1] - traj[i, 1], traj[j, 0] - traj[i, 0])

    if s == 0:
        return direction(0, 1)
    if s == len(traj) - 1:
        return direction(s - 1, s)
    nxt, prev = direction(s, s + 1), direction(s - 1, s)
    return average_angle(nxt, prev) if circular else 0.5 * (nxt + prev)


def prediction_to_polygon(
    cfg: MotionMetricsConfig,
    traj: np.ndarray,
    s: int,
    track_states: np.ndarray,
    use_current_box_dimensions: bool = False,
    circular: bool = True,
) -> np.ndarray:
    """`PredictionToPolygon`: box at predicted point s sized from the GT state at its track step."""
    if len(traj) < 2:
        return np.zeros((0, 2))
    t = cfg.current_index if use_current_box_dimensions else cfg.track_index(s)
    state = track_states[t]
    return box_polygon(
        float(traj[s, 0]),
        float(traj[s, 1]),
        prediction_heading(traj, s, circular),
        float(state[2]),
        float(state[3]),
    )


# ---------------------------------------------------------------- §5.3 PR curve and AP
def compute_pr_curve(samples: list[tuple[float, bool]], num_gt: int) -> list[tuple[float, float]]:
    """(recall, precision) per sample after sorting: confidence desc, FPs first on ties; float32."""
    ordered = sorted(samples, key=lambda cs: (-float(_F32(cs[0])), bool(cs[1])))
    curve, tp = [], 0
    for i, (_, is_tp) in enumerate(ordered):
        tp += int(is_tp)
        curve.append((float(_F32(tp) / _F32(num_gt)), float(_F32(tp) / _F32(i + 1))))
    return curve


def average_precision(samples: list[tuple[float, bool]], num_gt: int) -> float:
    """Area under the monotone precision envelope (PASCAL VOC all points), spec §5.3."""
    curve = compute_pr_curve(samples, num_gt)
    if not curve:
        return 0.0
    area = 0.0
    h_recall, h_precision = curve[-1]
    for recall, precision in reversed(curve):
        if precision > h_precision:
            area += h_precision * (h_recall - recall)
            h_recall, h_precision = recall, precision
    return area + h_recall * h_precision


# ---------------------------------------------------------------- per-unit evaluation
def _normalized_confidences(scores: np.ndarray) -> np.ndarray:
    total = _F32(0.0)
    for c in scores:
        total = _F32(total + _F32(c))
    if total == 0.0:
        return np.full(len(scores), _F32(1.0) / _F32(len(scores)), dtype=np.float32)
    return (scores.astype(np.float32) / total).astype(np.float32)


def evaluate_units(gt, preds, cfg: MotionMetricsConfig) -> dict:
    """Per-unit values with plain loops; same keys as the kernel path of `metrics.py`."""
    u, k_slots, n = preds.trajectories.shape[:3]
    steps = cfg.measurement_steps
    nm = len(steps)
    h, big_k = cfg.current_index, cfg.max_predictions
    circular = cfg.overlap_heading == "circular"
    out = {
        "min_ade": np.full((u, nm), np.nan),
        "ade_mode": np.full((u, nm), -1, np.int8),
        "min_fde": np.full((u, nm), np.nan),
        "fde_mode": np.full((u, nm), -1, np.int8),
        "miss": np.full((u, nm), np.nan),
        "matched_mode": np.full((u, nm), -1, np.int8),
        "overlap": np.zeros((u, nm), bool),
        "overlap_mode": np.zeros(u, np.int8),
        "hard": np.full((u, nm, k_slots), -1, np.int8),
        "soft": np.full((u, nm, k_slots), -1, np.int8),
        "ap_defined": np.zeros((u, nm), bool),
        "trajectory_type": np.full(u, UNDEFINED, np.int8),
    }
    states, valid, ids = gt.states, gt.valid, gt.object_id
    for i in range(u):
        rows = preds.track_index[i]
        n_modes = int(preds.num_modes[i])
        first_k = list(range(min(n_modes, big_k)))  # §2: the first K in list order
        scores = preds.scores[i]
        scales = [
            speed_scale(float(_F32(math.hypot(float(states[r, h, 5]), float(states[r, h, 6])))), cfg)
            for r in rows
        ]
        # §5.1: bucket from the agents' GT tracks.
        best = UNDEFINED
        for r in rows:
            t = classify_track(states[r], valid[r], h, cfg.trajectory_rules)
            if t != UNDEFINED and (best == UNDEFINED or TRAJECTORY_PRIORITY[t] > TRAJECTORY_PRIORITY[best]):
                best = t
        out["trajectory_type"][i] = merge_right_u_turn(best) if best != UNDEFINED else UNDEFINED
        for j, sc in enumerate(cfg.step_configurations):
            m = sc.measurement_step
            tm = cfg.track_index(m)
            lat_thr = float(_F32(sc.lateral_miss_threshold_m))
            lon_thr = float(_F32(sc.longitudinal_miss_threshold_m))
            ades, fdes, matches = {}, {}, {}
            for k in first_k:
                agent_ade: list[float | None] = []
                agent_fde: list[float | None] = []
                agent_hit: list[bool | None] = []
                for a, r in enumerate(rows):
                    errs = [
                        displacement(preds.trajectories[i, k, a, p], states[r, cfg.track_index(p)])[0]
                        for p in range(m + 1)
                        if valid[r, cfg.track_index(p)]
                    ]
                    agent_ade.append(float(np.mean(errs)) if errs else None)  # §3.1 invalid steps skipped
                    if valid[r, tm]:
                        l2, lon, lat = displacement(preds.trajectories[i, k, a, m], states[r, tm])
                        agent_fde.append(l2)
                        agent_hit.append(
                            not (abs(lat) / scales[a] > lat_thr or abs(lon) / scales[a] > lon_thr)
                        )
                    else:
                        agent_fde.append(None)
                        agent_hit.append(None)
                # §3.3 a joint value is undefined if any agent's is.
                defined_ade = [v for v in agent_ade if v is not None]
                defined_fde = [v for v in agent_fde if v is not None]
                if len(defined_ade) == len(agent_ade):
                    ades[k] = sum(defined_ade) / n
                if len(defined_fde) == len(agent_fde):
                    fdes[k] = sum(defined_fde) / n
                    matches[k] = all(agent_hit)
            if ades:
                kbest = min(ades, key=lambda kk: (ades[kk], kk))
                out["min_ade"][i, j], out["ade_mode"][i, j] = ades[kbest], kbest
            if fdes:
                kbest = min(fdes, key=lambda kk: (fdes[kk], kk))
                out["min_fde"][i, j], out["fde_mode"][i, j] = fdes[kbest], kbest
            if matches:
                hits = [k for k in first_k if matches.get(k)]
                out["miss"][i, j] = 0.0 if hits else 1.0
                out["matched_mode"][i, j] = hits[0] if hits else -1
                # §5.2: sort the first min(K, n) by confidence, highest match is the TP.
                found = False
                out["ap_defined"][i, j] = True
                for k in sorted(first_k, key=lambda kk: -float(scores[kk])):
                    tp = matches[k] and not found
                    out["hard"][i, j, k] = int(tp)
                    out["soft"][i, j, k] = -1 if (matches[k] and found) else int(tp)
                    found = found or matches[k]
        # §6 overlap: argmax of normalized confidences over the first K.
        norm = _normalized_confidences(scores[:n_modes])[:big_k]
        sel = int(np.argmax(norm))
        out["overlap_mode"][i] = sel
        scen = int(gt.scenario_of_row(np.array([rows[0]]))[0])
        cands = [c for c in range(gt.scenario_offsets[scen], gt.scenario_offsets[scen + 1]) if valid[c, h]]
        first_hit = None
        for s in range(max(steps) + 1):
            t = cfg.track_index(s)
            for a, r in enumerate(rows):
                box = prediction_to_polygon(
                    cfg, preds.trajectories[i, sel, a], s, np.abs(states[r]), circular=circular
                )
                if not (states[r, t, 2] != 0 and states[r, t, 3] != 0):
                    continue  # zero-size boxes never overlap; negative sizes are taken by absolute value
                for c in cands:
                    if (
                        ids[c] == ids[r]
                        or not valid[c, t]
                        or not (states[c, t, 2] != 0 and states[c, t, 3] != 0)
                    ):
                        continue
                    x, y, heading, length, width = (float(v) for v in states[c, t, [0, 1, 4, 2, 3]])
                    other = box_polygon(x, y, heading, abs(length), abs(width))
                    if intersection_area(box, other) > 0.0:
                        first_hit = s
                        break
                if first_hit is not None:
                    break
            if first_hit is not None:
                break
        for j, m in enumerate(steps):
            out["overlap"][i, j] = first_hit is not None and first_hit <= m
    return out


# ---------------------------------------------------------------- §7 aggregation
def aggregate(per, raw: dict, preds, cfg: MotionMetricsConfig):
    """Breakdowns with plain loops (spec §3.5, §4, §5.3–5.4, §6.4, §7)."""
    result = []
    for t in BREAKDOWN_TYPES:
        units = [i for i in range(len(per.object_type)) if per.object_type[i] == t]
        if not units:
            continue
        for j, m in enumerate(cfg.measurement_steps):

            def mean(values):
                values = [v for v in values if not np.isnan(v)]
                return float(np.mean(values)) if values else 0.0

            maps = []
            for key in ("hard", "soft"):
                aps = []
                for bucket in TrajectoryType:
                    members = [
                        i for i in units if per.trajectory_type[i] == bucket and raw["ap_defined"][i, j]
                    ]
                    samples = [
                        (float(preds.scores[i, k]), raw[key][i, j, k] == 1)
                        for i in members
                        for k in range(raw[key].shape[2])
                        if raw[key][i, j, k] >= 0
                    ]
                    if samples:  # §5.4 buckets without samples are skipped
                        aps.append(average_precision(samples, len(members)))
                maps.append(float(np.mean(aps)) if aps else 0.0)
            result.append(
                BreakdownMetrics(
                    object_type=OBJECT_TYPE_NAMES[t],
                    measurement_step=int(m),
                    horizon_s=cfg.horizon_s(m),
                    min_ade=mean(per.min_ade[units, j]),
                    min_fde=mean(per.min_fde[units, j]),
                    miss_rate=mean(per.miss[units, j]),
                    overlap_rate=float(np.mean(per.overlap[units, j])),
                    map=maps[0],
                    soft_map=maps[1],
                    num_objects=len(units),
                )
            )
    return tuple(result)
