"""WOMD spec §13 test vectors (the official C++/op/Python tests), against both backends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kemp_metrics.womd import (
    GroundTruth,
    MotionMetricsConfig,
    Predictions,
    StepConfig,
    TrajectoryType,
    _kernels,
    classify_track,
    classify_tracks,
    compute_motion_metrics,
    reference,
)

from _support.womd_cases import (
    A2,
    CONFIG_T,
    CONFIG_T_VELOCITY,
    build,
    concat_cases,
    joint_predictions,
    spec_min_ade_predictions,
    spec_mr_map_cases,
    spec_scenario,
    spec_velocity_cases,
    with_last,
)

BACKENDS = ["numba", "reference"]

MR_MAP = spec_mr_map_cases()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("name", "gt", "pred", "mr", "map_"), MR_MAP, ids=[c[0] for c in MR_MAP])
def test_miss_rate_and_map_table(name, gt, pred, mr, map_, backend):
    res = compute_motion_metrics(*build(gt, pred), CONFIG_T, backend=backend)
    b = res.breakdown("VEHICLE", 3)
    assert b.miss_rate == mr
    assert b.map == pytest.approx(map_, abs=1e-6)
    assert [x.object_type for x in res.breakdowns] == ["VEHICLE"]


VELOCITY = spec_velocity_cases()


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("name", "gt", "pred", "mr"), VELOCITY, ids=[c[0] for c in VELOCITY])
def test_velocity_scaling(name, gt, pred, mr, backend):
    b = compute_motion_metrics(*build(gt, pred), CONFIG_T_VELOCITY, backend=backend).breakdown("VEHICLE", 3)
    assert b.miss_rate == mr
    assert b.map == pytest.approx(1.0 - mr)


def test_velocity_scale_values():
    # §13.1: vx 1.9999 -> scale 0.749975; vx 2.001 -> 0.75025 (bounds 1..3, scales 0.5..1).
    assert reference.speed_scale(1.9999, CONFIG_T_VELOCITY) == pytest.approx(0.749975, abs=1e-6)
    assert reference.speed_scale(2.001, CONFIG_T_VELOCITY) == pytest.approx(0.75025, abs=1e-6)
    assert _kernels.speed_scale(2.001, 1.0, 3.0, 0.5, 1.0) == pytest.approx(0.75025, abs=1e-6)


@pytest.mark.parametrize("backend", BACKENDS)
def test_object_and_trajectory_types(backend):
    gt = spec_scenario(stationary_id1=True, id2_type=2)
    zeros = np.zeros((4, 2))
    pred = joint_predictions([(0.8, zeros, with_last(A2, (-7.01, 0))), (0.5, zeros, A2)])
    res = compute_motion_metrics(*build(gt, pred), CONFIG_T, backend=backend)
    assert res.breakdown("VEHICLE", 3) is None
    ped = res.breakdown("PEDESTRIAN", 3)
    assert ped.miss_rate == 0.0
    assert ped.map == pytest.approx(0.5)
    # id 1 is STATIONARY, id 2 STRAIGHT; the pair takes the higher priority: STRAIGHT.
    assert res.per_object.trajectory_type.tolist() == [TrajectoryType.STRAIGHT]
    assert res.official_vectors()["min_ade"][0] == -1.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_compute_min_ade(backend):
    res = compute_motion_metrics(
        *build(spec_scenario(), spec_min_ade_predictions()), CONFIG_T, backend=backend
    )
    vec = res.official_vectors()
    assert vec["min_ade"][0] == pytest.approx(5.97487, abs=1e-4)
    assert vec["min_fde"][0] == pytest.approx(8.53553, abs=1e-4)
    assert vec["min_ade"].shape == (3,)
    assert vec["min_ade"][1:].tolist() == [-1.0, -1.0]
    assert res.per_object.ade_mode[0, 0] == 0


@pytest.mark.parametrize("backend", BACKENDS)
def test_python_batch(backend):
    gt, pred = concat_cases(
        [
            (spec_scenario(), spec_min_ade_predictions()),
            (spec_scenario(), spec_min_ade_predictions(id2_j1_y=(2, 3, 5, 5))),
        ]
    )
    b = compute_motion_metrics(gt, pred, CONFIG_T, backend=backend).breakdown("VEHICLE", 3)
    assert b.min_ade == pytest.approx(6.021516, abs=1e-5)
    assert b.min_fde == pytest.approx(8.53553, abs=1e-4)
    assert b.num_objects == 2


def test_invalid_joint_predictions_rejected():
    from kemp_metrics.errors import PredictionError

    pred = joint_predictions([(0.5, A2, A2)])
    pred["track_index"] = np.array([[0, 0]])
    with pytest.raises(PredictionError, match="same track appears twice"):
        Predictions(**pred)


def test_missing_object_predictions_rejected():
    from kemp_metrics.errors import PredictionError

    pred = joint_predictions([(0.5, A2, A2)])
    pred["track_index"] = np.array([[2, 3]])  # objects that do not exist
    with pytest.raises(PredictionError, match="track_index out of range"):
        compute_motion_metrics(GroundTruth(**spec_scenario()), Predictions(**pred), CONFIG_T)


# ------------------------------------------------------------------ §13.2 PR curves and AP
PR_SAMPLES = [(0.3, True), (0.7, False), (0.4, True), (0.8, True), (0.5, False), (0.2, True)]
EQUAL_SAMPLES = [(0.8, True), (0.5, False), (0.5, True), (0.5, True), (0.5, False), (0.5, False)]


@pytest.mark.parametrize(
    ("samples", "expected"),
    [
        (
            PR_SAMPLES,
            [(1 / 6, 1), (1 / 6, 1 / 2), (1 / 6, 1 / 3), (1 / 3, 1 / 2), (1 / 2, 3 / 5), (2 / 3, 2 / 3)],
        ),
        (
            EQUAL_SAMPLES,
            [(1 / 6, 1), (1 / 6, 1 / 2), (1 / 6, 1 / 3), (1 / 6, 1 / 4), (1 / 3, 2 / 5), (1 / 2, 1 / 2)],
        ),
    ],
    ids=["ComputePrCurve", "ComputePrCurveEqualConfidences"],
)
def test_pr_curve(samples, expected):
    curve = reference.compute_pr_curve(samples, 6)
    np.testing.assert_allclose(np.array(curve), np.array(expected), atol=1e-6)


def _kernel_ap(samples, num_gt):
    conf = np.array([s[0] for s in samples], dtype=np.float32)
    tp = np.array([s[1] for s in samples])
    order = np.lexsort((tp, -conf))
    return _kernels.average_precision_sorted(tp[order], num_gt)


@pytest.mark.parametrize(
    ("samples", "num_gt", "expected"),
    [
        ([(0.3, True), (0.7, True), (0.4, False), (0.8, True), (0.5, False), (0.2, False)], 4, 0.65),
        (EQUAL_SAMPLES, 6, 1 / 3),
        ([(0.9, True), (0.8, False), (0.7, True)], 2, 0.83333),  # derived check: hard AP
        ([(0.9, True), (0.7, True)], 2, 1.0),  # derived check: soft AP drops the later match
    ],
    ids=["AP_0.65", "AP_equal_confidences", "derived_hard", "derived_soft"],
)
def test_average_precision(samples, num_gt, expected):
    assert reference.average_precision(samples, num_gt) == pytest.approx(expected, abs=1e-5)
    assert _kernel_ap(samples, num_gt) == pytest.approx(expected, abs=1e-5)


@pytest.mark.parametrize("backend", BACKENDS)
def test_soft_map_derived_check(backend):
    """Object A matches at 0.9 and 0.8, object B at 0.7, same bucket: mAP 0.83333, soft mAP 1."""
    cfg = MotionMetricsConfig()
    states = np.zeros((2, 91, 7))
    t = np.arange(91) * 0.1
    states[0, :, 0] = 10 * t
    states[1, :, 0] = 10 * t
    states[1, :, 1] = 50.0
    states[:, :, 2:4] = [4.5, 2.0]
    states[:, :, 5] = 10.0
    gt = GroundTruth(states, np.ones((2, 91), bool), np.array([7, 8]), np.array([1, 1]), np.array([0, 2]))
    fut = states[:, 15::5, :2]
    traj = np.zeros((2, 2, 1, 16, 2))
    traj[0, 0, 0] = traj[0, 1, 0] = fut[0]
    traj[1, 0, 0] = traj[1, 1, 0] = fut[1]
    traj[1, 1, 0, :, 1] += 30.0  # B's second mode misses (and is an FP at 0.1)
    preds = Predictions(traj, np.array([[0.9, 0.8], [0.7, 0.1]]), np.array([[0], [1]]))
    res = compute_motion_metrics(gt, preds, cfg, backend=backend)
    for b in res.breakdowns:
        assert b.map == pytest.approx(5 / 6, abs=1e-6)
        assert b.soft_map == pytest.approx(1.0)


# ------------------------------------------------------------------ §13.3 utilities
def _track_from_points(points) -> tuple[np.ndarray, np.ndarray]:
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    states = np.zeros((n, 7))
    states[:, :2] = pts
    d = np.diff(pts, axis=0)
    states[:-1, 4] = np.arctan2(d[:, 1], d[:, 0])
    states[:-1, 5:7] = 10 * d
    states[-1, 4:7] = states[-2, 4:7]
    states[:, 2:4] = 1.0
    return states, np.ones(n, bool)


def _negate_x(points):
    return [(-x, y) for x, y in points]


LEFT_180 = [
    (0, 0),
    (-2, 0),
    (-4, 0),
    (-6, -2),
    (-6, -4),
    (-4, -6),
    (-2, -8),
    (0, -10),
    (2, -10),
    (4, -10),
    (6, -10),
]
RIGHT_180 = [(x, -y) for x, y in LEFT_180]
STRAIGHT_LEFT = [
    (0, 0),
    (0, 2),
    (0, 4),
    (-0.5, 6),
    (-1.5, 8),
    (-2, 10),
    (-2.5, 12),
    (-3, 14),
    (-4, 16),
    (-5, 18),
    (-5.5, 20),
]
RIGHT_TURN = [
    (0, 0),
    (0, 2),
    (0, 4),
    (0.5, 6),
    (2, 8),
    (4, 10),
    (6, 12),
    (8, 14),
    (10, 16),
    (12, 18),
    (14, 20),
]
CLASSIFY_CASES = [
    ("STATIONARY", TrajectoryType.STATIONARY, [(0, 0), (0, 0.1), (0, 0.2), (0, 0.3), (0, 0.4)]),
    ("STRAIGHT", TrajectoryType.STRAIGHT, [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4)]),
    ("STRAIGHT_across_pi", TrajectoryType.STRAIGHT, [(0, 0), (-1, 0.05), (-2, 0), (-3, -0.5), (-4, -0.5)]),
    ("STRAIGHT_LEFT", TrajectoryType.STRAIGHT_LEFT, STRAIGHT_LEFT),
    ("STRAIGHT_RIGHT", TrajectoryType.STRAIGHT_RIGHT, _negate_x(STRAIGHT_LEFT)),
    ("RIGHT_TURN", TrajectoryType.RIGHT_TURN, RIGHT_TURN),
    ("LEFT_TURN", TrajectoryType.LEFT_TURN, _negate_x(RIGHT_TURN)),
    (
        "LEFT_U_TURN",
        TrajectoryType.LEFT_U_TURN,
        [
            (0, 0),
            (-2, 2),
            (-2, 4),
            (-4, 4),
            (-6, 2),
            (-7, 0),
            (-8, -2),
            (-9, -4),
            (-10, -6),
            (-12, -8),
            (-14, -10),
        ],
    ),
    ("LEFT_U_TURN_180", TrajectoryType.LEFT_U_TURN, LEFT_180),
    ("LEFT_U_TURN_gt180", TrajectoryType.LEFT_U_TURN, LEFT_180[:-2] + [(4, -9), (6, -8)]),
    ("LEFT_U_TURN_lt180", TrajectoryType.LEFT_U_TURN, LEFT_180[:-2] + [(4, -10), (6, -11)]),
    ("RIGHT_U_TURN_180", TrajectoryType.RIGHT_U_TURN, RIGHT_180),
    ("RIGHT_U_TURN_gt180", TrajectoryType.RIGHT_U_TURN, RIGHT_180[:-2] + [(4, 9), (6, 8)]),
    ("RIGHT_U_TURN_lt180", TrajectoryType.RIGHT_U_TURN, RIGHT_180[:-2] + [(4, 11), (6, 12)]),
    (
        "RIGHT_U_TURN",
        TrajectoryType.RIGHT_U_TURN,
        [(0, 0), (2, 2), (2, 4), (4, 4), (6, 2), (7, 0), (8, -2), (9, -4), (10, -6), (12, -8), (14, -10)],
    ),
]
ROTATIONS = [0.0, 0.52, -1.0] + [k * math.pi / 32 for k in range(-32, 33)]


@pytest.mark.parametrize(("name", "expected", "points"), CLASSIFY_CASES, ids=[c[0] for c in CLASSIFY_CASES])
def test_classify_track(name, expected, points):
    pts = np.asarray(points, dtype=np.float64)
    tracks = []
    for angle in ROTATIONS:
        rot = np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
        states, valid = _track_from_points((pts - pts[0]) @ rot.T + pts[0])
        assert classify_track(states, valid, 1) == expected, f"rotation {angle}"
        tracks.append(states)
    got = classify_tracks(np.stack(tracks), np.ones((len(tracks), len(pts)), bool), current_index=1)
    assert (got == expected).all()


def test_classify_track_undefined():
    states, valid = _track_from_points([(0, 0), (0, 1), (0, 2)])
    valid[1] = False
    assert classify_track(states, valid, 1) == -1  # no valid start state
    valid[1], valid[2] = True, False
    assert classify_track(states, valid, 1) == -1  # no valid state after the start


def test_classify_track_2021_rules_differ():
    # 4 m of displacement at walking speed: STATIONARY under the 2021 rules (5 m), STRAIGHT now (3 m).
    states, valid = _track_from_points([(0, 0), (0, 0.1), (0, 4.1)])
    states[:, 5:7] = [0.0, 0.5]
    assert classify_track(states, valid, 1, "current") == TrajectoryType.STRAIGHT
    assert classify_track(states, valid, 1, "2021") == TrajectoryType.STATIONARY


def test_prediction_to_track_step():
    cfg = MotionMetricsConfig(track_history_samples=5)
    assert cfg.track_index(1) == 15
    assert cfg.current_index == 5


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        (0.0, 0.0, 0.0),
        (0.0, math.pi, math.pi / 2),
        (math.pi / 2, math.pi, 3 * math.pi / 4),
        (-math.pi + 0.05, math.pi - 0.05, math.pi),
    ],
    ids=["zero", "zero_pi", "half_pi_pi", "across_pi"],
)
def test_average_angle(a, b, expected):
    got = reference.average_angle(a, b)
    assert math.cos(got - expected) == pytest.approx(1.0, abs=1e-10)
    assert abs(math.remainder(got - expected, 2 * math.pi)) < 1e-5


@pytest.mark.parametrize(
    ("use_current", "area"), [(False, 12.0), (True, 8.0)], ids=["step_box", "current_box"]
)
def test_prediction_to_polygon(use_current, area):
    cfg = MotionMetricsConfig(
        track_steps_per_second=1,
        prediction_steps_per_second=1,
        track_history_samples=1,
        track_future_samples=1,
        step_configurations=(StepConfig(0, 1.0, 2.0),),
    )
    states = np.zeros((3, 7))
    states[:, 2] = [2, 4, 6]
    states[:, 3] = 2
    traj = np.array([[1, 0], [2, 0], [3, 0]], dtype=float)
    poly = reference.prediction_to_polygon(cfg, traj, 0, states, use_current_box_dimensions=use_current)
    assert reference.polygon_area(poly) == pytest.approx(area)
    # The kernel's clipper sees the same area when it intersects the box with itself.
    buf1, buf2 = np.empty((9, 2)), np.empty((9, 2))
    assert _kernels.convex_intersection_area(poly, 4, poly, 4, buf1, buf2) == pytest.approx(area)


def test_touching_boxes_do_not_overlap():
    ca, cb, b1, b2 = (np.empty((4, 2)), np.empty((4, 2)), np.empty((9, 2)), np.empty((9, 2)))
    assert not _kernels.boxes_overlap(0, 0, 0, 2, 2, 2, 0, 0, 2, 2, ca, cb, b1, b2)
    assert _kernels.boxes_overlap(0, 0, 0, 2, 2, 1.999, 0, 0, 2, 2, ca, cb, b1, b2)
    a = reference.box_polygon(0, 0, 0, 2, 2)
    assert reference.intersection_area(a, reference.box_polygon(2, 0, 0, 2, 2)) == 0.0
