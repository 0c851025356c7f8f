"""The precision-recall curves behind WOMD's mAP: one panel per (object type, horizon), one curve per
trajectory bucket (spec §5.3), from a `kemp_metrics.score.womd.ScoreResult`."""

from __future__ import annotations

import os

import numpy as np

from kemp_metrics.score.womd import ScoreResult
from kemp_metrics.womd import TrajectoryType, precision_recall_curves
from kemp_viz import require_matplotlib
from kemp_viz.render import save_figure

__all__ = ["plot_pr_curves"]


def plot_pr_curves(result: ScoreResult, path: str | os.PathLike[str], *, soft: bool = False) -> int:
    """A PNG grid of precision-recall curves, each bucket's AP in its legend. Returns the number of curves."""
    require_matplotlib("plotting PR curves")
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
    save_figure(fig, path)
    return len(curves)
