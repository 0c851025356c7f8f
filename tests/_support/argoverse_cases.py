"""Shared inputs of the Argoverse metric tests: the AV1 unit-test trajectories (spec §2.4), random cases and
synthetic AV2 scenarios in a form av2's serializer can write (tools/av2_official/run_av2.py "serialize")."""

from __future__ import annotations

import json
import os
import uuid
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]
REAL_AV2_ID = "0a1e6f0a-1817-4a98-b02e-db8c9327d151"


def shared_data_dir() -> Path:
    env = os.environ.get("KEMP_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


# ------------------------------------------------------------------------------------------------
# argoverse-api tests/test_eval_forecasting.py (spec §2.4): MIA, horizon 30, miss threshold 1.0
# ------------------------------------------------------------------------------------------------
GT_X = [93] * 11 + [94] * 10 + [95] * 3 + [94] * 4 + [95] * 2
GT_Y = [3979, 3978, 3977, 3976, 3976, 3975, 3974, 3973, 3972, 3971, 3970, 3969, 3969, 3968, 3967, 3966, 3966, 3965,
        3964, 3963, 3962, 3961, 3960, 3959, 3957, 3957, 3956, 3955, 3953, 3952]
GROUND_TRUTH = np.array([GT_X, GT_Y], dtype=np.float64).T  # (30, 2)
GOOD = GROUND_TRUTH + [1.0, 0.0]  # ADE = FDE = 1
BAD = np.concatenate([GROUND_TRUTH[:21] + [2.0, 0.0],
                      np.array([[97, 3961], [97, 3960], [98, 3960], [98, 3960], [99, 3960], [100, 3960],
                                [101, 3960], [102, 3960], [103, 3960]], dtype=np.float64)])  # ADE 3.23, FDE 11.31

# (forecasts, probabilities, K, expected values rounded to 2 decimals as the official test does)
SPEC_CASES = {
    "good-bad-0.8-0.2-K2": ([GOOD, BAD], [0.8, 0.2], 2,
                            {"minADE": 1.0, "minFDE": 1.0, "MR": 0.0, "p-minFDE": 1.22, "p-MR": 0.20,
                             "brier-minFDE": 1.04}),
    "bad-1.0-K2": ([BAD], [1.0], 2, {"minFDE": 11.31, "minADE": 3.23, "MR": 1.0}),
    "good-bad-0.2-0.8-K1": ([GOOD, BAD], [0.2, 0.8], 1, {"minFDE": 11.31}),
    "good-bad-0.3-0.2-K2": ([GOOD, BAD], [0.3, 0.2], 2, {"brier-minFDE": 1.16, "p-MR": 0.4, "p-minFDE": 1.51}),
    "good-bad-0.5-0.5-K2": ([GOOD, BAD], [0.5, 0.5], 2, {"brier-minFDE": 1.25, "p-MR": 0.5, "p-minFDE": 1.69}),
    "bad-bad-good-noprob-K2": ([BAD, BAD, GOOD], None, 2, {"minFDE": 11.31}),
}


def all_drivable_raster(shape: tuple[int, int] = (4000, 200)) -> tuple[np.ndarray, np.ndarray]:
    """A (H, W) raster drivable everywhere, with an identity image_T_city (the unit test's DAC = 1.0)."""
    return np.ones(shape), np.eye(3)


# ------------------------------------------------------------------------------------------------
# Random single-agent and multi-world cases
# ------------------------------------------------------------------------------------------------
def random_single(rng: np.random.Generator, u: int, m: int, t: int, *, ties: bool = False, zeros: bool = False,
                  ragged: bool = True, scale: float = 3.0):
    """trajectories (U, M, T, 2), gt (U, T, 2), probabilities (U, M), num_modes (U,); probabilities drawn from a
    small set when ``ties`` (so equal probabilities happen), some exactly 0 when ``zeros``."""
    origin = rng.uniform(-3000, 3000, (u, 1, 2))
    steps = rng.normal(0, 1, (u, t, 2)).cumsum(axis=1)
    gt = origin + steps
    traj = gt[:, None] + rng.normal(0, scale, (u, m, 1, 2)) + rng.normal(0, 0.5, (u, m, t, 2)).cumsum(axis=2)
    if ties:
        probs = rng.choice([0.1, 0.2, 0.2, 0.5], size=(u, m))
    else:
        probs = rng.random((u, m))
    if zeros:
        probs[rng.random((u, m)) < 0.2] = 0.0
    num_modes = rng.integers(1, m + 1, u) if ragged else np.full(u, m)
    probs[np.arange(m)[None, :] >= num_modes[:, None]] = 0.0
    probs[np.arange(u), 0] = np.maximum(probs[:, 0], 0.05)  # every agent has a positive probability
    return traj, gt, probs, num_modes.astype(np.int64)


def random_worlds(rng: np.random.Generator, s: int, w: int, t: int, max_actors: int = 5):
    """(A, W, T, 2) world trajectories, offsets (S + 1,), gt (A, T, 2), probabilities (S, W) summing to 1."""
    counts = rng.integers(1, max_actors + 1, s)
    offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
    a = int(offsets[-1])
    gt = rng.uniform(-100, 100, (a, 1, 2)) + rng.normal(0, 1, (a, t, 2)).cumsum(axis=1)
    traj = gt[:, None] + rng.normal(0, 2, (a, w, 1, 2)) + rng.normal(0, 0.3, (a, w, t, 2)).cumsum(axis=2)
    probs = rng.dirichlet(np.ones(w), size=s)
    return traj, offsets, gt, probs


# ------------------------------------------------------------------------------------------------
# Synthetic AV2 scenarios for av2's own serializer
# ------------------------------------------------------------------------------------------------
def synthetic_av2_scenarios(rng: np.random.Generator, count: int, *, scored: int = 2, others: int = 4):
    """Scenarios as arrays: a focal track, `scored` SCORED_TRACKs, the AV and `others` fragments.

    Returns (npz arrays, meta dict) in the layout run_av2.py "serialize" reads, plus each scenario's scored
    futures {id: {track: (60, 2)}} for building predictions.
    """
    arrays: dict[str, np.ndarray] = {}
    scenarios, futures = [], {}
    for _ in range(count):
        sid = str(uuid.UUID(int=int(rng.integers(0, 2**62)) << 64 | int(rng.integers(0, 2**62))))
        ids = [str(x) for x in rng.choice(np.arange(100_000, 999_999), size=1 + scored + others, replace=False)]
        tracks = []
        futures[sid] = {}
        for j, tid in enumerate([ids[0], *ids[1 : 1 + scored], "AV", *ids[1 + scored :]]):
            cat = 3 if j == 0 else 2 if j <= scored else 1 if tid == "AV" else 0
            if cat >= 1:
                steps = np.arange(110)
            else:
                n = int(rng.integers(10, 60))
                lo = int(rng.integers(0, 110 - n))
                steps = np.arange(lo, lo + n)
            speed = rng.uniform(0, 14)
            ang = rng.uniform(-np.pi, np.pi)
            p0 = rng.uniform(-500, 500, 2) + [4000.0, -2000.0]
            vel = speed * np.array([np.cos(ang), np.sin(ang)])
            pos = p0 + np.outer(steps * 0.1, vel) + rng.normal(0, 0.05, (len(steps), 2)).cumsum(axis=0)
            key = f"{sid}/{tid}"
            arrays[f"{key}/timesteps"] = steps.astype(np.int64)
            arrays[f"{key}/position"] = pos
            arrays[f"{key}/heading"] = np.full(len(steps), ang)
            arrays[f"{key}/velocity"] = np.repeat(vel[None], len(steps), axis=0)
            tracks.append({"id": tid, "type": "vehicle" if cat >= 1 else "pedestrian", "category": cat})
            if cat in (2, 3):
                futures[sid][tid] = pos[50:110]
        scenarios.append({"id": sid, "focal": ids[0], "city": "austin", "map_id": 74806, "tracks": tracks})
    meta = {"scenarios": scenarios}
    arrays["meta"] = np.array(json.dumps(meta))
    return arrays, meta, futures


def noisy_worlds(rng: np.random.Generator, futures: dict[str, dict[str, np.ndarray]], worlds: int = 6,
                 scale: float = 1.5):
    """Multi-world predictions around the true futures: {sid: (probs (W,), {track: (W, 60, 2)})}."""
    out = {}
    for sid, tracks in futures.items():
        probs = rng.dirichlet(np.ones(worlds))
        out[sid] = (probs, {t: f[None] + rng.normal(0, scale, (worlds, 1, 2))
                            + rng.normal(0, 0.2, (worlds, 60, 2)).cumsum(axis=1) for t, f in tracks.items()})
    return out
