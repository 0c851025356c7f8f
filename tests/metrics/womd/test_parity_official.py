"""Parity with the official WOMD TF op (waymo-open-dataset 1.6.7), run in its own venv.

The venv is found through $KEMP_WOMD_OFFICIAL_VENV (default .cache/womd-official-venv, relative to
the repo root); build it with tools/official_womd/build_venv.sh. Without it these tests skip.
All cases go to the op in one subprocess call (the TF import is the slow part).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kemp_metrics.womd import MotionMetricsConfig, compute_motion_metrics

from _support.official_runner import official_python, run_official
from _support.strict import skip_or_fail
from _support.womd_cases import (
    A2,
    CONFIG_T,
    CONFIG_T_VELOCITY,
    build,
    concat_cases,
    joint_predictions,
    random_scenarios,
    spec_min_ade_predictions,
    spec_mr_map_cases,
    spec_scenario,
    spec_velocity_cases,
    with_last,
)

pytestmark = [pytest.mark.parity, pytest.mark.slow]  # the official implementations run in their own venvs


@pytest.fixture(autouse=True, scope="module")
def _official_venv() -> None:
    if official_python() is None:
        skip_or_fail("official WOMD venv not found: run tools/official_womd/build_venv.sh or set "
                     "KEMP_WOMD_OFFICIAL_VENV")

TOLERANCE = {
    "min_ade": 1e-4,
    "min_fde": 1e-4,
    "miss_rate": 1e-5,
    "overlap_rate": 1e-5,
    "mean_average_precision": 1e-5,
}
CHALLENGE = MotionMetricsConfig()


def _cases():
    cases = {}
    for name, g, p, _, _ in spec_mr_map_cases():
        cases[f"spec_{name}"] = (*build(g, p), CONFIG_T)
    for name, g, p, _ in spec_velocity_cases():
        cases[f"spec_velocity_{name}"] = (*build(g, p), CONFIG_T_VELOCITY)
    cases["spec_min_ade"] = (*build(spec_scenario(), spec_min_ade_predictions()), CONFIG_T)
    cases["spec_batch"] = (
        *concat_cases(
            [
                (spec_scenario(), spec_min_ade_predictions()),
                (spec_scenario(), spec_min_ade_predictions(id2_j1_y=(2, 3, 5, 5))),
            ]
        ),
        CONFIG_T,
    )
    zeros = np.zeros((4, 2))
    cases["spec_object_and_trajectory_types"] = (
        *build(
            spec_scenario(stationary_id1=True, id2_type=2),
            joint_predictions([(0.8, zeros, with_last(A2, (-7.01, 0))), (0.5, zeros, A2)]),
        ),
        CONFIG_T,
    )
    random_kinds = {
        "marginal": (dict(), 150),
        "joint": (dict(joint=True), 100),
        "score_ties": (dict(score_decimals=1), 80),
        "coarse_ties": (dict(score_decimals=0, k=6), 40),
        "invalid_at_measurement": (dict(invalid_at_measurement=0.35, dropout=0.2), 80),
        "late_agents": (dict(late_start=0.7), 80),
        "fewer_modes": (dict(k=3), 60),
        "one_mode": (dict(k=1), 40),
        "more_than_k_modes": (dict(k=8), 60),
        "stationary": (dict(motion_p=(0.0, 0.0, 0.0, 0.2, 0.8)), 60),
        "u_turns": (dict(motion_p=(0.0, 0.2, 0.8, 0.0, 0.0)), 60),
        "heading_near_pi": (dict(heading_center=math.pi, area_m=20.0), 60),
        "dense_overlaps": (dict(area_m=12.0, tracks=(8, 20)), 40),
        "minus_one_fill": (dict(invalid_fill=-1.0, dropout=0.2), 60),
        "joint_ties_invalid": (dict(joint=True, score_decimals=1, invalid_at_measurement=0.3), 80),
    }
    for i, (name, (kwargs, n)) in enumerate(random_kinds.items()):
        cases[f"random_{name}"] = (*random_scenarios(np.random.default_rng(100 + i), n, **kwargs), CHALLENGE)
    return cases


@pytest.fixture(scope="module")
def parity():
    cases = _cases()
    official = run_official(cases)
    return cases, official


def test_every_case_ran(parity):
    cases, official = parity
    errors = {k: v["error"] for k, v in official.items() if "error" in v}
    assert not errors
    assert set(official) == set(cases)


def _compare(mine: dict, theirs: dict) -> dict[str, float]:
    diffs = {}
    for name, tol in TOLERANCE.items():
        a, b = mine[name], theirs[name]
        assert a.shape == b.shape, name
        # A breakdown without data is -1 in both.
        np.testing.assert_array_equal(a == -1.0, b == -1.0, err_msg=f"{name}: breakdowns with data differ")
        diffs[name] = float(np.max(np.abs(a - b))) if a.size else 0.0
        assert diffs[name] <= tol, f"{name}: mine {a.tolist()} official {b.tolist()}"
    return diffs


@pytest.mark.parametrize(
    "heading", ["circular", "arithmetic"], ids=["circular_heading", "arithmetic_heading"]
)
def test_parity_all_cases(parity, heading):
    cases, official = parity
    worst = dict.fromkeys(TOLERANCE, 0.0)
    for name, (gt, preds, cfg) in cases.items():
        if heading == "arithmetic":
            cfg = MotionMetricsConfig(**{**cfg.__dict__, "overlap_heading": "arithmetic"})
        mine = compute_motion_metrics(gt, preds, cfg).official_vectors()
        try:
            diffs = _compare(mine, official[name])
        except AssertionError as exc:
            raise AssertionError(f"case {name}: {exc}") from None
        worst = {k: max(worst[k], diffs[k]) for k in worst}
    print(f"max |kemp - official| over {len(cases)} cases ({heading} heading): {worst}")


def test_parity_cases_are_not_trivial(parity):
    """The random cases exercise misses, overlaps, several buckets and all three types."""
    cases, official = parity
    res = official["random_marginal"]
    assert (res["miss_rate"] > 0).any()
    assert (res["overlap_rate"] > 0).any()
    assert (res["min_ade"] > 0).all()
    per = compute_motion_metrics(*cases["random_u_turns"][:2]).per_object
    assert {4, 7} <= set(per.trajectory_type.tolist())  # LEFT_U_TURN and the merged RIGHT_(U_)TURN
