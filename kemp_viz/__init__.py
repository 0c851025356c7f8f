"""Pictures of scenarios: the road graph, agents, ground truth, predictions and keyframes (kemp-viz, kemp-demo).

Importing this package needs no matplotlib (the optional ``viz`` extra): only the rendering functions import
it, when called, and they draw on the Agg canvas (no pyplot, no global backend change).

- `kemp_viz.scene_view`: `SceneView`, the world-frame content of one picture (from a `Scene` or a shard folder).
- `kemp_viz.load`: `load_scene_views` from raw WOMD / Argoverse files or a kemp shard folder.
- `kemp_viz.predictions`: `read_scenario_predictions`, a predictions Parquet file matched to scenes.
- `kemp_viz.render`: `render_scenario`, `render_grid`, `save_figure`, `RenderOptions`.
- `kemp_viz.pr_curves`: `plot_pr_curves`, the precision-recall curves behind WOMD's mAP (kemp-score --pr-curves).
- `kemp_viz.style`: the colours (the legend of docs/viz.md).

The end-to-end demo (`kemp-demo`) composes this package with the converter, the model and the scorer; it lives
on the command-line side, in kemp_cli.demo.
"""

from __future__ import annotations

__all__ = ["VizError", "require_matplotlib"]


class VizError(ValueError):
    """A source, scenario or predictions file that cannot be shown; one line naming the file / scenario."""


def require_matplotlib(what: str) -> None:
    """Raise a RuntimeError saying how to install matplotlib when it is missing (`what` needs it)."""
    try:
        import matplotlib  # noqa: F401 - the optional 'viz' extra
    except ImportError:
        raise RuntimeError(f"{what} needs matplotlib, the optional 'viz' extra: pip install 'kemp[viz]'") from None
