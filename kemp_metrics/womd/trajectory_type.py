"""`ClassifyTrack` (WOMD spec §5.1): the trajectory-type bucket of a GT track, for mAP.

``classify_track`` is the plain-Python oracle, written to follow the official code line by line
(including its float32 intermediates); ``classify_tracks`` is the numba kernel over pooled tracks.
"""

from __future__ import annotations

import math
from enum import IntEnum
from functools import partial

import numpy as np

from kemp_data.jit import run_split
from kemp_metrics.errors import GroundTruthError
from kemp_metrics.womd import _kernels
from kemp_metrics.womd.config import TrajectoryRules

__all__ = [
    "TRAJECTORY_PRIORITY",
    "UNDEFINED",
    "TrajectoryType",
    "classify_track",
    "classify_track_rows",
    "classify_tracks",
    "merge_right_u_turn",
    "normalize_angle",
]


class TrajectoryType(IntEnum):
    """Bucket enum; the value is the index into the bucket array (spec §5.1)."""

    STATIONARY = 0
    STRAIGHT = 1
    STRAIGHT_LEFT = 2
    STRAIGHT_RIGHT = 3
    LEFT_U_TURN = 4
    LEFT_TURN = 5
    RIGHT_U_TURN = 6
    RIGHT_TURN = 7


UNDEFINED = -1
"""Code for "ClassifyTrack returned nullopt" (no valid start state, or no valid later state)."""

# Priority of each TrajectoryType (indexed by its value) for joint predictions (spec §5.1).
TRAJECTORY_PRIORITY = np.array([0, 1, 3, 2, 6, 5, 7, 4], dtype=np.int8)

_F32 = np.float32


def normalize_angle(angle_rad: float) -> float:
    """Wrap an angle to [-π, π)."""
    wrapped = math.fmod(angle_rad + math.pi, 2.0 * math.pi)
    if wrapped < 0.0:
        wrapped += 2.0 * math.pi
    return wrapped - math.pi


def classify_track(
    states: np.ndarray, valid: np.ndarray, current_index: int, rules: TrajectoryRules = "current"
) -> int:
    """Classify one GT track; returns a `TrajectoryType` value or `UNDEFINED`.

    states: (T, 7) [x, y, length, width, heading, vx, vy] in the world frame; valid: (T,) bool.
    """
    last = UNDEFINED
    for i in range(len(valid) - 1, current_index, -1):
        if valid[i]:
            last = i
            break
    if last == UNDEFINED or not valid[current_index]:
        return UNDEFINED
    start, end = states[current_index], states[last]
    # Headings and velocities are proto floats; displacement is computed in double.
    x_delta = float(end[0]) - float(start[0])
    y_delta = float(end[1]) - float(start[1])
    displacement = math.hypot(x_delta, y_delta)
    raw_diff = _F32(_F32(end[4]) - _F32(start[4]))
    heading_diff = _F32(normalize_angle(float(raw_diff))) if rules == "current" else raw_diff
    h0 = float(_F32(start[4]))
    lon = x_delta * math.cos(-h0) - y_delta * math.sin(-h0)
    lat = x_delta * math.sin(-h0) + y_delta * math.cos(-h0)
    start_speed = _F32(math.hypot(float(_F32(start[5])), float(_F32(start[6]))))
    end_speed = _F32(math.hypot(float(_F32(end[5])), float(_F32(end[6]))))
    max_speed = max(start_speed, end_speed)
    dx, dy = _F32(lon), _F32(lat)
    straight_heading = _F32(math.pi / 6.0)
    if rules == "current":
        stationary_m, straight_lat_m, u_turn_lon_m = 3.0, 2.5, 0.0
    else:
        stationary_m, straight_lat_m, u_turn_lon_m = 5.0, 5.0, -5.0
    if max_speed < _F32(2.0) and displacement < stationary_m:
        return TrajectoryType.STATIONARY
    if abs(heading_diff) < straight_heading:
        if abs(lat) < straight_lat_m:
            return TrajectoryType.STRAIGHT
        return TrajectoryType.STRAIGHT_RIGHT if dy < 0 else TrajectoryType.STRAIGHT_LEFT
    right = dy < 0 if rules == "current" else (heading_diff < -straight_heading and dy < 0)
    if right:
        return TrajectoryType.RIGHT_U_TURN if dx < u_turn_lon_m else TrajectoryType.RIGHT_TURN
    if dx < u_turn_lon_m:
        return TrajectoryType.LEFT_U_TURN
    return TrajectoryType.LEFT_TURN


def merge_right_u_turn(trajectory_type: int) -> int:
    """RIGHT_U_TURN is merged into RIGHT_TURN before bucketing (spec §5.1)."""
    return TrajectoryType.RIGHT_TURN if trajectory_type == TrajectoryType.RIGHT_U_TURN else trajectory_type


def classify_tracks(
    states: np.ndarray, valid: np.ndarray, current_index: int = 10, rules: TrajectoryRules = "current"
) -> np.ndarray:
    """Classify many GT tracks with the numba kernel.

    states: (T, S, 7) float32/float64; valid: (T, S) bool. Returns (T,) int8 of `TrajectoryType`
    values, `UNDEFINED` (-1) where undefined. RIGHT_U_TURN is *not* merged here.
    """
    states = np.asarray(states)
    valid = np.asarray(valid)
    if states.ndim != 3 or states.shape[2] != 7 or states.dtype not in (np.float32, np.float64):
        raise GroundTruthError(f"states must be (T, S, 7) float32/float64, got {states.shape} {states.dtype}")
    if valid.shape != states.shape[:2] or valid.dtype != np.bool_:
        raise GroundTruthError(f"valid must be (T, S) bool matching states, got {valid.shape} {valid.dtype}")
    if not 0 <= current_index < states.shape[1]:
        raise GroundTruthError(f"current_index {current_index} out of range for {states.shape[1]} steps")
    if rules not in ("current", "2021"):
        raise GroundTruthError(f"rules must be 'current' or '2021', got {rules!r}")
    rows = np.arange(states.shape[0], dtype=np.int64)
    return classify_track_rows(np.ascontiguousarray(states), np.ascontiguousarray(valid), rows, current_index,
                               rules == "current")


def classify_track_rows(states: np.ndarray, valid: np.ndarray, rows: np.ndarray, current_index: int,
                        current_rules: bool) -> np.ndarray:
    """The trajectory type of each track ``rows[i]`` of the C-contiguous `states` (T, S, 7) and `valid`
    (T, S), as (len(rows),) int8, the rows split over the cores (`kemp_data.jit.run_split`); no checks."""
    out = np.empty(rows.shape[0], dtype=np.int8)
    run_split(partial(_kernels.classify_rows, states, valid, rows, current_index, current_rules, out), rows.shape[0],
              grain=1024)
    return out
