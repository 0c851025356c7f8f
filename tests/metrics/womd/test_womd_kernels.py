"""Numba kernels against the plain-numpy reference (hypothesis + random scenes), and pooling semantics."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kemp_metrics.womd import (
    GroundTruth,
    MotionMetricsConfig,
    Predictions,
    _kernels,
    classify_track,
    classify_tracks,
    compute_motion_metrics,
    compute_per_object,
    reference,
)

from _support.womd_cases import random_scenarios

FAST = settings(max_examples=60, deadline=None)
finite = st.floats(-20, 20, allow_nan=False)
size = st.floats(0.1, 6, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@FAST
@given(finite, finite, angle, size, size, finite, finite, angle, size, size)
def test_intersection_area_matches_reference(ax, ay, ah, al, aw, bx, by, bh, bl, bw):
    a = reference.box_polygon(ax, ay, ah, al, aw)
    b = reference.box_polygon(bx, by, bh, bl, bw)
    ca, cb, buf1, buf2 = np.empty((4, 2)), np.empty((4, 2)), np.empty((9, 2)), np.empty((9, 2))
    _kernels.box_corners(ax, ay, ah, al, aw, ca)
    _kernels.box_corners(bx, by, bh, bl, bw, cb)
    np.testing.assert_allclose(ca, a, atol=1e-12)
    got = _kernels.convex_intersection_area(ca, 4, cb, 4, buf1, buf2)
    want = reference.intersection_area(a, b)
    assert got == pytest.approx(want, abs=1e-9)
    assert got <= min(al * aw, bl * bw) + 1e-9
    assert _kernels.convex_intersection_area(cb, 4, ca, 4, buf1, buf2) == pytest.approx(got, abs=1e-9)


@FAST
@given(
    st.lists(st.tuples(st.floats(-30, 30), st.floats(-30, 30)), min_size=3, max_size=12),
    st.lists(st.booleans(), min_size=12, max_size=12),
    angle,
    st.sampled_from(["current", "2021"]),
)
def test_classify_kernel_matches_reference(points, valid_bits, h0, rules):
    n = len(points)
    states = np.zeros((n, 7))
    states[:, :2] = points
    d = np.diff(states[:, :2], axis=0)
    states[:-1, 4] = np.arctan2(d[:, 1], d[:, 0]) + h0
    states[-1, 4] = states[-2, 4]
    states[:-1, 5:7] = 3 * d
    valid = np.array(valid_bits[:n])
    want = classify_track(states, valid, 1, rules)
    got = classify_tracks(states[None], valid[None], current_index=1, rules=rules)
    assert int(got[0]) == int(want)


@FAST
@given(
    st.lists(st.tuples(st.sampled_from([0.1, 0.2, 0.5, 0.7, 0.9]), st.booleans()), min_size=1, max_size=30),
    st.integers(0, 10),
)
def test_average_precision_kernel_matches_reference(samples, extra_gt):
    num_gt = sum(tp for _, tp in samples) + extra_gt
    if num_gt == 0:
        num_gt = 1
    conf = np.array([s[0] for s in samples], dtype=np.float32)
    tp = np.array([s[1] for s in samples])
    order = np.lexsort((tp, -conf))
    got = _kernels.average_precision_sorted(tp[order], num_gt)
    assert got == pytest.approx(reference.average_precision(samples, num_gt), abs=1e-9)
    assert 0.0 <= got <= 1.0 + 1e-7


SCENE_KINDS = {
    "marginal": dict(),
    "joint": dict(joint=True),
    "ties": dict(score_decimals=1),
    "minus_one_fill": dict(invalid_fill=-1.0),
    "late_and_invalid": dict(late_start=0.6, dropout=0.3, invalid_at_measurement=0.3),
    "near_pi": dict(heading_center=math.pi, area_m=20.0),
    "three_modes": dict(k=3),
    "eight_modes": dict(k=8),
    "float64": dict(float32=False),
}


def _assert_same(per_a, per_b):
    for name in ("min_ade", "min_fde", "miss"):
        np.testing.assert_allclose(getattr(per_a, name), getattr(per_b, name), atol=1e-9, equal_nan=True)
    for name in (
        "ade_mode",
        "fde_mode",
        "matched_mode",
        "overlap",
        "overlap_mode",
        "trajectory_type",
        "object_type",
    ):
        np.testing.assert_array_equal(getattr(per_a, name), getattr(per_b, name), err_msg=name)


@pytest.mark.parametrize("kind", list(SCENE_KINDS), ids=list(SCENE_KINDS))
def test_kernel_matches_reference_on_random_scenes(kind):
    gt, preds = random_scenarios(np.random.default_rng(len(kind)), 12, **SCENE_KINDS[kind])
    cfg = MotionMetricsConfig()
    fast = compute_motion_metrics(gt, preds, cfg)
    slow = compute_motion_metrics(gt, preds, cfg, backend="reference")
    _assert_same(fast.per_object, slow.per_object)
    assert [(b.object_type, b.measurement_step) for b in fast.breakdowns] == [
        (b.object_type, b.measurement_step) for b in slow.breakdowns
    ]
    for a, b in zip(fast.breakdowns, slow.breakdowns, strict=True):
        for name in ("min_ade", "min_fde", "miss_rate", "overlap_rate", "map", "soft_map"):
            assert getattr(a, name) == pytest.approx(getattr(b, name), abs=1e-9), name
        assert a.num_objects == b.num_objects


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["current", "2021"]), st.booleans())
def test_kernel_matches_reference_hypothesis(seed, rules, joint):
    gt, preds = random_scenarios(np.random.default_rng(seed), 4, joint=joint, score_decimals=1)
    cfg = MotionMetricsConfig(trajectory_rules=rules)
    _assert_same(compute_per_object(gt, preds, cfg), compute_per_object(gt, preds, cfg, backend="reference"))


def test_results_do_not_depend_on_scenario_order():
    """§7 / issue #545: pooled once, so permuting scenarios changes nothing."""
    gt, preds = random_scenarios(np.random.default_rng(3), 40)
    perm = np.random.default_rng(4).permutation(gt.num_scenarios)
    counts = np.diff(gt.scenario_offsets)
    new_rows = np.concatenate([np.arange(gt.scenario_offsets[s], gt.scenario_offsets[s + 1]) for s in perm])
    old_to_new = np.empty_like(new_rows)
    old_to_new[new_rows] = np.arange(new_rows.size)
    gt2 = GroundTruth(
        gt.states[new_rows],
        gt.valid[new_rows],
        gt.object_id[new_rows],
        gt.object_type[new_rows],
        np.concatenate([[0], np.cumsum(counts[perm])]),
    )
    unit_perm = np.random.default_rng(5).permutation(preds.num_units)
    preds2 = Predictions(
        preds.trajectories[unit_perm], preds.scores[unit_perm], old_to_new[preds.track_index[unit_perm]]
    )
    a = compute_motion_metrics(gt, preds).to_dict()
    b = compute_motion_metrics(gt2, preds2).to_dict()
    for x, y in zip(a["metrics"], b["metrics"], strict=True):
        for key, value in x.items():
            assert y[key] == pytest.approx(value, abs=1e-12), key


def test_padding_modes_are_ignored():
    gt, preds = random_scenarios(np.random.default_rng(6), 10)
    few = Predictions(preds.trajectories[:, :3], preds.scores[:, :3], preds.track_index)
    padded_traj = preds.trajectories.copy()
    padded_traj[:, 3:] = 1e6
    padded = Predictions(padded_traj, preds.scores, preds.track_index, num_modes=np.full(preds.num_units, 3))
    assert compute_motion_metrics(gt, few).to_dict() == compute_motion_metrics(gt, padded).to_dict()


def test_only_first_k_modes_count():
    """§2: modes after K (in list order) are ignored, even with the highest confidence."""
    gt, preds = random_scenarios(np.random.default_rng(7), 10, k=6)
    traj = np.concatenate([preds.trajectories, preds.trajectories[:, :1]], axis=1)
    traj[:, 6] += 100.0
    scores = np.concatenate([preds.scores, np.full((preds.num_units, 1), 10.0, np.float32)], axis=1)
    seven = Predictions(traj, scores, preds.track_index)
    base, more = compute_motion_metrics(gt, preds), compute_motion_metrics(gt, seven)
    for a, b in zip(base.breakdowns, more.breakdowns, strict=True):
        assert (a.min_ade, a.min_fde, a.miss_rate, a.overlap_rate) == (
            b.min_ade,
            b.min_fde,
            b.miss_rate,
            b.overlap_rate,
        )
        assert a.map == pytest.approx(b.map, abs=1e-12)


def test_result_dict_shape_and_summary():
    gt, preds = random_scenarios(np.random.default_rng(8), 30)
    res = compute_motion_metrics(gt, preds)
    d = json.loads(json.dumps(res.to_dict()))
    assert d["dataset"] == "womd"
    assert {m["object_type"] for m in d["metrics"]} == {"VEHICLE", "PEDESTRIAN", "CYCLIST"}
    first = d["metrics"][0]
    assert list(first) == [
        "object_type",
        "measurement_step",
        "horizon_s",
        "min_ade",
        "min_fde",
        "miss_rate",
        "overlap_rate",
        "map",
        "soft_map",
        "num_objects",
    ]
    assert first["horizon_s"] == 3.0
    assert d["summary"]["soft_map"] == pytest.approx(np.mean([m["soft_map"] for m in d["metrics"]]))
    assert d["summary"]["num_breakdowns"] == 9
    assert d["summary"]["num_objects"] == preds.num_units - int(
        (res.per_object.object_type == 4).sum()
    ) - int((res.per_object.object_type == 0).sum())
    cols = res.per_object.to_columns()
    assert cols["min_ade_15"].shape == (preds.num_units,)
    assert set(np.unique(cols["trajectory_type"])) <= set(range(-1, 8)) - {6}


def test_breakdowns_without_objects_are_left_out():
    gt, preds = random_scenarios(np.random.default_rng(9), 10)
    keep = gt.object_type[preds.track_index[:, 0]] == 1
    only_vehicles = Predictions(preds.trajectories[keep], preds.scores[keep], preds.track_index[keep])
    res = compute_motion_metrics(gt, only_vehicles)
    assert {b.object_type for b in res.breakdowns} == {"VEHICLE"}
    assert res.official_vectors()["mean_average_precision"][3:].tolist() == [-1.0] * 6
    assert res.summary["num_breakdowns"] == 3


@pytest.mark.slow
def test_pooled_kernels_scale():
    """A few thousand scenarios in well under a few seconds once compiled."""
    import time

    gt, preds = random_scenarios(np.random.default_rng(10), 1500)
    compute_motion_metrics(gt, preds)  # compile / load cache
    start = time.perf_counter()
    res = compute_motion_metrics(gt, preds)
    assert time.perf_counter() - start < 5.0
    assert res.summary["num_breakdowns"] == 9
