"""`kemp-viz`: draw scenarios (raw WOMD / Argoverse files or a kemp shard folder) to PNG or SVG, with
predictions and their keyframes (docs/viz.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    count_bar,
    fail_on_error,
    out_option,
    overwrite_option,
    progress_option,
    quiet_option,
    show_progress,
    verbose_option,
    version_option,
)
from kemp_cli._exit import FastExitCommand
from kemp_viz import require_matplotlib

# The largest picture kemp-viz draws (matplotlib's Agg renderer refuses sides over 2^16; memory goes first).
MAX_SIDE_PX = 16_384
MAX_PIXELS = 16_384 * 16_384


@click.command(cls=FastExitCommand, context_settings=CONTEXT)
@version_option
@click.argument("source", type=click.Path(path_type=Path))
@out_option("The picture: FILE.png or FILE.svg.")
@click.option("--scenario-id", "scenario_ids", multiple=True,
              help="Scenario to draw (repeatable: several make a grid) [default: the first].")
@click.option("--grid", type=int, help="Draw the first N scenarios of SOURCE in one grid picture.")
@click.option("--columns", type=int, help="Grid columns [default: ceil(sqrt(N))].")
@click.option("--predictions", type=click.Path(path_type=Path),
              help="Predictions Parquet file (kemp-predict / kemp-score format), drawn in blue.")
@click.option("--keyframes", type=int,
              help="Mark K evenly spaced keyframes (steps j*F/K - 1) [default: the predictions file's "
                   "kemp_keyframe_steps metadata; 0: none].")
@click.option("--track", "tracks", multiple=True, help="Only this target (track id; repeatable).")
@click.option("--agents", type=click.Choice(["all", "targets"]), default="all", show_default=True,
              help="Draw every agent valid now, or the targets only.")
@click.option("--radius", type=float,
              help="Half-width of the view around the targets (--fit target: that one), metres [default: fit].")
@click.option("--fit", type=click.Choice(["target", "targets", "all"]), default="targets", show_default=True,
              help="Fit each panel's view to one target's history, future and predictions (target: the first "
                   "target with predictions, else the first; every agent is still drawn), to every target's "
                   "(targets), or also to every drawn agent (all).")
@click.option("--size", "size_in", type=click.FloatRange(0.5, 50), default=6.0, show_default=True,
              help="Width and height of one scenario's panel, inches.")
@click.option("--dpi", type=click.FloatRange(10, 1200), default=100.0, show_default=True,
              help="Pixels per inch (PNG).")
@click.option("--format", "fmt", type=click.Choice(["png", "svg"]), help="[default: from the --out extension].")
@click.option("--legend/--no-legend", default=False, show_default=True, help="A colour legend in each panel.")
@click.option("--title/--no-title", default=True, show_default=True, help="The scenario id in each panel.")
@click.option("--dataset", "kind", type=click.Choice(["shards", "womd", "av1", "av2"]),
              help="What SOURCE is [default: recognised from it].")
@click.option("--map-dir", type=click.Path(path_type=Path), help="Argoverse 1: the city vector-map folder.")
@overwrite_option("Replace the picture if it exists.")
@progress_option
@quiet_option
@verbose_option
def main(source: Path, out: Path, scenario_ids: tuple[str, ...], grid: int | None, columns: int | None,
         predictions: Path | None, keyframes: int | None, tracks: tuple[str, ...],
         agents: Literal["all", "targets"], radius: float | None, fit: Literal["target", "targets", "all"],
         size_in: float, dpi: float, fmt: str | None, legend: bool, title: bool, kind: str | None, map_dir: Path | None,
         overwrite: bool, progress: bool | None, quiet: bool) -> None:
    """Draw one scenario of SOURCE (or a grid of several) to --out.

    \b
    SOURCE: a kemp shard folder, WOMD TFRecord file(s) or folder, Argoverse 1 CSV(s), Argoverse 2 scenario folder(s).
    Colours: agents by type (vehicle orange, pedestrian green, cyclist cyan, other brown), targets outlined in
    red with their history (dark grey) and ground-truth future (magenta, on top), predictions blue (opacity by
    score), keyframes yellow stars (their mode's opacity, 1.5 m across).

    \b
    Examples:
      kemp-viz fixtures/womd --out scene.png
      kemp-viz out/womd-fixtures --scenario-id synth00000000002 --predictions out/kemp.parquet --out pred.png
      kemp-viz out/womd-fixtures --grid 4 --predictions out/kemp.parquet --size 4 --fit target --out grid.png
      kemp-viz scenario.tfrecord --radius 40 --agents targets --out scene.svg
    """
    output = Output(quiet)
    bar = show_progress(progress, quiet)
    with fail_on_error():
        if out.exists() and not overwrite:
            raise FileExistsError(f"{out}: exists; pass --overwrite to replace it")
        require_matplotlib("kemp-viz")
        from kemp_viz.load import load_scene_views
        from kemp_viz.predictions import keyframes_for_count, read_scenario_predictions
        from kemp_viz.render import RenderOptions, render_grid, render_scenario, save_figure

        if grid is not None and scenario_ids:
            raise ValueError("give --grid N (the first N scenarios) or several --scenario-id, not both")
        if grid is not None and grid < 1:
            raise ValueError(f"--grid must be >= 1, got {grid}")
        side = size_in * dpi
        panels = grid or max(1, len(scenario_ids))
        if side > MAX_SIDE_PX or panels * side * side > MAX_PIXELS:
            raise ValueError(f"--size {size_in:g} x --dpi {dpi:g} makes {panels} panel(s) of {side:,.0f} x {side:,.0f} "
                             f"pixels: more than the {MAX_SIDE_PX:,} pixels a side and {MAX_PIXELS:,} pixels in all "
                             "a picture may have here (lower --size or --dpi)")
        options = RenderOptions(agents=agents, radius_m=radius, fit=fit, size_in=size_in, dpi=dpi, title=title,
                                legend=legend, tracks=tracks or None)
        with count_bar(panels, desc="reading", unit="scenario", disable=not bar or panels == 1) as update:
            views = load_scene_views(source, list(scenario_ids) or None, limit=grid or 1, kind=kind,
                                     map_dir=map_dir, progress=update)
        preds = None
        if predictions is not None:
            steps = None
            if keyframes is not None:
                horizons = {v.num_future for v in views}
                steps = keyframes_for_count(keyframes, horizons.pop()) if len(horizons) == 1 else None
                if steps is None:
                    raise ValueError("--keyframes with scenarios of different horizons")
            preds = read_scenario_predictions(predictions, views, keyframe_steps=steps)
        elif keyframes:
            raise ValueError("--keyframes marks predicted keyframes: give --predictions too")
        if len(views) == 1 and grid is None:
            fig = render_scenario(views[0], preds[0] if preds else None, options)
        else:
            with count_bar(len(views), desc="drawing", unit="panel", disable=not bar) as update:
                fig = render_grid(views, preds, options, columns=columns, progress=update)
        path = save_figure(fig, out, fmt)
    ids = ", ".join(v.scenario_id for v in views)
    output.say(f"wrote {path} ({len(views)} scenario{'s' if len(views) != 1 else ''}: {ids}"
               f"{'; with predictions' if preds else ''})")
