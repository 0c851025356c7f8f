"""Reporting scores: the printed table, the JSON report, the per-agent Parquet and the PR-curve plot.

Every writer writes under a temporary name beside the target and renames it when complete.
matplotlib (the optional ``viz`` extra) is imported only by `plot_pr_curves`.
"""

from __future__ import annotations

import json
import os

import numpy as np

from kemp_data.io.atomic import atomic_path
from kemp_metrics.womd import MotionMetricsResult, TrajectoryType, precision_recall_curves
from kemp_metrics.womd.metrics import OBJECT_TYPE_NAMES

__all__ = [
    "format_table",
    "per_agent_table",
    "plot_pr_curves",
    "write_json",
    "write_per_agent",
]

_COLUMNS = (
    ("minADE", "min_ade", "{:.4f}"),
    ("minFDE", "min_fde", "{:.4f}"),
    ("MR", "miss_rate", "{:.4f}"),
    ("OR", "overlap_rate", "{:.4f}"),
    ("mAP", "map", "{:.4f}"),
    ("soft mAP", "soft_map", "{:.4f}"),
)


def _metrics(result) -> MotionMetricsResult:  # noqa: ANN001 - ScoreResult or MotionMetricsResult
    return result.metrics if hasattr(result, "metrics") else result


def format_table(result) -> str:  # noqa: ANN001 - ScoreResult or MotionMetricsResult
    """Object type × horizon rows, then the leaderboard summary (the plain mean of the rows, spec §7)."""
    metrics = _metrics(result)
    header = ["type", "horizon", *(c[0] for c in _COLUMNS), "objects"]
    rows = []
    for b in metrics.breakdowns:
        rows.append([b.object_type, f"{b.horizon_s:g} s", *(f.format(getattr(b, k)) for _, k, f in _COLUMNS),
                     str(b.num_objects)])
    s = metrics.summary
    if metrics.breakdowns:
        rows.append(None)
        rows.append(["summary", f"{s['num_breakdowns']} rows", *(f.format(s[k]) for _, k, f in _COLUMNS),
                     str(s["num_objects"])])
    widths = [max(len(header[i]), *(len(r[i]) for r in rows if r is not None)) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        first = [cells[0].ljust(widths[0]), cells[1].ljust(widths[1])]
        return "  ".join(first + [c.rjust(w) for c, w in zip(cells[2:], widths[2:], strict=True)])

    out = [line(header), "  ".join("-" * w for w in widths)]
    out += ["  ".join("-" * w for w in widths) if r is None else line(r) for r in rows]
    if not metrics.breakdowns:
        out.append("(no vehicle, pedestrian or cyclist objects to score)")
    return "\n".join(out)


def write_json(result, path: str | os.PathLike[str]) -> None:  # noqa: ANN001
    """``{"dataset": "womd", "metrics": [...], "summary": {...}}`` (breakdowns without objects left out)."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(result.to_dict(), indent=2) + "\n")


def per_agent_table(result):  # noqa: ANN001, ANN201 - ScoreResult -> pyarrow.Table
    """One row per predicted object (per pair for joint predictions), for analysis.

    Columns: scenario_id, track_id (and other_track_id for joint pairs), object_type, trajectory_type
    (null where undefined), difficulty, num_modes, overlap_mode, and for each horizon H (e.g. "3s"):
    min_ade_H, min_fde_H (null where undefined), ade_mode_H, fde_mode_H, miss_H (null where the GT is invalid
    at the step), matched_mode_H (first matching mode, null if none), overlap_H.
    """
    import pyarrow as pa

    ev = result.evaluation
    per = ev.per_object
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


def write_per_agent(result, path: str | os.PathLike[str]) -> None:  # noqa: ANN001
    """`per_agent_table` as a Parquet file."""
    import pyarrow.parquet as pq

    table = per_agent_table(result)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd")


def plot_pr_curves(result, path: str | os.PathLike[str], *, soft: bool = False) -> int:  # noqa: ANN001
    """A PNG grid of precision-recall curves: one panel per (object type, horizon), one curve per
    trajectory bucket, with its AP in the legend. Returns the number of curves drawn."""
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError(
            "plotting PR curves needs matplotlib, the optional 'viz' extra: pip install 'kemp[viz]'"
        ) from exc
    matplotlib.use("Agg", force=True)
    from matplotlib.figure import Figure

    metrics = result.metrics
    cfg = metrics.config
    curves = precision_recall_curves(result.evaluation, cfg, soft=soft)
    types = [t for t in ("VEHICLE", "PEDESTRIAN", "CYCLIST") if any(c.object_type == t for c in curves)]
    steps = list(cfg.measurement_steps)
    fig = Figure(figsize=(4.2 * len(steps), 3.6 * max(len(types), 1)), dpi=110)
    axes = fig.subplots(max(len(types), 1), len(steps), squeeze=False)
    colors = {t.name: f"C{i}" for i, t in enumerate(TrajectoryType)}
    for r, t in enumerate(types):
        for c, m in enumerate(steps):
            ax = axes[r, c]
            b = metrics.breakdown(t, m)
            value = (b.soft_map if soft else b.map) if b is not None else float("nan")
            ax.set_title(f"{t} {cfg.horizon_s(m):g} s: {'soft ' if soft else ''}mAP {value:.3f}", fontsize=9)
            for cur in (c_ for c_ in curves if c_.object_type == t and c_.measurement_step == m):
                # The monotone envelope AP integrates (spec §5.3), drawn as a step plot.
                env = np.maximum.accumulate(cur.precision[::-1])[::-1]
                ax.step(np.r_[0.0, cur.recall], np.r_[env[0], env], where="pre", color=colors[cur.trajectory_type],
                        label=f"{cur.trajectory_type.lower()} (AP {cur.ap:.2f}, n={cur.num_trajectories})",
                        linewidth=1.2)
            ax.set_xlim(0, 1)
            ax.set_ylim(0, 1.02)
            ax.set_xlabel("recall", fontsize=8)
            ax.set_ylabel("precision", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.legend(fontsize=6, loc="lower left")
    if not types:
        axes[0, 0].text(0.5, 0.5, "no objects to score", ha="center", va="center")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return len(curves)
