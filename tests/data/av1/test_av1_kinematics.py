"""Derived AV1 velocity and heading: hand cases, a plain-loop oracle on random tracks, and causality."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kemp_data.av1.kinematics import derive_velocity_heading

CUR = 19


def oracle(xy: np.ndarray, valid: np.ndarray, ts: np.ndarray, cur: int, min_speed: float, w: int):
    """The rules of kemp_data/av1/kinematics.py written as plain loops, one track and step at a time."""
    a, t = valid.shape
    vel = np.zeros((a, t, 2))
    head = np.zeros((a, t))
    for i in range(a):
        for s in range(t):
            if not valid[i, s]:
                continue
            start = s
            while start > 0 and valid[i, start - 1]:
                start -= 1
            end = s
            while end < t - 1 and valid[i, end + 1]:
                end += 1
            k = min(w, s - start)
            if k > 0:
                lo, hi = s - k, s
            else:
                block_end = cur if s <= cur else t - 1
                hi = s + max(0, min(w, min(end, block_end) - s))
                lo = s
            if hi > lo:
                vel[i, s] = (xy[i, hi] - xy[i, lo]) / (ts[hi] - ts[lo])
        moving = [valid[i, s] and math.hypot(*vel[i, s]) >= min_speed for s in range(t)]
        for s in range(t):
            if not valid[i, s]:
                continue
            before = [q for q in range(s + 1) if moving[q]]
            if before:
                q = before[-1]
            else:
                b0, b1 = (0, cur + 1) if s <= cur else (cur + 1, t)
                after = [q for q in range(s, b1) if moving[q]]
                if not after:
                    continue
                q = after[0]
            head[i, s] = math.atan2(vel[i, q, 1], vel[i, q, 0])
    return vel, head


def test_straight_line_at_constant_speed() -> None:
    ts = 100.0 + np.cumsum(np.r_[0.0, np.full(49, 0.1)])
    xy = np.stack([3.0 * (ts - ts[0]), 4.0 * (ts - ts[0])], axis=1)[None]  # 5 m/s along (0.6, 0.8)
    vel, head = derive_velocity_heading(xy, np.ones((1, 50), bool), ts, CUR)
    np.testing.assert_allclose(vel[0], np.tile([3.0, 4.0], (50, 1)), rtol=1e-5)
    np.testing.assert_allclose(head[0], math.atan2(4, 3), rtol=1e-6)


def test_jittered_timestamps_give_the_true_speed() -> None:
    rng = np.random.default_rng(1)
    ts = 315969652.0 + np.cumsum(np.r_[0.0, rng.uniform(0.085, 0.13, 49)])
    xy = np.stack([7.0 * (ts - ts[0]), np.zeros(50)], axis=1)[None]
    vel, _ = derive_velocity_heading(xy, np.ones((1, 50), bool), ts, CUR)
    np.testing.assert_allclose(vel[0, :, 0], 7.0, rtol=1e-5)  # a nominal 0.1 s would be off by up to 30 %


def test_stationary_track_has_zero_velocity_and_holds_its_heading() -> None:
    ts = np.arange(50) * 0.1
    x = np.r_[np.arange(10) * 0.5, np.full(40, 4.5)]  # drives east at 5 m/s, then stops
    xy = np.stack([x, np.zeros(50)], axis=1)[None]
    vel, head = derive_velocity_heading(xy, np.ones((1, 50), bool), ts, CUR)
    assert np.all(vel[0, 15:] == 0)
    np.testing.assert_allclose(head[0], 0.0, atol=1e-7)
    xy2 = np.stack([np.zeros(50), -x], axis=1)[None]  # south instead
    _, head2 = derive_velocity_heading(xy2, np.ones((1, 50), bool), ts, CUR)
    np.testing.assert_allclose(head2[0], -math.pi / 2, atol=1e-6)


def test_never_moving_track_has_heading_zero_and_invalid_steps_are_zero() -> None:
    ts = np.arange(50) * 0.1
    xy = np.full((1, 50, 2), 5.0)
    valid = np.zeros((1, 50), bool)
    valid[0, 3:30] = True
    vel, head = derive_velocity_heading(xy, valid, ts, CUR)
    assert np.all(vel == 0) and np.all(head == 0)


def test_a_track_first_seen_now_gets_no_velocity_from_the_future() -> None:
    ts = np.arange(50) * 0.1
    xy = np.stack([np.arange(50) * 1.0, np.zeros(50)], axis=1)[None]
    valid = np.zeros((1, 50), bool)
    valid[0, CUR:] = True
    vel, head = derive_velocity_heading(xy, valid, ts, CUR)
    assert np.all(vel[0, CUR] == 0) and head[0, CUR] == 0  # would need step 20 (the future)
    np.testing.assert_allclose(vel[0, CUR + 1:, 0], 10.0, rtol=1e-5)  # future steps look back across "now"


def test_first_step_of_a_run_uses_the_forward_difference_within_the_history() -> None:
    ts = np.arange(50) * 0.1
    xy = np.stack([np.arange(50) * 0.2, np.arange(50) * 0.2], axis=1)[None]
    valid = np.ones((1, 50), bool)
    vel, head = derive_velocity_heading(xy, valid, ts, CUR)
    np.testing.assert_allclose(vel[0, 0], [2.0, 2.0], rtol=1e-5)
    np.testing.assert_allclose(head[0, 0], math.pi / 4, rtol=1e-6)


@st.composite
def tracks(draw):
    a = draw(st.integers(1, 4))
    t = draw(st.sampled_from([20, 50]))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    ts = 1e3 + np.cumsum(np.r_[0.0, rng.uniform(0.08, 0.13, t - 1)])
    xy = np.cumsum(rng.normal(0, draw(st.sampled_from([0.02, 0.3, 1.5])), (a, t, 2)), axis=1)
    valid = rng.random((a, t)) < draw(st.sampled_from([0.5, 0.9, 1.0]))
    xy[~valid] = 0.0
    return xy, valid, ts, draw(st.sampled_from([0.5, 1.0, 3.0])), draw(st.integers(1, 5))


@settings(max_examples=150, deadline=None)
@given(tracks())
def test_matches_the_plain_loop_oracle(case) -> None:
    xy, valid, ts, min_speed, w = case
    vel, head = derive_velocity_heading(xy, valid, ts, CUR, min_speed, w)
    ovel, ohead = oracle(xy, valid, ts, CUR, min_speed, w)
    np.testing.assert_allclose(vel, ovel, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(head, ohead, atol=1e-5)


@settings(max_examples=60, deadline=None)
@given(tracks(), st.integers(0, 2**31 - 1))
def test_history_never_depends_on_the_future(case, seed: int) -> None:
    xy, valid, ts, min_speed, w = case
    if valid.shape[1] <= CUR + 1:
        return
    rng = np.random.default_rng(seed)
    xy2, valid2 = xy.copy(), valid.copy()
    xy2[:, CUR + 1:] += rng.normal(0, 5, xy2[:, CUR + 1:].shape)
    valid2[:, CUR + 1:] = rng.random(valid2[:, CUR + 1:].shape) < 0.5
    v1, h1 = derive_velocity_heading(xy, valid, ts, CUR, min_speed, w)
    v2, h2 = derive_velocity_heading(xy2, valid2, ts, CUR, min_speed, w)
    np.testing.assert_array_equal(v1[:, : CUR + 1], v2[:, : CUR + 1])
    np.testing.assert_array_equal(h1[:, : CUR + 1], h2[:, : CUR + 1])


def test_window_must_be_positive() -> None:
    with pytest.raises(ValueError, match="window_steps"):
        derive_velocity_heading(np.zeros((1, 20, 2)), np.ones((1, 20), bool), np.arange(20.0), CUR, 1.0, 0)
