"""The WOMD metrics' inputs and results: pooled arrays in, per-object values and breakdowns out (spec §2, §7).

Input form
----------
All scenarios are pooled into flat arrays, so a result never depends on how scenarios are batched
(spec §7, issue #545): mAP samples are pooled globally, and scenarios are never merged by accident
(the official op merges rows that share a scenario id, and defaults ids to 0..B-1 per call).

``GroundTruth`` holds every track of every scenario, concatenated; scenario ``i`` owns track rows
``scenario_offsets[i]:scenario_offsets[i + 1]``. ``Predictions`` holds one *unit* per
MultimodalPrediction: one object (marginal, N = 1) or one interacting pair (joint, N = 2), each with
K joint trajectories in list order. A unit points at its agents' GT rows with ``track_index``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from kemp_metrics.errors import GroundTruthError, PredictionError
from kemp_metrics.womd.config import MotionMetricsConfig

__all__ = [
    "BREAKDOWN_TYPES",
    "METRIC_NAMES",
    "OBJECT_TYPE_NAMES",
    "OBJECT_TYPE_PRIORITY",
    "BreakdownMetrics",
    "GroundTruth",
    "MotionMetricsResult",
    "PerObjectMetrics",
    "Predictions",
    "ScenarioInput",
    "pool_scenarios",
]

OBJECT_TYPE_NAMES = {0: "UNSET", 1: "VEHICLE", 2: "PEDESTRIAN", 3: "CYCLIST", 4: "OTHER"}
BREAKDOWN_TYPES = (1, 2, 3)
# "Least common type" priority of a joint prediction: UNSET < OTHER < VEHICLE < PEDESTRIAN < CYCLIST.
OBJECT_TYPE_PRIORITY = np.array([0, 2, 3, 4, 1], dtype=np.int64)
METRIC_NAMES = ("min_ade", "min_fde", "miss_rate", "overlap_rate", "map", "soft_map")


def _as_float_array(name: str, value, error: type[ValueError]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype not in (np.float32, np.float64):
        if arr.dtype.kind in "iub":
            arr = arr.astype(np.float64)
        else:
            raise error(f"{name} must be float32/float64, got {arr.dtype}")
    return np.ascontiguousarray(arr)


def _as_int_array(name: str, value, error: type[ValueError]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iu":
        raise error(f"{name} must be an integer array, got {arr.dtype}")
    return np.ascontiguousarray(arr, dtype=np.int64)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Pooled GT tracks of many scenarios (world frame, metres, radians, m/s).

    states: (T, S, 7) float32/float64, [x, y, length, width, heading, vx, vy] (the official op's
        7 features); S = config.num_track_steps (91). Must be finite everywhere: fill invalid steps with 0.
    valid: (T, S) bool.
    object_id: (T,) int, `Track.id`, unique within a scenario.
    object_type: (T,) int, 0 UNSET, 1 VEHICLE, 2 PEDESTRIAN, 3 CYCLIST, 4 OTHER.
    scenario_offsets: (num_scenarios + 1,) int, 0 = first <= ... <= last = T.
    scenario_id: optional names, one per scenario (for messages and per-object tables).
    """

    states: np.ndarray
    valid: np.ndarray
    object_id: np.ndarray
    object_type: np.ndarray
    scenario_offsets: np.ndarray
    scenario_id: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        err = GroundTruthError
        states = _as_float_array("states", self.states, err)
        if states.ndim != 3 or states.shape[2] != 7:
            raise err(f"states must have shape (T, S, 7), got {states.shape}")
        if not np.isfinite(states).all():
            bad = int(np.argwhere(~np.isfinite(states))[0, 0])
            raise err(f"states contain NaN/inf (track row {bad}); fill invalid steps with finite values")
        valid = np.ascontiguousarray(np.asarray(self.valid))
        if valid.dtype != np.bool_ or valid.shape != states.shape[:2]:
            raise err(f"valid must be bool with shape {states.shape[:2]}, got {valid.dtype} {valid.shape}")
        n = states.shape[0]
        object_id = _as_int_array("object_id", self.object_id, err)
        object_type = _as_int_array("object_type", self.object_type, err)
        for name, arr in (("object_id", object_id), ("object_type", object_type)):
            if arr.shape != (n,):
                raise err(f"{name} must have shape ({n},), got {arr.shape}")
        if n and (object_type.min() < 0 or object_type.max() > 4):
            raise err(f"object_type must be in 0..4, got values {np.unique(object_type).tolist()}")
        offsets = _as_int_array("scenario_offsets", self.scenario_offsets, err)
        if offsets.ndim != 1 or offsets.size < 1 or offsets[0] != 0 or offsets[-1] != n:
            raise err(f"scenario_offsets must start at 0 and end at {n}")
        if np.any(np.diff(offsets) < 0):
            raise err("scenario_offsets must be non-decreasing")
        ids = self.scenario_id
        if ids is not None:
            ids = tuple(str(s) for s in ids)
            if len(ids) != offsets.size - 1:
                raise err(f"scenario_id has {len(ids)} names for {offsets.size - 1} scenarios")
        # Duplicate ids within a scenario would make the official lookup by id ambiguous.
        if n:
            scen = np.repeat(np.arange(offsets.size - 1), np.diff(offsets))
            order = np.lexsort((object_id, scen))
            dup = (np.diff(scen[order]) == 0) & (np.diff(object_id[order]) == 0)
            if dup.any():
                i = int(order[np.argmax(dup)])
                s = int(scen[i])
                name = ids[s] if ids is not None else str(s)
                raise err(f"duplicate object id {int(object_id[i])} in scenario {name}")
        for key, val in (
            ("states", states),
            ("valid", valid),
            ("object_id", object_id),
            ("object_type", object_type),
            ("scenario_offsets", offsets),
            ("scenario_id", ids),
        ):
            object.__setattr__(self, key, val)

    @property
    def num_tracks(self) -> int:
        return int(self.states.shape[0])

    @property
    def num_scenarios(self) -> int:
        return int(self.scenario_offsets.size - 1)

    def scenario_of_row(self, rows: np.ndarray) -> np.ndarray:
        """Scenario index of each pooled track row."""
        return np.searchsorted(self.scenario_offsets, rows, side="right") - 1


@dataclass(frozen=True, eq=False)
class Predictions:
    """Pooled predictions, one row per unit (MultimodalPrediction).

    trajectories: (U, K, N, P, 2) float, world-frame (x, y) at 2 Hz for track steps 15, 20, …, 90
        (P = 16); K joint trajectories in list order, N agents each (1 marginal, 2 joint).
    scores: (U, K) float >= 0, the confidence of each joint trajectory (raw; compared across scenes).
    track_index: (U, N) int, pooled GT row of each agent (the same agents for every joint trajectory).
    num_modes: (U,) int in 1..K, how many of the K slots hold a trajectory (the rest is padding
        and is ignored); defaults to K for every unit.
    """

    trajectories: np.ndarray
    scores: np.ndarray
    track_index: np.ndarray
    num_modes: np.ndarray | None = None

    def __post_init__(self) -> None:
        err = PredictionError
        traj = _as_float_array("trajectories", self.trajectories, err)
        if traj.ndim != 5 or traj.shape[4] != 2:
            raise err(f"trajectories must have shape (U, K, N, P, 2), got {traj.shape}")
        u, k, n = traj.shape[:3]
        if k < 1 or n < 1:
            raise err(f"trajectories need K >= 1 and N >= 1, got K={k}, N={n}")
        scores = np.asarray(self.scores)
        if scores.dtype.kind not in "fiu" or scores.shape != (u, k):
            raise err(f"scores must be numeric with shape ({u}, {k}), got {scores.dtype} {scores.shape}")
        # Confidences are proto floats (spec §11).
        scores = np.ascontiguousarray(scores, dtype=np.float32)
        track_index = _as_int_array("track_index", self.track_index, err)
        if track_index.shape != (u, n):
            raise err(f"track_index must have shape ({u}, {n}), got {track_index.shape}")
        if self.num_modes is None:
            num_modes = np.full(u, k, dtype=np.int64)
        else:
            num_modes = _as_int_array("num_modes", self.num_modes, err)
            if num_modes.shape != (u,):
                raise err(f"num_modes must have shape ({u},), got {num_modes.shape}")
        if u:
            if num_modes.min() < 1 or num_modes.max() > k:
                bad = int(np.argmax((num_modes < 1) | (num_modes > k)))
                raise err(f"unit {bad}: num_modes {int(num_modes[bad])} must be in 1..{k}")
            used = np.arange(k)[None, :] < num_modes[:, None]  # (U, K)
            finite = np.isfinite(traj).all(axis=(2, 3, 4))
            if not finite[used].all():
                bad = int(np.argwhere(used & ~finite)[0, 0])
                raise err(f"unit {bad}: trajectories contain NaN/inf")
            ok = np.isfinite(scores) & (scores >= 0)
            if not ok[used].all():
                unit, mode = (int(x) for x in np.argwhere(used & ~ok)[0])
                raise err(f"unit {unit} mode {mode}: score {float(scores[unit, mode])} must be finite and >= 0")
            if n > 1:
                srt = np.sort(track_index, axis=1)
                if (np.diff(srt, axis=1) == 0).any():
                    bad = int(np.argmax((np.diff(srt, axis=1) == 0).any(axis=1)))
                    raise err(f"unit {bad}: the same track appears twice in one joint prediction")
        for key, val in (
            ("trajectories", traj),
            ("scores", scores),
            ("track_index", track_index),
            ("num_modes", num_modes),
        ):
            object.__setattr__(self, key, val)

    @property
    def num_units(self) -> int:
        return int(self.trajectories.shape[0])

    @property
    def num_agents(self) -> int:
        return int(self.trajectories.shape[2])


@dataclass(frozen=True, eq=False)
class ScenarioInput:
    """One scenario before pooling; ``track_index`` is local to this scenario's tracks.

    states (A, S, 7), valid (A, S), object_id (A,), object_type (A,); trajectories (M, K, N, P, 2),
    scores (M, K), track_index (M, N), optional num_modes (M,).
    """

    scenario_id: str
    states: np.ndarray
    valid: np.ndarray
    object_id: np.ndarray
    object_type: np.ndarray
    trajectories: np.ndarray
    scores: np.ndarray
    track_index: np.ndarray
    num_modes: np.ndarray | None = None


def pool_scenarios(scenarios: Sequence[ScenarioInput]) -> tuple[GroundTruth, Predictions]:
    """Concatenate per-scenario arrays into the pooled `GroundTruth` and `Predictions`."""
    if not scenarios:
        raise PredictionError("pool_scenarios needs at least one scenario")
    counts = [np.asarray(s.object_id).shape[0] for s in scenarios]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    gt = GroundTruth(
        states=np.concatenate([np.asarray(s.states) for s in scenarios]),
        valid=np.concatenate([np.asarray(s.valid) for s in scenarios]),
        object_id=np.concatenate([np.asarray(s.object_id) for s in scenarios]),
        object_type=np.concatenate([np.asarray(s.object_type) for s in scenarios]),
        scenario_offsets=offsets,
        scenario_id=tuple(s.scenario_id for s in scenarios),
    )
    shapes = {np.asarray(s.trajectories).shape[1:] for s in scenarios if np.asarray(s.trajectories).size}
    if len(shapes) > 1:
        raise PredictionError(f"scenarios disagree on the (K, N, P, 2) prediction shape: {sorted(shapes)}")
    track_index = []
    for s, off, count in zip(scenarios, offsets[:-1], counts, strict=True):
        ti = np.asarray(s.track_index, dtype=np.int64)
        if ti.size and (ti.min() < 0 or ti.max() >= count):
            raise PredictionError(f"scenario {s.scenario_id}: track_index out of range 0..{count - 1}")
        track_index.append(ti + off)
    num_modes = [
        np.full(np.asarray(s.scores).shape[0], np.asarray(s.scores).shape[1])
        if s.num_modes is None
        else np.asarray(s.num_modes)
        for s in scenarios
    ]
    preds = Predictions(
        trajectories=np.concatenate([np.asarray(s.trajectories) for s in scenarios]),
        scores=np.concatenate([np.asarray(s.scores) for s in scenarios]),
        track_index=np.concatenate(track_index),
        num_modes=np.concatenate(num_modes),
    )
    return gt, preds


@dataclass(frozen=True)
class BreakdownMetrics:
    """Metrics of one (object type, measurement step) breakdown, as the official bundle (spec §7)."""

    object_type: str
    measurement_step: int
    horizon_s: float
    min_ade: float
    min_fde: float
    miss_rate: float
    overlap_rate: float
    map: float
    soft_map: float
    num_objects: int

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class PerObjectMetrics:
    """Per-unit values (one row per MultimodalPrediction, i.e. per object or per pair).

    M = number of step configurations, in config order. Undefined values are NaN (floats) or -1 (ints).
    """

    scenario_index: np.ndarray  # (U,) int64
    object_id: np.ndarray  # (U, N) int64
    object_type: np.ndarray  # (U,) int8, the unit's "least common" type
    trajectory_type: np.ndarray  # (U,) int8, bucket after the RIGHT_U_TURN merge, -1 undefined
    min_ade: np.ndarray  # (U, M) float64
    min_fde: np.ndarray  # (U, M) float64
    ade_mode: np.ndarray  # (U, M) int8, list index achieving min_ade
    fde_mode: np.ndarray  # (U, M) int8
    miss: np.ndarray  # (U, M) float64: 1.0 miss, 0.0 hit, NaN undefined (GT invalid at the step)
    matched_mode: np.ndarray  # (U, M) int8, first matching list index, -1 if none
    overlap: np.ndarray  # (U, M) bool
    overlap_mode: np.ndarray  # (U,) int8, the joint prediction checked for overlap
    measurement_steps: tuple[int, ...] = field(default=())

    def to_columns(self, scenario_id: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Flat columns for a per-agent table (e.g. ``pyarrow.table(result.per_object.to_columns())``)."""
        cols: dict[str, np.ndarray] = {"scenario_index": self.scenario_index}
        if scenario_id is not None:
            cols["scenario_id"] = np.asarray(scenario_id, dtype=object)[self.scenario_index]
        for a in range(self.object_id.shape[1]):
            cols[f"object_id_{a}"] = self.object_id[:, a]
        cols["object_type"] = self.object_type
        cols["trajectory_type"] = self.trajectory_type
        cols["overlap_mode"] = self.overlap_mode
        for j, m in enumerate(self.measurement_steps):
            for name in ("min_ade", "min_fde", "ade_mode", "fde_mode", "miss", "matched_mode", "overlap"):
                cols[f"{name}_{m}"] = getattr(self, name)[:, j]
        return cols


@dataclass(frozen=True, eq=False)
class MotionMetricsResult:
    """Breakdowns (only those with objects), the leaderboard summary and the per-object values."""

    breakdowns: tuple[BreakdownMetrics, ...]
    summary: dict
    per_object: PerObjectMetrics
    config: MotionMetricsConfig

    def to_dict(self) -> dict:
        return {
            "dataset": "womd",
            "metrics": [b.to_dict() for b in self.breakdowns],
            "summary": dict(self.summary),
        }

    def breakdown(self, object_type: str, measurement_step: int) -> BreakdownMetrics | None:
        for b in self.breakdowns:
            if b.object_type == object_type and b.measurement_step == measurement_step:
                return b
        return None

    def official_vectors(self) -> dict[str, np.ndarray]:
        """The TF op's 5 output vectors (VEHICLE, PEDESTRIAN, CYCLIST × steps; -1 = no data)."""
        keys = {
            "min_ade": "min_ade",
            "min_fde": "min_fde",
            "miss_rate": "miss_rate",
            "overlap_rate": "overlap_rate",
            "mean_average_precision": "map",
        }
        out: dict[str, list[float]] = {k: [] for k in keys}
        for t in BREAKDOWN_TYPES:
            for m in self.config.measurement_steps:
                b = self.breakdown(OBJECT_TYPE_NAMES[t], m)
                for k, attr in keys.items():
                    out[k].append(-1.0 if b is None else getattr(b, attr))
        return {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}
