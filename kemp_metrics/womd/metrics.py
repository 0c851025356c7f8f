"""The WOMD motion metrics over pooled arrays (WOMD spec §2–§8): per-unit evaluation and its aggregation.

The inputs and results, and how scenarios are pooled into them, are the types of `kemp_metrics.womd.types`.
`evaluate_units` runs the numba kernels (`_kernels`) or the plain-numpy oracle (`reference`) per unit;
`aggregate_units` pools every unit at once into the official breakdowns (spec §7).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import partial
from typing import Literal

import numpy as np

from kemp_data.jit import in_cache, run_split
from kemp_metrics.errors import GroundTruthError, PredictionError
from kemp_metrics.womd import _kernels, reference
from kemp_metrics.womd.config import MotionMetricsConfig
from kemp_metrics.womd.trajectory_type import TRAJECTORY_PRIORITY, TrajectoryType, classify_track_rows
from kemp_metrics.womd.types import (
    BREAKDOWN_TYPES,
    METRIC_NAMES,
    OBJECT_TYPE_NAMES,
    OBJECT_TYPE_PRIORITY,
    BreakdownMetrics,
    GroundTruth,
    MotionMetricsResult,
    PerObjectMetrics,
    Predictions,
)

__all__ = [
    "PrecisionRecallCurve",
    "UnitEvaluation",
    "aggregate_units",
    "compute_motion_metrics",
    "compute_per_object",
    "evaluate_units",
    "precision_recall_curves",
]

# Track.ObjectType codes (spec §10) and the breakdown order of the official op (spec §7).
# ------------------------------------------------------------------------------------------------
# Evaluation
# ------------------------------------------------------------------------------------------------
def _check_against_gt(gt: GroundTruth, preds: Predictions, cfg: MotionMetricsConfig) -> np.ndarray:
    """Validate the predictions against the GT (spec §9.3); returns each unit's scenario index."""
    if gt.states.shape[1] != cfg.num_track_steps:
        raise GroundTruthError(f"tracks must have {cfg.num_track_steps} states, got {gt.states.shape[1]}")
    p = preds.trajectories.shape[3]
    if p != cfg.num_prediction_steps:
        raise PredictionError(f"trajectories must have {cfg.num_prediction_steps} points, got {p}")
    rows = preds.track_index
    if rows.size and (rows.min() < 0 or rows.max() >= gt.num_tracks):
        bad = int(np.argmax(((rows < 0) | (rows >= gt.num_tracks)).any(axis=1)))
        raise PredictionError(f"unit {bad}: track_index out of range 0..{gt.num_tracks - 1}")
    scen = gt.scenario_of_row(rows)  # (U, N)
    if (scen != scen[:, :1]).any():
        bad = int(np.argmax((scen != scen[:, :1]).any(axis=1)))
        raise PredictionError(f"unit {bad}: the agents of one joint prediction come from different scenarios")
    # Each track may be predicted by at most one unit (ids of predictions == tracks_to_predict).
    flat = np.sort(rows.ravel())
    dup = np.diff(flat) == 0
    if dup.any():
        row = int(flat[np.argmax(dup)])
        s = int(gt.scenario_of_row(np.array([row]))[0])
        name = gt.scenario_id[s] if gt.scenario_id is not None else str(s)
        raise PredictionError(f"object id {int(gt.object_id[row])} in scenario {name} is predicted twice")
    return scen[:, 0] if rows.size else np.zeros(preds.num_units, dtype=np.int64)


def _unit_object_types(gt: GroundTruth, preds: Predictions) -> np.ndarray:
    """The "least common" object type of each unit (spec §2)."""
    types = gt.object_type[preds.track_index]  # (U, N)
    best = np.argmax(OBJECT_TYPE_PRIORITY[types], axis=1)
    return types[np.arange(types.shape[0]), best].astype(np.int8)


def compute_per_object(
    gt: GroundTruth,
    preds: Predictions,
    config: MotionMetricsConfig | None = None,
    *,
    backend: Literal["numba", "reference"] = "numba",
) -> PerObjectMetrics:
    """Per-unit metrics (ADE/FDE per horizon, miss, matched mode, overlap, trajectory type)."""
    return _compute_per_object(gt, preds, config or MotionMetricsConfig(), backend)[0]


def _compute_per_object(gt, preds, cfg, backend) -> tuple[PerObjectMetrics, dict]:
    scen = _check_against_gt(gt, preds, cfg)
    if backend == "reference":
        out = reference.evaluate_units(gt, preds, cfg)
    elif backend == "numba":
        out = _evaluate_units_numba(gt, preds, cfg)
    else:
        raise ValueError(f"backend must be 'numba' or 'reference', got {backend!r}")
    return PerObjectMetrics(
        scenario_index=scen.astype(np.int64),
        object_id=gt.object_id[preds.track_index],
        object_type=_unit_object_types(gt, preds),
        trajectory_type=out["trajectory_type"],
        min_ade=out["min_ade"],
        min_fde=out["min_fde"],
        ade_mode=out["ade_mode"],
        fde_mode=out["fde_mode"],
        miss=out["miss"],
        matched_mode=out["matched_mode"],
        overlap=out["overlap"],
        overlap_mode=out["overlap_mode"],
        measurement_steps=cfg.measurement_steps,
    ), out


def _config_arrays(cfg: MotionMetricsConfig):
    f32 = np.float32
    msteps = np.array(cfg.measurement_steps, dtype=np.int64)
    # Thresholds and speed bounds are proto floats: round them as the official code sees them.
    lat = np.array([f32(s.lateral_miss_threshold_m) for s in cfg.step_configurations], dtype=np.float64)
    lon = np.array([f32(s.longitudinal_miss_threshold_m) for s in cfg.step_configurations], dtype=np.float64)
    speed = tuple(
        float(f32(v))
        for v in (cfg.speed_lower_bound, cfg.speed_upper_bound, cfg.speed_scale_lower, cfg.speed_scale_upper)
    )
    return msteps, lat, lon, speed


def _evaluate_units_numba(gt: GroundTruth, preds: Predictions, cfg: MotionMetricsConfig) -> dict:
    u, k, n = preds.trajectories.shape[:3]
    msteps, lat, lon, speed = _config_arrays(cfg)
    nm = msteps.size
    rows = preds.track_index
    scen = gt.scenario_of_row(rows[:, 0]) if u else np.zeros(0, dtype=np.int64)
    c0 = gt.scenario_offsets[scen]
    c1 = gt.scenario_offsets[scen + 1]
    out = {
        "min_ade": np.empty((u, nm)),
        "ade_mode": np.empty((u, nm), np.int8),
        "min_fde": np.empty((u, nm)),
        "fde_mode": np.empty((u, nm), np.int8),
        "miss_code": np.empty((u, nm), np.int8),
        "matched_mode": np.empty((u, nm), np.int8),
        "overlap_code": np.empty((u, nm), np.int8),
        "overlap_mode": np.empty(u, np.int8),
        "hard": np.empty((u, nm, k), np.int8),
        "soft": np.empty((u, nm, k), np.int8),
        "ap_defined": np.empty((u, nm), np.bool_),
    }
    tracks = _kernels.TrackArrays(gt.states, gt.valid, gt.object_id)
    units = _kernels.UnitArrays(rows, c0, c1, preds.trajectories, preds.scores, preds.num_modes)
    rules = _kernels.StepRules(msteps, lat, lon, cfg.current_index, cfg.step_ratio, cfg.max_predictions, speed[0],
                               speed[1], speed[2], speed[3], cfg.overlap_heading == "circular")
    values = _kernels.UnitValues(out["min_ade"], out["ade_mode"], out["min_fde"], out["fde_mode"], out["miss_code"],
                                 out["matched_mode"], out["overlap_code"], out["overlap_mode"], out["hard"],
                                 out["soft"], out["ap_defined"])
    run_split(partial(_kernels.evaluate_units, tracks, units, rules, values), u, grain=32)
    agent_types = classify_track_rows(gt.states, gt.valid, rows.ravel(), cfg.current_index,
                                      cfg.trajectory_rules == "current").reshape(u, n)
    out["trajectory_type"] = _unit_buckets(agent_types)
    miss = out.pop("miss_code").astype(np.float64)
    miss[miss < 0] = np.nan
    out["miss"] = miss
    out["overlap"] = out.pop("overlap_code").astype(np.bool_)
    return out


def _unit_buckets(agent_types: np.ndarray) -> np.ndarray:
    """Highest-priority defined agent type, then RIGHT_U_TURN -> RIGHT_TURN (spec §5.1)."""
    pri = np.where(agent_types >= 0, TRAJECTORY_PRIORITY[np.maximum(agent_types, 0)], -1)
    best = agent_types[np.arange(agent_types.shape[0]), np.argmax(pri, axis=1)].astype(np.int8)
    best[best == TrajectoryType.RIGHT_U_TURN] = TrajectoryType.RIGHT_TURN
    return best


def _pooled_map(conf: np.ndarray, codes: np.ndarray, buckets: np.ndarray, defined: np.ndarray) -> float:
    """mAP of one (type, step): mean AP over trajectory buckets that have samples (spec §5.3–5.4).

    conf: (U', K) float32; codes: (U', K) int8 (-1 no sample, 0 FP, 1 TP); buckets: (U',); defined: (U',).
    """
    aps = []
    for b in range(len(TrajectoryType)):
        sel = (buckets == b) & defined
        if not sel.any():
            continue
        c = codes[sel]
        has = c >= 0
        if not has.any():
            continue
        sc = conf[sel][has]
        tp = c[has] == 1
        order = np.lexsort((tp, -sc))  # confidence descending, FPs first on ties (spec §5.3)
        aps.append(_kernels.average_precision_sorted(np.ascontiguousarray(tp[order]), int(sel.sum())))
    return float(np.mean(aps)) if aps else 0.0


def _aggregate(per: PerObjectMetrics, raw: dict, scores: np.ndarray, cfg: MotionMetricsConfig):
    breakdowns = []
    for t in BREAKDOWN_TYPES:
        sel_t = per.object_type == t
        count = int(sel_t.sum())
        if count == 0:
            continue  # the official op reports -1 for a breakdown without objects
        for j, m in enumerate(cfg.measurement_steps):

            def mean_defined(values: np.ndarray) -> float:
                v = values[~np.isnan(values)]
                return float(v.mean()) if v.size else 0.0

            conf = scores[sel_t]
            breakdowns.append(
                BreakdownMetrics(
                    object_type=OBJECT_TYPE_NAMES[t],
                    measurement_step=int(m),
                    horizon_s=cfg.horizon_s(m),
                    min_ade=mean_defined(per.min_ade[sel_t, j]),
                    min_fde=mean_defined(per.min_fde[sel_t, j]),
                    miss_rate=mean_defined(per.miss[sel_t, j]),
                    overlap_rate=float(per.overlap[sel_t, j].mean()),
                    map=_pooled_map(
                        conf, raw["hard"][sel_t, j], per.trajectory_type[sel_t], raw["ap_defined"][sel_t, j]
                    ),
                    soft_map=_pooled_map(
                        conf, raw["soft"][sel_t, j], per.trajectory_type[sel_t], raw["ap_defined"][sel_t, j]
                    ),
                    num_objects=count,
                )
            )
    return tuple(breakdowns)


def summarize(breakdowns: Sequence[BreakdownMetrics]) -> dict:
    """Leaderboard summary: the plain mean of each metric over the breakdowns that exist (spec §7)."""
    summary: dict = {"num_breakdowns": len(breakdowns)}
    for name in METRIC_NAMES:
        vals = [getattr(b, name) for b in breakdowns]
        summary[name] = float(np.mean(vals)) if vals else None
    summary["num_objects"] = (
        int(sum(b.num_objects for b in breakdowns if b.measurement_step == breakdowns[0].measurement_step))
        if breakdowns
        else 0
    )
    return summary


def compute_motion_metrics(
    gt: GroundTruth,
    preds: Predictions,
    config: MotionMetricsConfig | None = None,
    *,
    backend: Literal["numba", "reference"] = "numba",
) -> MotionMetricsResult:
    """All WOMD motion metrics over pooled scenarios (one global computation, spec §7).

    ``backend="reference"`` runs the plain-numpy oracle (slow; for tests).
    """
    cfg = config or MotionMetricsConfig()
    if not isinstance(cfg, MotionMetricsConfig):
        raise TypeError(f"config must be a MotionMetricsConfig, got {type(cfg).__name__}")
    if backend != "reference":
        return aggregate_units(evaluate_units(gt, preds, cfg, backend=backend), cfg)
    per, raw = _compute_per_object(gt, preds, cfg, backend)
    breakdowns = reference.aggregate(per, raw, preds, cfg)
    return MotionMetricsResult(
        breakdowns=breakdowns, summary=summarize(breakdowns), per_object=per, config=cfg
    )


# ------------------------------------------------------------------------------------------------
# Two-stage evaluation: per-unit outputs (chunk by chunk), then one global aggregation
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class UnitEvaluation:
    """Everything the aggregation needs, per unit, before anything is pooled.

    A unit's values depend only on its own scenario, so scenarios may be evaluated in any chunks and the
    parts concatenated; `aggregate_units` then pools the samples of all units at once (spec §7), so the
    result never depends on the chunking. K and M must agree across parts.

    per_object: the per-unit values (`PerObjectMetrics`).
    scores: (U, K) float32, the raw confidences that rank the mAP samples across units (spec §5.3).
    map_codes, soft_map_codes: (U, M, K) int8 per joint trajectory: -1 no sample, 0 FP, 1 TP.
    ap_defined: (U, M) bool, whether the unit counts in its bucket's number of GT trajectories.
    """

    per_object: PerObjectMetrics
    scores: np.ndarray
    map_codes: np.ndarray
    soft_map_codes: np.ndarray
    ap_defined: np.ndarray

    @property
    def num_units(self) -> int:
        return int(self.scores.shape[0])

    def take(self, index: np.ndarray) -> UnitEvaluation:
        """The units at ``index`` (an int array or a bool mask), in that order."""
        per = self.per_object
        fields = {
            name: getattr(per, name)[index]
            for name in per.__dataclass_fields__
            if name != "measurement_steps"
        }
        return UnitEvaluation(
            per_object=PerObjectMetrics(**fields, measurement_steps=per.measurement_steps),
            scores=self.scores[index],
            map_codes=self.map_codes[index],
            soft_map_codes=self.soft_map_codes[index],
            ap_defined=self.ap_defined[index],
        )

    def with_scenario_index(self, scenario_index: np.ndarray) -> UnitEvaluation:
        """The same units with ``per_object.scenario_index`` replaced (e.g. chunk-local → global)."""
        idx = np.asarray(scenario_index, dtype=np.int64)
        if idx.shape != (self.num_units,):
            raise PredictionError(f"scenario_index must have shape ({self.num_units},), got {idx.shape}")
        return replace(self, per_object=replace(self.per_object, scenario_index=idx))

    @staticmethod
    def concatenate(parts: Sequence[UnitEvaluation]) -> UnitEvaluation:
        """The units of every part, in order (parts must share K, N and the measurement steps)."""
        if not parts:
            raise PredictionError("concatenate needs at least one UnitEvaluation")
        steps = {p.per_object.measurement_steps for p in parts}
        shapes = {(p.scores.shape[1], p.per_object.object_id.shape[1]) for p in parts}
        if len(steps) > 1 or len(shapes) > 1:
            raise PredictionError(f"parts disagree on steps {sorted(steps)} or (K, N) {sorted(shapes)}")
        per0 = parts[0].per_object
        fields = {
            name: np.concatenate([getattr(p.per_object, name) for p in parts])
            for name in per0.__dataclass_fields__
            if name != "measurement_steps"
        }
        return UnitEvaluation(
            per_object=PerObjectMetrics(**fields, measurement_steps=per0.measurement_steps),
            scores=np.concatenate([p.scores for p in parts]),
            map_codes=np.concatenate([p.map_codes for p in parts]),
            soft_map_codes=np.concatenate([p.soft_map_codes for p in parts]),
            ap_defined=np.concatenate([p.ap_defined for p in parts]),
        )


def evaluate_units(
    gt: GroundTruth,
    preds: Predictions,
    config: MotionMetricsConfig | None = None,
    *,
    backend: Literal["numba", "reference"] = "numba",
) -> UnitEvaluation:
    """Per-unit outputs of `compute_motion_metrics`, without the pooling (see `UnitEvaluation`)."""
    cfg = config or MotionMetricsConfig()
    per, raw = _compute_per_object(gt, preds, cfg, backend)
    return UnitEvaluation(
        per_object=per,
        scores=preds.scores,
        map_codes=np.ascontiguousarray(raw["hard"], dtype=np.int8),
        soft_map_codes=np.ascontiguousarray(raw["soft"], dtype=np.int8),
        ap_defined=np.ascontiguousarray(raw["ap_defined"], dtype=np.bool_),
    )


def aggregate_units(evaluation: UnitEvaluation, config: MotionMetricsConfig | None = None) -> MotionMetricsResult:
    """Breakdowns and summary from per-unit outputs, all samples pooled at once (spec §3–§7)."""
    cfg = config or MotionMetricsConfig()
    if evaluation.per_object.measurement_steps != cfg.measurement_steps:
        raise PredictionError(
            f"evaluation has steps {evaluation.per_object.measurement_steps}, config {cfg.measurement_steps}"
        )
    raw = {"hard": evaluation.map_codes, "soft": evaluation.soft_map_codes, "ap_defined": evaluation.ap_defined}
    breakdowns = _aggregate(evaluation.per_object, raw, evaluation.scores, cfg)
    return MotionMetricsResult(
        breakdowns=breakdowns, summary=summarize(breakdowns), per_object=evaluation.per_object, config=cfg
    )


@dataclass(frozen=True, eq=False)
class PrecisionRecallCurve:
    """The PR curve of one (object type, measurement step, trajectory bucket), as AP sees it (spec §5.3).

    recall, precision: (n,) float32, one point per pooled sample in ranking order (confidence descending,
    FPs first on ties). num_trajectories is the bucket's GT count, ``ap`` its average precision.
    """

    object_type: str
    measurement_step: int
    trajectory_type: str
    soft: bool
    num_trajectories: int
    recall: np.ndarray
    precision: np.ndarray
    ap: float


def precision_recall_curves(
    evaluation: UnitEvaluation, config: MotionMetricsConfig | None = None, *, soft: bool = False
) -> list[PrecisionRecallCurve]:
    """Every non-empty bucket's PR curve, per reported (object type, step), in breakdown order."""
    cfg = config or MotionMetricsConfig()
    per = evaluation.per_object
    codes_all = evaluation.soft_map_codes if soft else evaluation.map_codes
    curves = []
    for t in BREAKDOWN_TYPES:
        sel_t = per.object_type == t
        if not sel_t.any():
            continue
        for j, m in enumerate(cfg.measurement_steps):
            for b in TrajectoryType:
                sel = sel_t & (per.trajectory_type == b) & evaluation.ap_defined[:, j]
                codes = codes_all[sel, j]
                has = codes >= 0
                if not has.any():
                    continue  # §5.4: a bucket without samples is skipped
                conf = evaluation.scores[sel][has]
                tp = codes[has] == 1
                order = np.lexsort((tp, -conf))
                tp_sorted = np.ascontiguousarray(tp[order])
                num_gt = int(sel.sum())
                count = np.cumsum(tp_sorted).astype(np.float32)
                precision = count / np.arange(1, tp_sorted.size + 1, dtype=np.float32)
                recall = count / np.float32(num_gt)
                curves.append(
                    PrecisionRecallCurve(
                        object_type=OBJECT_TYPE_NAMES[t],
                        measurement_step=int(m),
                        trajectory_type=TrajectoryType(b).name,
                        soft=soft,
                        num_trajectories=num_gt,
                        recall=recall,
                        precision=precision,
                        ap=float(_kernels.average_precision_sorted(tp_sorted, num_gt)),
                    )
                )
    return curves


def kernels_in_cache() -> bool:
    """Whether the metrics' main kernel is in numba's on-disk cache (a first run compiles it: kemp_cli._warm)."""
    return in_cache(_kernels.evaluate_units)
