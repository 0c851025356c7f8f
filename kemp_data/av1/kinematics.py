"""Velocity and heading for Argoverse 1 tracks, which carry positions only (spec §1.2).

Causal by block, so no model input depends on the ground truth: the history block is steps
0..current, the future block the steps after it.

- velocity at a valid step t: the finite difference (p[t] - p[t-k]) / (τ[t] - τ[t-k]) over the last
  k = min(window_steps, steps since the track's current run of valid steps began) steps. At the first step
  of a run, the forward difference to step t+k (k = min(window_steps, steps left in the run and in the
  block)) instead; 0 for a run of one step. τ are the real (jittered) timestamps, not a nominal 0.1 s.
  Why a window: the real positions jitter by decimetres from frame to frame, so a one-step difference turns
  ~4 % of the headings of moving tracks (> 3 m/s) more than 30° away from their trajectory's direction on
  the 16 real samples; over 4 steps (0.4 s, lag 0.2 s) that is 0.4 %.
- heading at a valid step: the direction of that velocity when the speed is at least `min_speed_mps`
  (below it, tracker noise dominates: parked cars in the real files show 0.1-0.6 m/s); otherwise held
  from the latest earlier step that had one; before a track's first such step, the first such heading
  later in the same block; 0 if the block has none.
- invalid steps get 0 for both.
"""

from __future__ import annotations

import numpy as np

DEFAULT_WINDOW_STEPS = 4
DEFAULT_MIN_SPEED_MPS = 1.0


def _runs(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(A, T) bool → per step, the first and last step of its run of consecutive valid steps."""
    a, t = valid.shape
    steps = np.arange(t)
    prev = np.zeros_like(valid)
    prev[:, 1:] = valid[:, :-1]
    nxt = np.zeros_like(valid)
    nxt[:, :-1] = valid[:, 1:]
    start = np.maximum.accumulate(np.where(valid & ~prev, steps, -1), axis=1)
    end = np.minimum.accumulate(np.where(valid & ~nxt, steps, t)[:, ::-1], axis=1)[:, ::-1]
    return start, end


def derive_velocity_heading(xy: np.ndarray, valid: np.ndarray, timestamps_s: np.ndarray, current_index: int,
                            min_speed_mps: float = DEFAULT_MIN_SPEED_MPS,
                            window_steps: int = DEFAULT_WINDOW_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """xy (A, T, 2) float64 world frame, valid (A, T) bool, timestamps_s (T,) strictly increasing.

    Returns velocity (A, T, 2) float32 in m/s and heading (A, T) float32 in rad, world frame.
    """
    if window_steps < 1:
        raise ValueError("window_steps must be >= 1")
    a, t = valid.shape
    steps = np.broadcast_to(np.arange(t), (a, t))
    rows = np.broadcast_to(np.arange(a)[:, None], (a, t))
    start, end = _runs(valid)
    block_end = np.where(steps <= current_index, min(current_index, t - 1), t - 1)
    k_back = np.minimum(window_steps, steps - start)
    k_fwd = np.minimum(window_steps, np.minimum(end, block_end) - steps)
    lo = np.where(k_back > 0, steps - k_back, steps)
    hi = np.where(k_back > 0, steps, steps + np.maximum(k_fwd, 0))
    use = valid & (hi > lo)
    vel = np.zeros((a, t, 2))
    r, l_, h = rows[use], lo[use], hi[use]
    vel[use] = (xy[r, h] - xy[r, l_]) / (timestamps_s[h] - timestamps_s[l_])[:, None]

    speed = np.hypot(vel[..., 0], vel[..., 1])
    moving = valid & (speed >= min_speed_mps)
    raw = np.arctan2(vel[..., 1], vel[..., 0])
    # latest moving step at or before each step (over the whole track: carrying the past forward is causal)
    last = np.maximum.accumulate(np.where(moving, steps, -1), axis=1)
    heading = np.zeros((a, t))
    has_last = last >= 0
    heading[has_last] = raw[rows[has_last], last[has_last]]
    # before the first moving step: the first moving step later in the same block
    for b0, b1 in ((0, min(current_index + 1, t)), (min(current_index + 1, t), t)):
        if b1 <= b0:
            continue
        blk = np.where(moving[:, b0:b1], steps[:, b0:b1], t)
        nxt = np.minimum.accumulate(blk[:, ::-1], axis=1)[:, ::-1]
        need = ~has_last[:, b0:b1] & (nxt < t)
        heading[:, b0:b1][need] = raw[rows[:, b0:b1][need], nxt[need]]
    heading[~valid] = 0.0
    return vel.astype(np.float32), heading.astype(np.float32)
