"""The hand-computed oracles: argoverse-api's forecasting unit test (spec §2.4) and av2's metric tests (§4.2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kemp_metrics.argoverse import (
    DrivableRaster,
    DrivableRasters,
    ForecastingConfig,
    Forecasts,
    GroundTruthFutures,
    compute_forecasting_metrics,
    trajectory_errors,
)
from kemp_metrics.argoverse import reference as ref

from _support.argoverse_cases import BAD, GOOD, GROUND_TRUTH, SPEC_CASES, all_drivable_raster

KEYS = {"minADE": "min_ade", "minFDE": "min_fde", "MR": "miss_rate", "p-minADE": "p_min_ade",
        "p-minFDE": "p_min_fde", "p-MR": "p_miss_rate", "brier-minADE": "brier_min_ade",
        "brier-minFDE": "brier_min_fde"}


def _kemp(trajs, probs, k, *, dac: bool = False) -> dict:
    f = Forecasts(np.array(trajs)[None], None if probs is None else np.array(probs, dtype=float)[None])
    drivable = None
    if dac:
        mask, se2 = all_drivable_raster()
        drivable = DrivableRasters((DrivableRaster(mask, se2),), np.zeros(1, np.int64))
    cfg = ForecastingConfig(ks=(k,), horizon=30, miss_threshold_m=1.0)
    return compute_forecasting_metrics(f, GroundTruthFutures(GROUND_TRUTH[None]), cfg, drivable=drivable).to_dict()


@pytest.mark.parametrize("case", list(SPEC_CASES), ids=list(SPEC_CASES))
def test_av1_unit_test_values(case: str) -> None:
    trajs, probs, k, expected = SPEC_CASES[case]
    got = _kemp(trajs, probs, k, dac=True)["metrics"][0]
    official = ref.get_displacement_errors_and_miss_rate({1: trajs}, {1: GROUND_TRUTH}, k, 30, 1.0,
                                                         None if probs is None else {1: probs})
    for name, value in expected.items():
        assert round(got[KEYS[name]], 2) == value, name  # the official test rounds to 2 decimals
        assert round(official[name], 2) == value, name
    for name, value in official.items():
        assert got[KEYS[name]] == pytest.approx(value, abs=1e-15), name
    assert got["dac"] == 1.0  # DAC = 1.0 in every case


def test_av1_unit_test_closed_forms() -> None:
    """The same cases to full precision: -ln p and (1 - p)² of the renormalised probability."""
    m = _kemp([GOOD, BAD], [0.3, 0.2], 2)["metrics"][0]  # renormalised to 0.6, 0.4 (spec §2.2 step 2)
    assert m["min_ade"] == m["min_fde"] == 1.0
    assert m["p_min_fde"] == pytest.approx(1.0 - math.log(0.6), abs=1e-15)
    assert m["brier_min_fde"] == pytest.approx(1.0 + 0.4**2, abs=1e-15)
    assert m["p_miss_rate"] == pytest.approx(0.4, abs=1e-15)
    bad_fde = math.sqrt(8**2 + 8**2)
    m = _kemp([BAD], [1.0], 2)["metrics"][0]
    assert m["min_fde"] == bad_fde
    assert m["min_ade"] == pytest.approx(3.233995360286024, abs=1e-15)
    assert m["p_min_fde"] == bad_fde and m["p_miss_rate"] == 1.0  # -ln 1 = 0; a miss is a p-miss


def test_min_ade_is_that_of_the_min_fde_trajectory() -> None:
    """A mode with the smaller ADE but the larger FDE does not give minADE (spec §2.2 step 5)."""
    t = np.arange(30.0)
    gt = np.stack([t, np.zeros(30)], 1)
    low_ade = gt + np.where(np.arange(30)[:, None] == 29, [3.0, 0.0], [0.0, 0.0])  # ADE 0.1, FDE 3
    low_fde = gt + [0.0, 1.0]  # ADE 1, FDE 1
    f = Forecasts(np.array([[low_ade, low_fde]]))
    m = compute_forecasting_metrics(f, GroundTruthFutures(gt[None]), ForecastingConfig(ks=(6,))).to_dict()
    assert m["metrics"][0]["min_fde"] == 1.0 and m["metrics"][0]["min_ade"] == 1.0


def test_probability_clip_only_in_p_metrics() -> None:
    """p* below 0.05 costs -ln 0.05 in the p-metrics, the full (1 - p*)² in brier (spec §2.2 step 7)."""
    t = np.arange(30.0)
    gt = np.stack([t, np.zeros(30)], 1)
    far = gt + [50.0, 0.0]
    f = Forecasts(np.array([[gt + [0.0, 0.5], far]]), np.array([[0.01, 0.99]]))
    m = compute_forecasting_metrics(f, GroundTruthFutures(gt[None]), ForecastingConfig(ks=(2,))).to_dict()["metrics"][0]
    assert m["p_min_fde"] == pytest.approx(0.5 - math.log(0.05), abs=1e-15)
    assert m["brier_min_fde"] == pytest.approx(0.5 + 0.99**2, abs=1e-15)
    f0 = Forecasts(np.array([[gt + [0.0, 0.5], far]]), np.array([[0.0, 1.0]]))  # p* = 0: -ln 0 clipped
    m0 = compute_forecasting_metrics(f0, GroundTruthFutures(gt[None]), ForecastingConfig(ks=(2,))).to_dict()
    assert m0["metrics"][0]["p_min_fde"] == pytest.approx(0.5 - math.log(0.05), abs=1e-15)
    assert m0["metrics"][0]["p_miss_rate"] == 1.0  # 1 - p* with p* = 0


def test_ties_keep_submission_order() -> None:
    """Equal probabilities: the stable sort keeps list order, so K = 1 takes the first of them (spec §2.2)."""
    first, second = GROUND_TRUTH + [1.0, 0.0], GROUND_TRUTH + [3.0, 0.0]
    assert _kemp([first, second], [0.5, 0.5], 1)["metrics"][0]["min_fde"] == 1.0
    assert _kemp([second, first], [0.5, 0.5], 1)["metrics"][0]["min_fde"] == 3.0


# ------------------------------------------------------------------------------------------------
# DAC (spec §2.3)
# ------------------------------------------------------------------------------------------------
def test_dac_raster_semantics() -> None:
    """Index 0 is never drivable; coordinates round half to even; the first n modes in list order count,
    whatever their probabilities."""
    mask = np.ones((50, 50))
    mask[:, 30:] = 0.0  # x >= 30 is off the road
    raster = DrivableRaster(mask, np.eye(3))
    pts = np.array([[0.4, 5.0], [5.0, 0.4], [29.5, 5.0], [30.5, 5.0], [29.4, 5.0], [20.0, 49.0], [50.0, 3.0]])
    # rint: 0.4→0 (index 0: invalid), 29.5→30 (off), 30.5→30 (off), 29.4→29 (on), row 49 (on, < 50), 50 (out)
    expected = [False, False, False, False, True, True, False]
    assert raster.is_drivable(pts).tolist() == expected
    assert ref.raster_points_drivable(pts, mask, np.eye(3)).tolist() == expected
    t = np.linspace(1, 20, 30)
    on = np.stack([t, np.full(30, 10.0)], 1)
    off = on + [15.0, 0.0]  # reaches x = 35
    gt = on[None]
    f = Forecasts(np.array([[off, on, on]]), np.array([[0.1, 0.2, 0.7]]))
    areas = DrivableRasters((raster,), np.zeros(1, np.int64))
    res = compute_forecasting_metrics(f, GroundTruthFutures(gt), ForecastingConfig(ks=(1, 2, 3)), drivable=areas)
    # K = 1 takes the first mode in list order (off), although the most probable is on the road.
    assert [b.dac for b in res.breakdowns] == [0.0, 0.5, pytest.approx(2 / 3)]
    official = [ref.get_drivable_area_compliance({1: [off, on, on]}, {1: "MIA"}, k, {"MIA": (mask, np.eye(3))})
                for k in (1, 2, 3)]
    assert official == [b.dac for b in res.breakdowns]


def test_dac_raster_translation() -> None:
    """image_T_city is applied to the rounded city coordinates (a pure translation, like the release's)."""
    mask = np.zeros((10, 10))
    mask[4, 7] = 1.0
    se2 = np.array([[1.0, 0, 502.0], [0, 1.0, -545.0], [0, 0, 1]])
    raster = DrivableRaster(mask, se2)
    assert raster.is_drivable(np.array([[-495.2, 549.4], [-495.0, 550.0]])).tolist() == [True, False]


# ------------------------------------------------------------------------------------------------
# av2 tests/unit/datasets/motion_forecasting/eval/test_metrics.py (spec §4.2): GT = zeros, N = 10
# ------------------------------------------------------------------------------------------------
def _av2_cases() -> tuple[np.ndarray, np.ndarray]:
    n = 10
    x = np.arange(n, dtype=float)
    forecasts = np.stack([np.ones((n, 2)), np.stack([x, np.zeros(n)], 1), np.stack([x, x], 1)])
    return forecasts, np.zeros((n, 2))


def test_av2_ade_fde_oracle() -> None:
    forecasts, gt = _av2_cases()
    ade, fde = trajectory_errors(Forecasts(forecasts[None]), GroundTruthFutures(gt[None]))
    np.testing.assert_allclose(ade[0], [math.sqrt(2), 4.5, 6.36396103], atol=1e-8)
    np.testing.assert_allclose(fde[0], [math.sqrt(2), 9.0, 9 * math.sqrt(2)], atol=1e-12)
    np.testing.assert_allclose(ade[0], ref.compute_ade(forecasts, gt), rtol=1e-15)
    np.testing.assert_allclose(fde[0], ref.compute_fde(forecasts, gt), rtol=1e-15)


def test_av2_brier_oracle() -> None:
    """brier-FDE = FDE + (1 - p)²; with normalize=True, p / 10 summing to 0.1 renormalises to the same."""
    forecasts, gt = _av2_cases()
    p = np.array([0.9, 0.02, 0.08])
    expected = ref.compute_fde(forecasts, gt) + (1 - p) ** 2
    np.testing.assert_allclose(ref.compute_brier_fde(forecasts, gt, p), expected, rtol=1e-15)
    np.testing.assert_allclose(ref.compute_brier_fde(forecasts, gt, p / 10, normalize=True), expected, rtol=1e-15)
    with pytest.raises(ValueError, match="outside the range"):
        ref.compute_brier_fde(forecasts, gt, p * 2)
    # kemp's brier-minFDE at K = 3: the best (min FDE) mode is the constant one, p = 0.9.
    res = compute_forecasting_metrics(Forecasts(forecasts[None], p[None]), GroundTruthFutures(gt[None]),
                                      ForecastingConfig.for_dataset("av2", ks=(3,), horizon=10))
    assert res.breakdowns[0].brier_min_fde == pytest.approx(expected[0], abs=1e-15)
