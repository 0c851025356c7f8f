"""Validation errors of the config, the GT and the predictions: one clear line each."""

from __future__ import annotations

import numpy as np
import pytest

from kemp_metrics.errors import ConfigError, GroundTruthError, MetricsError, PredictionError
from kemp_metrics.womd import (
    GroundTruth,
    MotionMetricsConfig,
    Predictions,
    StepConfig,
    compute_motion_metrics,
)

from _support.womd_cases import CONFIG_T, build, spec_min_ade_predictions, spec_scenario


def test_errors_are_value_errors():
    assert issubclass(PredictionError, MetricsError)
    assert issubclass(MetricsError, ValueError)


def test_challenge_config_values():
    cfg = MotionMetricsConfig.challenge()
    assert (cfg.num_track_steps, cfg.num_prediction_steps, cfg.step_ratio) == (91, 16, 5)
    assert cfg.measurement_steps == (5, 9, 15)
    assert [cfg.track_index(m) for m in cfg.measurement_steps] == [40, 60, 90]
    assert [cfg.horizon_s(m) for m in cfg.measurement_steps] == [3.0, 5.0, 8.0]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(prediction_steps_per_second=20), "multiple of prediction_steps_per_second"),
        (dict(prediction_steps_per_second=3), "multiple of prediction_steps_per_second"),
        (dict(speed_lower_bound=11.0, speed_upper_bound=1.4), "speed_lower_bound"),
        (dict(step_configurations=(StepConfig(16, 1.0, 2.0),)), r"measurement_step 16 must be in \[0, 16\)"),
        (dict(step_configurations=()), "must not be empty"),
        (dict(step_configurations=(StepConfig(5, 1, 2), StepConfig(5, 1, 2))), "configured twice"),
        (dict(max_predictions=0), "max_predictions must be >= 1"),
        (dict(trajectory_rules="2019"), "trajectory_rules"),
        (dict(overlap_heading="mean"), "overlap_heading"),
    ],
    ids=[
        "psps_gt_tsps",
        "not_divisible",
        "bounds",
        "step_eq_P",
        "no_steps",
        "dup_step",
        "k0",
        "rules",
        "heading",
    ],
)
def test_config_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        MotionMetricsConfig(**kwargs)


def test_step_threshold_error():
    with pytest.raises(ConfigError, match="lateral_miss_threshold_m must be a finite positive"):
        StepConfig(5, -1.0, 2.0)


def _gt(**changes):
    kw = spec_scenario()
    kw.update(changes)
    return kw


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (lambda g: g["states"].__setitem__((0, 2, 0), np.nan), "NaN/inf"),
        (lambda g: g["states"].__setitem__((1, 2, 4), np.inf), "NaN/inf"),
        (lambda g: g.__setitem__("object_id", np.array([1, 1])), "duplicate object id 1 in scenario test"),
        (lambda g: g.__setitem__("object_type", np.array([1, 7])), "object_type must be in 0..4"),
        (lambda g: g.__setitem__("valid", np.ones((2, 4), bool)), "valid must be bool with shape"),
        (lambda g: g.__setitem__("scenario_offsets", np.array([0, 3])), "scenario_offsets must start at 0"),
        (lambda g: g.__setitem__("states", g["states"][..., :6]), r"shape \(T, S, 7\)"),
    ],
    ids=["nan", "inf", "duplicate_ids", "bad_type", "valid_shape", "offsets", "features"],
)
def test_ground_truth_errors(change, match):
    g = _gt()
    change(g)
    with pytest.raises(GroundTruthError, match=match):
        GroundTruth(**g)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        (
            lambda p: p["trajectories"].__setitem__((0, 1, 0, 2, 0), np.nan),
            "unit 0: trajectories contain NaN/inf",
        ),
        (
            lambda p: p["trajectories"].__setitem__((0, 0, 1, 0, 1), -np.inf),
            "unit 0: trajectories contain NaN/inf",
        ),
        (
            lambda p: p["scores"].__setitem__((0, 1), -0.1),
            r"unit 0 mode 1: score -0.1\d* must be finite and >= 0",
        ),
        (lambda p: p.__setitem__("num_modes", np.array([3])), "num_modes 3 must be in 1..2"),
        (lambda p: p.__setitem__("num_modes", np.array([0])), "num_modes 0 must be in 1..2"),
        (lambda p: p.__setitem__("scores", np.ones((1, 3))), "scores must be numeric with shape"),
        (lambda p: p.__setitem__("track_index", np.array([0, 1])), "track_index must have shape"),
    ],
    ids=["nan", "inf", "negative_score", "too_many_modes", "zero_modes", "scores_shape", "index_shape"],
)
def test_prediction_errors(change, match):
    p = spec_min_ade_predictions()
    p["trajectories"] = p["trajectories"].astype(np.float64).copy()
    p["scores"] = p["scores"].astype(np.float64)
    change(p)
    with pytest.raises(PredictionError, match=match):
        Predictions(**p)


def test_nan_in_padding_modes_is_allowed():
    p = spec_min_ade_predictions()
    p["trajectories"] = p["trajectories"].copy()
    p["trajectories"][0, 1] = np.nan
    p["num_modes"] = np.array([1])
    res = compute_motion_metrics(GroundTruth(**spec_scenario()), Predictions(**p), CONFIG_T)
    assert res.breakdown("VEHICLE", 3).min_ade == pytest.approx(5.97487, abs=1e-4)


def test_wrong_trajectory_length():
    p = spec_min_ade_predictions()
    p["trajectories"] = p["trajectories"][:, :, :, :3]
    with pytest.raises(PredictionError, match="trajectories must have 4 points, got 3"):
        compute_motion_metrics(*build(spec_scenario(), p), CONFIG_T)


def test_wrong_track_length():
    with pytest.raises(GroundTruthError, match="tracks must have 91 states, got 5"):
        compute_motion_metrics(*build(spec_scenario(), spec_min_ade_predictions()), MotionMetricsConfig())


def test_object_predicted_twice():
    g = spec_scenario()
    p = spec_min_ade_predictions()
    marginal = dict(
        trajectories=p["trajectories"][:, :, :1].repeat(2, axis=0),
        scores=p["scores"].repeat(2, axis=0),
        track_index=np.array([[0], [0]]),
    )
    with pytest.raises(PredictionError, match="object id 1 in scenario test is predicted twice"):
        compute_motion_metrics(*build(g, marginal), CONFIG_T)


def test_joint_agents_from_two_scenarios():
    g = spec_scenario()
    g.update(scenario_offsets=np.array([0, 1, 2]), scenario_id=("a", "b"))
    with pytest.raises(PredictionError, match="different scenarios"):
        compute_motion_metrics(*build(g, spec_min_ade_predictions()), CONFIG_T)


def test_bad_backend():
    with pytest.raises(ValueError, match="backend must be 'numba' or 'reference'"):
        compute_motion_metrics(*build(spec_scenario(), spec_min_ade_predictions()), CONFIG_T, backend="tf")
