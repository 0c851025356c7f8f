"""Reporting scores, the same calls for every dataset: the printed table, the JSON report, the per-agent table.

Each function takes what `score_womd` / `score_argoverse` return (`ScoreResult` / `ArgoverseScoreResult`) or
the metric results themselves (`MotionMetricsResult`; `ForecastingMetrics` / `MultiWorldMetrics`). Every file
is written under a temporary name beside the target and renamed when complete (`kemp_data.io.atomic`). The
precision-recall curves are a picture: `kemp_viz.pr_curves`.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kemp_data.io.atomic import atomic_path, write_text
from kemp_metrics.argoverse import ForecastingMetrics, MultiWorldMetrics
from kemp_metrics.score.argoverse import ArgoverseScoreResult
from kemp_metrics.score.womd import ScoreResult
from kemp_metrics.womd import OBJECT_TYPE_NAMES, MotionMetricsResult, TrajectoryType

__all__ = ["format_table", "per_agent_table", "text_table", "write_json", "write_per_agent"]

_WOMD_COLUMNS = (("minADE", "min_ade"), ("minFDE", "min_fde"), ("MR", "miss_rate"), ("OR", "overlap_rate"),
                 ("mAP", "map"), ("soft mAP", "soft_map"))
_AV_SINGLE = (("minADE", "min_ade"), ("minFDE", "min_fde"), ("MR", "miss_rate"), ("brier-minFDE", "brier_min_fde"),
              ("brier-minADE", "brier_min_ade"), ("p-minADE", "p_min_ade"), ("p-minFDE", "p_min_fde"),
              ("p-MR", "p_miss_rate"), ("DAC", "dac"))
_AV_MULTI = (("avgMinADE", "avg_min_ade"), ("avgMinFDE", "avg_min_fde"), ("actorMR", "actor_miss_rate"),
             ("actorCR", "actor_collision_rate"), ("avgBrierMinFDE", "avg_brier_min_fde"))

Result = ScoreResult | MotionMetricsResult | ArgoverseScoreResult | ForecastingMetrics | MultiWorldMetrics


def text_table(header: list[str], rows: list[list[str] | None], *, left: int = 1) -> str:
    """A plain-text table: columns two spaces apart, a rule of dashes under the header, the first `left`
    columns left-aligned and the rest right-aligned; a None row is a rule. Cells are text (numbers already
    formatted). Hand-written rather than tabulate's "simple" format, which widens every column whose header is
    its widest cell by two spaces (a module-wide setting), so the tables stay as compact as the ones above."""
    widths = [max(len(header[i]), *(len(r[i]) for r in rows if r is not None)) for i in range(len(header))]
    rule = "  ".join("-" * w for w in widths)

    def line(cells: list[str]) -> str:
        return "  ".join(c.ljust(w) if i < left else c.rjust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()

    return "\n".join([line(header), rule, *(rule if r is None else line(r) for r in rows)])


def format_table(result: Result) -> str:
    """WOMD: object type × horizon rows, then the leaderboard summary (the plain mean of the rows, spec §7).
    Argoverse: one row per K with the metrics that were computed."""
    metrics = result.metrics if isinstance(result, ScoreResult | ArgoverseScoreResult) else result
    if isinstance(metrics, MotionMetricsResult):
        return _womd_table(metrics)
    return _argoverse_table(metrics)


def _womd_table(metrics: MotionMetricsResult) -> str:
    rows: list[list[str] | None] = [
        [b.object_type, f"{b.horizon_s:g} s", *(f"{getattr(b, k):.4f}" for _, k in _WOMD_COLUMNS), str(b.num_objects)]
        for b in metrics.breakdowns]
    s = metrics.summary
    if metrics.breakdowns:
        rows += [None, ["summary", f"{s['num_breakdowns']} rows", *(f"{s[k]:.4f}" for _, k in _WOMD_COLUMNS),
                        str(s["num_objects"])]]
    table = text_table(["type", "horizon", *(c for c, _ in _WOMD_COLUMNS), "objects"], rows, left=2)
    if not metrics.breakdowns:
        table += "\n(no vehicle, pedestrian or cyclist objects to score)"
    return table


def _argoverse_table(metrics: ForecastingMetrics | MultiWorldMetrics) -> str:
    rows = [b.to_dict() for b in metrics.breakdowns]
    single = isinstance(metrics, ForecastingMetrics)
    cols = [(label, key) for label, key in (_AV_SINGLE if single else _AV_MULTI) if any(key in r for r in rows)]
    count = "num_objects" if single else "num_actors"
    body: list[list[str] | None] = [[str(r["k"]), *(f"{r[k]:.4f}" if k in r else "" for _, k in cols), str(r[count])]
                                    for r in rows]
    return text_table(["K", *(c for c, _ in cols), "objects" if single else "actors"], body, left=0)


def write_json(result: ScoreResult | ArgoverseScoreResult | MotionMetricsResult, path: str | os.PathLike[str]) -> Path:
    """WOMD: ``{"dataset": "womd", "metrics": [...], "summary": {...}}`` (breakdowns without objects left out);
    Argoverse: the same shape with one entry per K; ``"missing"`` when something was not predicted."""
    return write_text(path, json.dumps(result.to_dict(), indent=2) + "\n")


def per_agent_table(result: ScoreResult | ArgoverseScoreResult) -> pa.Table:
    """One row per scored agent (per pair for WOMD joint predictions), for analysis.

    WOMD columns: scenario_id, track_id (and other_track_id for joint pairs), object_type, trajectory_type
    (null where undefined), difficulty, num_modes, overlap_mode, and for each horizon H (e.g. "3s"):
    min_ade_H, min_fde_H (null where undefined), ade_mode_H, fde_mode_H, miss_H (null where the GT is invalid
    at the step), matched_mode_H (first matching mode, null if none), overlap_H.
    Argoverse columns: scenario_id, track_id and, per K, the agent's values (``<name>_k<K>``).
    """
    if isinstance(result, ArgoverseScoreResult):
        return _argoverse_per_agent(result)
    return _womd_per_agent(result)


def write_per_agent(result: ScoreResult | ArgoverseScoreResult, path: str | os.PathLike[str]) -> Path:
    """`per_agent_table` as a Parquet file."""
    table = per_agent_table(result)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")
    return Path(path)


def _womd_per_agent(result: ScoreResult) -> pa.Table:
    per = result.evaluation.per_object
    cfg = result.metrics.config
    types = np.array([OBJECT_TYPE_NAMES[i] for i in range(5)], dtype=object)
    buckets = np.array([t.name for t in TrajectoryType], dtype=object)
    cols: dict[str, pa.Array] = {
        "scenario_id": pa.array(np.asarray(result.scenario_ids, dtype=object)[per.scenario_index], pa.string()),
        "track_id": pa.array(result.track_id[:, 0], pa.int64()),
    }
    if result.track_id.shape[1] > 1:
        cols["other_track_id"] = pa.array(result.track_id[:, 1], pa.int64())
    tt = per.trajectory_type.astype(np.int64)
    cols["object_type"] = pa.array(types[per.object_type.astype(np.int64)], pa.string())
    cols["trajectory_type"] = pa.array(buckets[np.maximum(tt, 0)], pa.string(), mask=tt < 0)
    cols["difficulty"] = pa.array(result.difficulty, pa.int8())
    cols["num_modes"] = pa.array(result.num_modes.astype(np.int16), pa.int16())
    cols["overlap_mode"] = pa.array(per.overlap_mode, pa.int8())
    for j, m in enumerate(cfg.measurement_steps):
        h = f"{cfg.horizon_s(m):g}s"
        ade, fde, miss, matched = per.min_ade[:, j], per.min_fde[:, j], per.miss[:, j], per.matched_mode[:, j]
        cols[f"min_ade_{h}"] = pa.array(ade, pa.float64(), mask=np.isnan(ade))
        cols[f"min_fde_{h}"] = pa.array(fde, pa.float64(), mask=np.isnan(fde))
        cols[f"ade_mode_{h}"] = pa.array(per.ade_mode[:, j], pa.int8(), mask=np.isnan(ade))
        cols[f"fde_mode_{h}"] = pa.array(per.fde_mode[:, j], pa.int8(), mask=np.isnan(fde))
        cols[f"miss_{h}"] = pa.array(miss == 1.0, pa.bool_(), mask=np.isnan(miss))
        cols[f"matched_mode_{h}"] = pa.array(matched, pa.int8(), mask=matched < 0)
        cols[f"overlap_{h}"] = pa.array(per.overlap[:, j], pa.bool_())
    meta = {"kemp_table": "womd-per-agent", "trajectory_rules": cfg.trajectory_rules,
            "measurement_steps": json.dumps(list(cfg.measurement_steps))}
    return pa.table(cols).replace_schema_metadata(meta)


def _argoverse_per_agent(result: ArgoverseScoreResult) -> pa.Table:
    cols: dict[str, Any] = {"scenario_id": pa.array(result.scenario_id, pa.string()),
                            "track_id": pa.array(result.track_id, pa.string())}
    metrics = result.metrics
    if isinstance(metrics, ForecastingMetrics):
        for v in metrics.per_agent:
            names = ["best_mode", "min_ade", "min_fde", "miss"]
            if not np.isnan(v.probability).all():
                names += ["probability", "brier_min_ade", "brier_min_fde"]
                if metrics.config.p_metrics:
                    names += ["p_min_ade", "p_min_fde", "p_miss"]
            if not np.isnan(v.dac).all():
                names.append("dac")
            for name in names:
                cols[f"{name}_k{v.k}"] = pa.array(getattr(v, name))
    else:
        offsets = np.searchsorted(np.asarray(result.scenario_id, dtype=object),
                                  np.asarray(sorted(set(result.scenario_id)), dtype=object))
        counts = np.diff(np.r_[offsets, len(result.scenario_id)])
        for w in metrics.per_scenario:
            cols[f"best_world_k{w.k}"] = pa.array(np.repeat(w.best_world, counts))
            for name in ("actor_ade", "actor_fde", "actor_miss", "actor_collided"):
                cols[f"{name[6:]}_k{w.k}"] = pa.array(getattr(w, name))
    return pa.table(cols)
