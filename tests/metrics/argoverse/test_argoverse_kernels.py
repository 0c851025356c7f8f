"""The numba kernels against the plain-numpy/Python oracle (kemp_metrics.argoverse.reference), on random inputs."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kemp_metrics.argoverse import (
    DrivablePolygons,
    DrivableRaster,
    DrivableRasters,
    ForecastingConfig,
    Forecasts,
    GroundTruthFutures,
    WorldForecasts,
    compute_forecasting_metrics,
    compute_multi_world_metrics,
    trajectory_errors,
)
from kemp_metrics.argoverse import reference as ref

from _support.argoverse_cases import random_single, random_worlds

NAMES = {"min_ade": "minADE", "min_fde": "minFDE", "miss_rate": "MR", "p_min_ade": "p-minADE",
         "p_min_fde": "p-minFDE", "p_miss_rate": "p-MR", "brier_min_ade": "brier-minADE",
         "brier_min_fde": "brier-minFDE"}
PER_AGENT = {"min_ade": "minADE", "min_fde": "minFDE", "miss": "MR", "p_min_ade": "p-minADE",
             "p_min_fde": "p-minFDE", "p_miss": "p-MR", "brier_min_ade": "brier-minADE",
             "brier_min_fde": "brier-minFDE"}


def _official_dicts(traj, gt, probs, num_modes):
    f = {i: [traj[i, j] for j in range(num_modes[i])] for i in range(len(traj))}
    g = {i: gt[i] for i in range(len(gt))}
    p = None if probs is None else {i: [float(x) for x in probs[i, : num_modes[i]]] for i in range(len(traj))}
    return f, g, p


def _compare(traj, gt, probs, num_modes, ks, horizon, threshold) -> None:
    cfg = ForecastingConfig(ks=ks, horizon=horizon, miss_threshold_m=threshold)
    res = compute_forecasting_metrics(Forecasts(traj, probs, num_modes), GroundTruthFutures(gt), cfg)
    f, g, p = _official_dicts(traj, gt, probs, num_modes)
    for b, per in zip(res.breakdowns, res.per_agent, strict=True):
        official = ref.get_displacement_errors_and_miss_rate(f, g, b.k, horizon, threshold, p)
        got = b.to_dict()
        assert set(NAMES[n] for n in got if n in NAMES) == set(official)
        for name, key in NAMES.items():
            if key in official:
                assert got[name] == pytest.approx(official[key], rel=1e-12, abs=1e-12), (b.k, name)
        # Per agent, the same arithmetic in the same order: equal to the last bit (p-metrics to 1 ulp of log).
        for i in range(len(traj)):
            one = ref.get_displacement_errors_and_miss_rate({0: f[i]}, {0: g[i]}, b.k, horizon, threshold,
                                                            None if p is None else {0: p[i]})
            for name, key in PER_AGENT.items():
                if key in one:
                    assert float(getattr(per, name)[i]) == pytest.approx(one[key], rel=1e-15, abs=1e-15), (i, name)


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("variant", ["plain", "ties", "zeros", "no-probabilities"])
def test_single_agent_matches_reference(seed: int, variant: str) -> None:
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 10))
    traj, gt, probs, n = random_single(rng, 40, m, 30, ties=variant == "ties", zeros=variant == "zeros")
    if variant == "no-probabilities":
        probs = None
    _compare(traj, gt, probs, n, (6, 1, 3), int(rng.integers(1, 31)), float(rng.uniform(0.5, 4.0)))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), u=st.integers(1, 6), m=st.integers(1, 7), t=st.integers(1, 12),
       k=st.integers(1, 8), ties=st.booleans(), zeros=st.booleans(), with_probs=st.booleans(),
       threshold=st.floats(0.0, 10.0))
def test_single_agent_hypothesis(seed, u, m, t, k, ties, zeros, with_probs, threshold) -> None:
    rng = np.random.default_rng(seed)
    traj, gt, probs, n = random_single(rng, u, m, t, ties=ties, zeros=zeros, scale=1.0)
    horizon = int(rng.integers(1, t + 1))
    _compare(traj, gt, probs if with_probs else None, n, (k,), horizon, threshold)


def test_masked_ground_truth() -> None:
    """Invalid GT steps: ADE averages the valid steps, FDE uses the last valid one below the horizon."""
    rng = np.random.default_rng(3)
    traj, gt, probs, n = random_single(rng, 20, 4, 30, ragged=False)
    valid = rng.random((20, 30)) > 0.3
    valid[:, 0] = True
    res = compute_forecasting_metrics(Forecasts(traj, probs), GroundTruthFutures(gt, valid), ForecastingConfig(ks=(4,)))
    ade_all, fde_all = trajectory_errors(Forecasts(traj, probs), GroundTruthFutures(gt, valid))
    for i in range(20):
        last = np.flatnonzero(valid[i])[-1]
        err = np.linalg.norm(traj[i] - gt[i], axis=-1)  # (M, T)
        fde = err[:, last]
        best = int(np.argmin(fde[np.argsort(-probs[i], kind="stable")]))
        mode = np.argsort(-probs[i], kind="stable")[best]
        assert res.per_agent[0].min_fde[i] == pytest.approx(fde[mode], rel=1e-14)
        assert res.per_agent[0].min_ade[i] == pytest.approx(err[mode, valid[i]].mean(), rel=1e-14)
        np.testing.assert_allclose(fde_all[i], fde, rtol=1e-14)
        np.testing.assert_allclose(ade_all[i], err[:, valid[i]].mean(axis=1), rtol=1e-14)


@pytest.mark.parametrize("seed", range(4))
def test_trajectory_errors_match_av2_primitives(seed: int) -> None:
    rng = np.random.default_rng(seed)
    traj, gt, _, n = random_single(rng, 30, 6, 60)
    ade, fde = trajectory_errors(Forecasts(traj, None, n), GroundTruthFutures(gt))
    for i in range(30):
        np.testing.assert_allclose(ade[i, : n[i]], ref.compute_ade(traj[i, : n[i]], gt[i]), rtol=1e-14)
        np.testing.assert_allclose(fde[i, : n[i]], ref.compute_fde(traj[i, : n[i]], gt[i]), rtol=1e-15)
        assert np.isnan(ade[i, n[i]:]).all()


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("k", [1, 3, 6, 8])
def test_multi_world_matches_reference(seed: int, k: int) -> None:
    rng = np.random.default_rng(seed)
    traj, offsets, gt, probs = random_worlds(rng, 25, 6, 60)
    # A close pair in one scenario so that collisions happen.
    a0 = offsets[np.flatnonzero(np.diff(offsets) >= 2)[0]]
    traj[a0 + 1] = traj[a0] + rng.normal(0, 0.4, (6, 60, 2))
    cfg = ForecastingConfig.for_dataset("av2", ks=(k,))
    res = compute_multi_world_metrics(WorldForecasts(traj, offsets, probs), GroundTruthFutures(gt), cfg)
    worlds = [traj[offsets[s] : offsets[s + 1]] for s in range(25)]
    gts = [gt[offsets[s] : offsets[s + 1]] for s in range(25)]
    official = ref.multi_world_metrics(worlds, gts, list(probs), k)
    got = res.breakdowns[0].to_dict()
    assert got["actor_collision_rate"] > 0
    for name, value in official.items():
        assert got[name] == pytest.approx(value, rel=1e-12, abs=1e-12), name


def _square_ring(x0: float, y0: float, size: float) -> np.ndarray:
    return np.array([[x0, y0], [x0 + size, y0], [x0 + size, y0 + size], [x0, y0 + size]])


def test_polygon_dac_matches_reference() -> None:
    rng = np.random.default_rng(11)
    theta = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    star = np.stack([(20 + 8 * np.cos(5 * theta)) * np.cos(theta), (20 + 8 * np.sin(5 * theta)) * np.sin(theta)], 1)
    rings = [star, _square_ring(30, -5, 20), _square_ring(-60, -60, 10)]
    points = np.concatenate(rings)
    ring_offsets = np.r_[0, np.cumsum([len(r) for r in rings])]
    set_offsets = np.array([0, 2, 3])  # set 0: the star and a square; set 1: the far square
    u = 60
    unit_set = rng.integers(0, 2, u)
    traj = rng.uniform(-40, 50, (u, 5, 1, 2)) + rng.normal(0, 1.5, (u, 5, 8, 2)).cumsum(axis=2)
    n = rng.integers(1, 6, u)
    polys = DrivablePolygons(points, ring_offsets, set_offsets, unit_set)
    f = Forecasts(traj, None, n)
    for k in (1, 3, 6):
        got = polys.compliance(f, k)
        for i in range(u):
            own = [rings[r] for r in range(set_offsets[unit_set[i]], set_offsets[unit_set[i] + 1])]
            good = sum(all(any(ref.point_in_polygon(r, x, y) for r in own) for x, y in traj[i, j])
                       for j in range(min(k, n[i])))
            assert got[i] == good / min(k, n[i])
    assert 0 < polys.compliance(f, 6).mean() < 1


def test_raster_dac_matches_reference() -> None:
    rng = np.random.default_rng(5)
    mask = (rng.random((120, 90)) > 0.02).astype(np.float64)
    se2 = np.array([[1.0, 0, 30.0], [0, 1.0, 40.0], [0, 0, 1]])
    raster = DrivableRaster(mask, se2)
    u = 50
    traj = rng.uniform(-40, 60, (u, 6, 1, 2)) + rng.normal(0, 0.7, (u, 6, 30, 2)).cumsum(axis=2)
    n = rng.integers(1, 7, u)
    f = Forecasts(traj, rng.random((u, 6)) + 0.01, n)
    areas = DrivableRasters((raster, DrivableRaster(np.ones((200, 200)), np.eye(3))), rng.integers(0, 2, u))
    cities = {i: ("A", "B")[areas.unit_raster[i]] for i in range(u)}
    rasters = {"A": (mask, se2), "B": (np.ones((200, 200)), np.eye(3))}
    for k in (1, 6):
        got = areas.compliance(f, k).mean()
        official = ref.get_drivable_area_compliance({i: list(traj[i, : n[i]]) for i in range(u)}, cities, k, rasters)
        assert got == pytest.approx(official, rel=1e-14)
    assert 0 < areas.compliance(f, 6).mean() < 1
