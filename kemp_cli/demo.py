"""`kemp-demo`: the bundled fixtures end to end, composed from the library as a user would compose it:
preprocess → train a tiny KEMP for about a minute on the CPU → predict → score beside the constant-velocity
baseline → pictures.

Everything it writes goes under one folder (default ``out/demo``):

    shards/               fixtures/womd converted by kemp-preprocess's library (4 scenarios, 12 targets)
    run/                  the training run (config.json, log.jsonl, last.pt)
    kemp.parquet          KEMP's predictions (80 points at 10 Hz, world frame; keyframe steps in the metadata)
    cv.parquet            the constant-velocity baseline's predictions
    kemp-metrics.json     kemp-score's JSON report of each
    cv-metrics.json
    metrics.txt           the printed tables
    grid.png              the 4 scenarios with KEMP's predictions and keyframes, each framed on one target
    scenario-*.png        one target of a scenario, zoomed in, with the legend
    demo.json             what was written, the training steps and times (marks the folder as the demo's)

The model is scored on the samples it was trained on (the fixtures are all there is without a download):
the numbers show that training works, not how well it generalises (docs/model.md has a held-out run).
torch (the ``model`` extra) and matplotlib (the ``viz`` extra) are needed; both are imported when called
(after a check that says which extra is missing), so `kemp-demo --help` works without them.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    fail_on_error,
    json_option,
    out_option,
    quiet_option,
    threads_option,
    use_threads,
    verbose_option,
    version_option,
)
from kemp_cli._exit import FastExitCommand
from kemp_data.conversion import convert_womd
from kemp_metrics.score.report import format_table, text_table, write_json
from kemp_metrics.score.womd import score_womd
from kemp_viz import VizError

__all__ = ["DEMO_MARKER", "DEMO_STEPS", "DemoResult", "compare_table", "run_demo", "train_steps"]

# The fixture scenarios ship inside the package (package data), so the demo runs from an installed wheel; the
# repository's fixtures/womd is a link to this folder.
FIXTURES = Path(__file__).resolve().parent / "fixtures" / "womd"
DEMO_MARKER = "demo.json"
# A small KEMP-I-LSTM (k = 4) that fits the 12 fixture samples in well under a minute on one core.
DEMO_MODEL = {"variant": "KEMP-I-LSTM", "num_keyframes": 4, "hidden_size": 32, "num_modes": 6, "max_neighbors": 8,
              "max_map_segments": 32}
DEMO_TRAINING = {"batch_size": 12, "learning_rate": 3e-3, "log_every": 100, "checkpoint_every": 0, "val_every": 0,
                 "device": "cpu", "seed": 0}
SUMMARY_COLUMNS = (("minADE", "min_ade"), ("minFDE", "min_fde"), ("MR", "miss_rate"), ("OR", "overlap_rate"),
                   ("mAP", "map"), ("soft mAP", "soft_map"))


@dataclass(frozen=True)
class DemoResult:
    """What the demo wrote (paths) and measured (seconds, steps; the summaries of kemp-score)."""

    out_dir: str
    shards: str
    run_dir: str
    checkpoint: str
    predictions: str
    baseline_predictions: str
    metrics_json: str
    baseline_metrics_json: str
    tables: str
    pictures: tuple[str, ...]
    train_steps: int
    train_seconds: float
    total_seconds: float
    summary: dict[str, float] = field(default_factory=dict)
    baseline_summary: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


# Training steps of the demo: a fixed number, so that its model, numbers and pictures are the same on every
# machine (about a minute on one shared 2-core Xeon core; docs/viz.md#kemp-demo).
DEMO_STEPS = 1000


def train_steps(shards: Sequence[str | os.PathLike[str]], run_dir: str | os.PathLike[str], steps: int, *,
                model: dict | None = None, training: dict | None = None,
                echo: Callable[[str], None] | None = None) -> tuple[str, int, float]:
    """Train the demo model for exactly `steps` steps (deterministic: seeded, one data order).
    → (checkpoint, steps, seconds spent)."""
    from kemp_model.config import TrainConfig
    from kemp_model.train import model_config_for_shards, train

    if steps < 1:
        raise VizError(f"steps must be >= 1, got {steps}")
    cfg = model_config_for_shards(list(shards), **{**DEMO_MODEL, **(model or {})})
    start = time.perf_counter()
    result = train(list(shards), run_dir, cfg,
                   TrainConfig.from_dict({**DEMO_TRAINING, **(training or {}), "max_steps": steps}), echo=echo)
    return result.checkpoint, result.step, time.perf_counter() - start


def compare_table(rows: dict[str, dict[str, float]]) -> str:
    """A predictor × summary-metric table (the leaderboard summary of each kemp-score result)."""
    body: list[list[str] | None] = [[name, *(f"{s[k]:.4f}" for _, k in SUMMARY_COLUMNS)] for name, s in rows.items()]
    return text_table(["predictor", *(c for c, _ in SUMMARY_COLUMNS)], body)


def _prepare(out: Path) -> None:
    if out.exists() and any(out.iterdir()):
        if not (out / DEMO_MARKER).is_file():
            raise VizError(f"{out}: exists, is not empty and is not a kemp-demo output ({DEMO_MARKER} missing); "
                           f"choose another --out")
        shutil.rmtree(out)  # a previous demo run: replaced as a whole
    out.mkdir(parents=True, exist_ok=True)


def run_demo(out_dir: str | os.PathLike[str] = "out/demo", *, steps: int = DEMO_STEPS,
             inputs: Sequence[str | os.PathLike[str]] = (FIXTURES,), echo: Callable[[str], None] | None = print,
             threads: int = 1) -> DemoResult:
    """Run the demo into `out_dir` (new, empty, or an earlier demo's output, which is replaced); see the
    module docstring. `echo` gets the progress lines and the tables (None: silent). `threads`: torch
    intra-op threads while training and predicting (1 is the fast setting on a shared 2-core machine)."""
    from kemp_model.predict import predict, predict_constant_velocity
    from kemp_viz.load import load_scene_views
    from kemp_viz.predictions import read_scenario_predictions
    from kemp_viz.render import RenderOptions, render_grid, render_scenario, save_figure

    say = echo or (lambda _line: None)
    if steps < 1:
        raise VizError(f"steps must be >= 1, got {steps}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    _prepare(out)
    with use_threads(threads):
        shards = out / "shards"
        conv = convert_womd(list(inputs), shards)
        say(f"[1/5] preprocessed {', '.join(map(str, inputs))} → {shards} ({conv.scenarios} scenarios, "
            f"{conv.samples} samples)")
        say(f"[2/5] training a tiny {DEMO_MODEL['variant']} (k = {DEMO_MODEL['num_keyframes']}) for {steps} steps "
            f"on the CPU ({threads} thread{'s' if threads != 1 else ''})")
        checkpoint, steps, train_s = train_steps([shards], out / "run", steps, echo=None)
        say(f"      {steps} steps in {train_s:.1f} s → {checkpoint}")
        kemp_p, cv_p = out / "kemp.parquet", out / "cv.parquet"
        summary = predict([checkpoint], [shards], kemp_p, womd_points=80, device="cpu")
        predict_constant_velocity([shards], cv_p, womd_points=80)
        say(f"[3/5] {summary.describe()}")

    results = {}
    for name, path, js in (("KEMP-I-LSTM (6 modes)", kemp_p, out / "kemp-metrics.json"),
                           ("constant velocity (1 mode)", cv_p, out / "cv-metrics.json")):
        results[name] = score_womd(path, [shards])
        write_json(results[name], js)
    names = list(results)
    summaries = {n: {k: float(v) for k, v in r.metrics.summary.items()} for n, r in results.items()}
    tables = (f"KEMP (kemp-score {kemp_p} -g {shards}):\n{format_table(results[names[0]])}\n\n"
              f"constant velocity (kemp-score {cv_p} -g {shards}):\n{format_table(results[names[1]])}\n\n"
              f"summary (scored on the {conv.samples} samples KEMP was trained on):\n"
              f"{compare_table(summaries)}\n")
    (out / "metrics.txt").write_text(tables)
    say("[4/5] scored with the official WOMD metrics:\n")
    say(tables)

    views = load_scene_views(shards, limit=4)
    preds = read_scenario_predictions(kemp_p, views)
    # Each panel framed on one target (fit="target"): the whole scenario's 3 targets make the trajectories too small.
    grid = render_grid(views, preds, RenderOptions(size_in=4.0, dpi=80, fit="target"))
    pictures = [save_figure(grid, out / "grid.png")]
    for view, pred in list(zip(views, preds, strict=True))[:2]:
        agent = max(pred.agents, key=lambda a: float(abs(view.states[a.track_index, -1, :2]
                                                          - view.current_xy(a.track_index)).sum()))
        tid = str(int(view.track_id[agent.track_index]))
        opts = RenderOptions(size_in=5.0, dpi=100, legend=True, tracks=(tid,))
        pictures.append(save_figure(render_scenario(view, pred, opts), out / f"scenario-{view.scenario_id}-{tid}.png"))
    say(f"[5/5] pictures: {', '.join(map(str, pictures))}")

    result = DemoResult(
        out_dir=str(out), shards=str(shards), run_dir=str(out / "run"), checkpoint=str(checkpoint),
        predictions=str(kemp_p), baseline_predictions=str(cv_p), metrics_json=str(out / "kemp-metrics.json"),
        baseline_metrics_json=str(out / "cv-metrics.json"), tables=str(out / "metrics.txt"),
        pictures=tuple(map(str, pictures)), train_steps=steps, train_seconds=round(train_s, 2),
        total_seconds=round(time.perf_counter() - t0, 2), summary=summaries[names[0]],
        baseline_summary=summaries[names[1]])
    (out / DEMO_MARKER).write_text(json.dumps(result.to_dict(), indent=2) + "\n")
    return result


@click.command(cls=FastExitCommand, context_settings=CONTEXT)
@version_option
@out_option("Output folder (new, empty, or an earlier kemp-demo output, which is replaced).", dest="out_dir",
            required=False, default=Path("out/demo"), folder=True)
@click.option("--steps", type=click.IntRange(min=1), default=DEMO_STEPS, show_default=True,
              help="Training steps (about a minute on one core; the output does not depend on the machine).")
@threads_option
@json_option("Write what was written and measured (demo.json's content)")
@quiet_option
@verbose_option
def main(out_dir: Path, steps: int, threads: int, json_path: Path | None, quiet: bool) -> None:
    """Run kemp end to end on the bundled WOMD fixtures; no downloads, no arguments needed.

    \b
    Example:
      kemp-demo                       # ~1.5 minutes; writes out/demo/
      kemp-demo --steps 200 --out /tmp/demo -q
    """
    output = Output(quiet, json_path)
    with fail_on_error():
        for extra, module in (("model", "torch"), ("viz", "matplotlib")):
            try:
                __import__(module)
            except ImportError:
                raise RuntimeError(f"kemp-demo needs {module}, the optional '{extra}' extra: "
                                   f"pip install 'kemp[{extra}]'") from None
        result = run_demo(out_dir, steps=steps, threads=threads,
                          echo=None if quiet or output.json_to_stdout else click.echo)
        output.json(result.to_dict())
    output.say(f"wrote {result.out_dir}/ in {result.total_seconds:.0f} s ({result.train_steps} training steps in "
               f"{result.train_seconds:.0f} s): shards {result.shards}, run {result.run_dir}, predictions "
               f"{result.predictions} and {result.baseline_predictions}, metrics {result.tables}, "
               f"pictures {', '.join(result.pictures)}")
