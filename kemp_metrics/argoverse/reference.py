"""Plain-numpy/Python oracle of the Argoverse metrics, written from the spec for clarity, not speed.

Every kernel in `_kernels.py` is tested against these functions. The AV1 functions take the official
argument form (dicts keyed by sequence id) and return the official keys (spec §2.1-2.3); the AV2 ones
mirror av2's `eval/metrics.py` primitives (spec §4.1) and the leaderboard selection (spec §4.3).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import numpy as np

from kemp_metrics.argoverse.config import LOW_PROB_THRESHOLD_FOR_METRICS

__all__ = [
    "compute_ade",
    "compute_brier_ade",
    "compute_brier_fde",
    "compute_fde",
    "compute_is_missed_prediction",
    "compute_world_ade",
    "compute_world_brier_fde",
    "compute_world_collisions",
    "compute_world_fde",
    "compute_world_misses",
    "get_displacement_errors_and_miss_rate",
    "get_drivable_area_compliance",
    "multi_world_metrics",
    "point_in_polygon",
    "raster_points_drivable",
    "single_agent_leaderboard",
]


# ------------------------------------------------------------------------------------------------
# Argoverse 1: eval_forecasting.py (spec §2.2-2.3)
# ------------------------------------------------------------------------------------------------
def _ade(forecast: np.ndarray, gt: np.ndarray) -> float:
    n = forecast.shape[0]
    return float(sum(math.sqrt((forecast[i, 0] - gt[i, 0]) ** 2 + (forecast[i, 1] - gt[i, 1]) ** 2)
                     for i in range(n)) / n)


def _fde(forecast: np.ndarray, gt: np.ndarray) -> float:
    return math.sqrt((forecast[-1, 0] - gt[-1, 0]) ** 2 + (forecast[-1, 1] - gt[-1, 1]) ** 2)


def get_displacement_errors_and_miss_rate(
    forecasted_trajectories: Mapping[object, Sequence[np.ndarray]],
    gt_trajectories: Mapping[object, np.ndarray],
    max_guesses: int,
    horizon: int,
    miss_threshold: float,
    forecasted_probabilities: Mapping[object, Sequence[float]] | None = None,
) -> dict[str, float]:
    """Spec §2.2, step by step; keys minADE, minFDE, MR and (with probabilities) p-minADE, p-minFDE, p-MR,
    brier-minADE, brier-minFDE. Each is the mean over the sequences of gt_trajectories."""
    per: dict[str, list[float]] = {key: [] for key in ("minADE", "minFDE", "MR", "p-minADE", "p-minFDE", "p-MR",
                                                         "brier-minADE", "brier-minFDE")}
    clip = -np.log(LOW_PROB_THRESHOLD_FOR_METRICS)
    for seq, gt in gt_trajectories.items():
        forecasts = forecasted_trajectories[seq]
        n = min(max_guesses, len(forecasts))  # step 1
        if forecasted_probabilities is not None:  # step 2: top n by probability, stable, renormalised
            probs = forecasted_probabilities[seq]
            order = np.argsort([-p for p in probs], kind="stable")
            kept = [probs[t] for t in order[:n]]
            total = sum(kept)
            kept = [p / total for p in kept]
        else:
            order = np.arange(len(forecasts))
        candidates = [forecasts[t] for t in order[:n]]
        best, best_fde = 0, float("inf")
        for j, forecast in enumerate(candidates):  # steps 3-5: strict <, the first minimum wins
            fde = _fde(forecast[:horizon], gt[:horizon])
            if fde < best_fde:
                best, best_fde = j, fde
        ade = _ade(candidates[best][:horizon], gt[:horizon])  # minADE: the ADE of the min-FDE trajectory
        missed = best_fde > miss_threshold  # step 6
        per["minADE"].append(ade)
        per["minFDE"].append(best_fde)
        per["MR"].append(float(missed))
        if forecasted_probabilities is not None:  # step 7
            p = kept[best]
            penalty = min(-np.log(p), clip) if p > 0 else clip
            per["p-minADE"].append(ade + penalty)
            per["p-minFDE"].append(best_fde + penalty)
            per["p-MR"].append(1.0 if missed else 1.0 - p)
            per["brier-minADE"].append(ade + (1 - p) ** 2)
            per["brier-minFDE"].append(best_fde + (1 - p) ** 2)
    return {key: sum(v) / len(v) for key, v in per.items() if v}


def raster_points_drivable(points: np.ndarray, mask: np.ndarray, image_T_city: np.ndarray) -> np.ndarray:
    """argoverse-api get_raster_layer_points_boolean (spec §2.3): (N, 2) city → (N,) bool."""
    city = np.round(np.asarray(points)[:, :2]).astype(np.int64)
    img = (city @ np.asarray(image_T_city)[:2, :2].T + np.asarray(image_T_city)[:2, 2]).astype(np.int64)
    values = np.full(len(img), 0.0)
    ok = (img[:, 1] > 0) * (img[:, 1] < mask.shape[0]) * (img[:, 0] > 0) * (img[:, 0] < mask.shape[1])
    values[ok] = mask[img[ok, 1], img[ok, 0]]
    return values == 1.0


def get_drivable_area_compliance(
    forecasted_trajectories: Mapping[object, Sequence[np.ndarray]],
    city_names: Mapping[object, str],
    max_n_guesses: int,
    rasters: Mapping[str, tuple[np.ndarray, np.ndarray]],
) -> float:
    """Spec §2.3 with the city rasters given as {city: (mask, image_T_city)} instead of ArgoverseMap()."""
    scores = []
    for seq, trajectories in forecasted_trajectories.items():
        mask, se2 = rasters[city_names[seq]]
        n = min(max_n_guesses, len(trajectories))
        good = sum(int(raster_points_drivable(t, mask, se2).all()) for t in trajectories[:n])  # list order
        scores.append(good / n)
    return sum(scores) / len(scores)


def point_in_polygon(ring: np.ndarray, x: float, y: float) -> bool:
    """Even-odd rule for the implicitly closed polygon ring (P, 2)."""
    inside = False
    n = len(ring)
    for i in range(n):
        xi, yi = ring[i, 0], ring[i, 1]
        xj, yj = ring[i - 1, 0], ring[i - 1, 1]
        if (yi > y) != (yj > y) and x < (xj - xi) * (y - yi) / (yj - yi) + xi:
            inside = not inside
    return inside


# ------------------------------------------------------------------------------------------------
# Argoverse 2: eval/metrics.py primitives (spec §4.1) and the leaderboards (spec §4.3)
# ------------------------------------------------------------------------------------------------
def compute_ade(forecasted_trajectories: np.ndarray, gt_trajectory: np.ndarray) -> np.ndarray:
    """(K, N, 2), (N, 2) → (K,) mean over N of the L2 error."""
    return np.linalg.norm(forecasted_trajectories - gt_trajectory, axis=2).mean(axis=1)


def compute_fde(forecasted_trajectories: np.ndarray, gt_trajectory: np.ndarray) -> np.ndarray:
    """(K,) the L2 error at the last row."""
    return np.linalg.norm((forecasted_trajectories - gt_trajectory)[:, -1], axis=-1)


def compute_is_missed_prediction(forecasted_trajectories: np.ndarray, gt_trajectory: np.ndarray,
                                 miss_threshold_m: float = 2.0) -> np.ndarray:
    return compute_fde(forecasted_trajectories, gt_trajectory) > miss_threshold_m


def _brier(forecasted_trajectories: np.ndarray, probs: np.ndarray, normalize: bool) -> np.ndarray:
    probs = np.asarray(probs, dtype=np.float64)
    if len(forecasted_trajectories) != len(probs):
        raise ValueError("one probability per trajectory")
    if ((probs < 0.0) | (probs > 1.0)).any():  # checked before normalisation (spec §4.1)
        raise ValueError("At least one forecast probability falls outside the range [0, 1].")
    if normalize:
        probs = probs / probs.sum()
    return (1 - probs) ** 2


def compute_brier_ade(forecasted_trajectories: np.ndarray, gt_trajectory: np.ndarray, probs: np.ndarray,
                      normalize: bool = False) -> np.ndarray:
    return compute_ade(forecasted_trajectories, gt_trajectory) + _brier(forecasted_trajectories, probs, normalize)


def compute_brier_fde(forecasted_trajectories: np.ndarray, gt_trajectory: np.ndarray, probs: np.ndarray,
                      normalize: bool = False) -> np.ndarray:
    return compute_fde(forecasted_trajectories, gt_trajectory) + _brier(forecasted_trajectories, probs, normalize)


def compute_world_fde(world_trajectories: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(M, K, N, 2), (M, N, 2) → (K,) mean over actors of the FDE."""
    return np.stack([compute_fde(f, g) for f, g in zip(world_trajectories, gt, strict=True)]).mean(axis=0)


def compute_world_ade(world_trajectories: np.ndarray, gt: np.ndarray) -> np.ndarray:
    return np.stack([compute_ade(f, g) for f, g in zip(world_trajectories, gt, strict=True)]).mean(axis=0)


def compute_world_misses(world_trajectories: np.ndarray, gt: np.ndarray, miss_threshold_m: float = 2.0) -> np.ndarray:
    """(M, K) bool."""
    return np.stack([compute_fde(f, g) for f, g in zip(world_trajectories, gt, strict=True)]) > miss_threshold_m


def compute_world_brier_fde(world_trajectories: np.ndarray, gt: np.ndarray, world_probs: np.ndarray,
                            normalize: bool = False) -> np.ndarray:
    return np.stack([compute_brier_fde(f, g, world_probs, normalize)
                     for f, g in zip(world_trajectories, gt, strict=True)]).mean(axis=0)


def compute_world_collisions(world_trajectories: np.ndarray, collision_threshold_m: float = 1.0) -> np.ndarray:
    """(M, K) bool: the actor comes closer than the threshold to another actor at some step in that world."""
    out = []
    for a in range(len(world_trajectories)):
        d = np.linalg.norm(world_trajectories - world_trajectories[a], axis=-1)  # (M, K, N)
        d[a] = np.inf
        out.append(d.min(axis=-1).min(axis=0) < collision_threshold_m)
    return np.stack(out)


def _top(probs: np.ndarray | None, count: int, k: int) -> tuple[np.ndarray, np.ndarray | None]:
    n = min(k, count)
    if probs is None:
        return np.arange(n), None
    order = np.argsort(-np.asarray(probs[:count]), kind="stable")[:n]
    kept = np.asarray(probs)[order]
    return order, kept / kept.sum()


def single_agent_leaderboard(forecasts: Sequence[np.ndarray], gts: Sequence[np.ndarray],
                             probs: Sequence[np.ndarray] | None, k: int, miss_threshold_m: float = 2.0) -> dict:
    """The AV2 single-agent metrics from the av2 primitives: per scenario the top-k modes by probability
    (renormalised), best = argmin FDE, minADE of that mode, brier = FDE + (1 - p*)²; means over scenarios."""
    rows = []
    for i, (f, g) in enumerate(zip(forecasts, gts, strict=True)):
        order, p = _top(None if probs is None else probs[i], len(f), k)
        fde = compute_fde(f[order], g)
        best = int(np.argmin(fde))
        ade = compute_ade(f[order], g)[best]
        row = [ade, fde[best], float(fde[best] > miss_threshold_m)]
        if p is not None:
            row.append(fde[best] + (1 - p[best]) ** 2)
        rows.append(row)
    values = np.array(rows)
    out = {"min_ade": values[:, 0].mean(), "min_fde": values[:, 1].mean(), "miss_rate": values[:, 2].mean()}
    if probs is not None:
        out["brier_min_fde"] = values[:, 3].mean()
    return out


def multi_world_metrics(worlds: Sequence[np.ndarray], gts: Sequence[np.ndarray], probs: Sequence[np.ndarray] | None,
                        k: int, miss_threshold_m: float = 2.0, collision_threshold_m: float = 1.0) -> dict:
    """Spec §4.3 from the av2 world primitives: worlds[s] (M, W, N, 2), gts[s] (M, N, 2), probs[s] (W,)."""
    ade, fde, brier, misses, collisions = [], [], [], [], []
    for s, (f, g) in enumerate(zip(worlds, gts, strict=True)):
        order, p = _top(None if probs is None else probs[s], f.shape[1], k)
        f = f[:, order]
        world_fde = compute_world_fde(f, g)
        best = int(np.argmin(world_fde))
        fde.append(world_fde[best])
        ade.append(compute_world_ade(f, g)[best])
        if p is not None:
            brier.append(compute_world_brier_fde(f, g, p)[best])
        misses.extend(compute_world_misses(f, g, miss_threshold_m)[:, best].tolist())
        collisions.extend(compute_world_collisions(f, collision_threshold_m)[:, best].tolist())
    out = {"avg_min_ade": float(np.mean(ade)), "avg_min_fde": float(np.mean(fde)),
           "actor_miss_rate": float(np.mean(misses)), "actor_collision_rate": float(np.mean(collisions))}
    if probs is not None:
        out["avg_brier_min_fde"] = float(np.mean(brier))
    return out
