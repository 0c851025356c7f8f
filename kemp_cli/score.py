"""`kemp-score`: score motion predictions with the official metrics (WOMD, Argoverse 1, Argoverse 2)."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Any

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    count_bar,
    fail_on_error,
    json_option,
    progress_option,
    quiet_option,
    show_progress,
    verbose_option,
    version_option,
    workers_option,
)
from kemp_cli._exit import FastExitCommand


@click.command(cls=FastExitCommand, context_settings=CONTEXT)
@version_option
@click.argument("predictions", type=click.Path(path_type=Path))
@click.argument("more_ground_truth", nargs=-1, type=click.Path(path_type=Path), metavar="[GT...]")
@click.option("--ground-truth", "-g", "ground_truth", multiple=True, type=click.Path(path_type=Path),
              help="Ground truth: raw WOMD scenario TFRecord files or folders, or a kemp-preprocess shard folder "
                   "(repeatable; further paths may follow the predictions, e.g. from a shell glob).")
@click.option("--dataset", type=click.Choice(["womd", "av1", "av2"]), default=None,
              help="Dataset whose metrics to compute (av1/av2: the ground truth is raw AV1 CSVs / AV2 scenario "
                   "folders or their shard folders) [default: the dataset of the shard folders given, else womd].")
@click.option("--task", type=click.Choice(["single", "multi"]), default="single", show_default=True,
              help="av2 only: the single-agent (focal track) or the multi-world (focal + scored tracks) metrics.")
@click.option("--map-dir", type=click.Path(path_type=Path),
              help="av1 only: the release's map_files folder; adds the DAC from its drivable-area rasters.")
@click.option("--dac", is_flag=True, help="av2 only: add the DAC from each scenario's drivable areas (raw folders).")
@json_option("Write the metrics")
@click.option("--per-agent", type=click.Path(path_type=Path), help="Write per-agent values as Parquet.")
@click.option("--pr-curves", type=click.Path(path_type=Path),
              help="Write a PNG of the precision-recall curves per bucket (needs the 'viz' extra).")
@click.option("--allow-missing", is_flag=True,
              help="Score what is present when scenarios or agents have no prediction, and report them.")
@click.option("--rules", type=click.Choice(["current", "2021"]), default="current", show_default=True,
              help="Trajectory-type rules for the mAP buckets: the current release, or the 2021-2023 challenges.")
@workers_option("Processes decoding and scoring raw TFRecord files [default: one per core for large inputs].",
                default=None)
@progress_option
@quiet_option
@verbose_option
def main(predictions: Path, more_ground_truth: tuple[Path, ...], ground_truth: tuple[Path, ...], dataset: str | None,
         task: str, map_dir: Path | None, dac: bool, json_path: Path | None, per_agent: Path | None,
         pr_curves: Path | None, allow_missing: bool, rules: str, workers: int | None, progress: bool | None,
         quiet: bool) -> None:
    """Score PREDICTIONS against the ground truth: Parquet; WOMD also a MotionChallengeSubmission or a .tar.gz of
    them; AV2 also a ChallengeSubmission parquet.

    \b
    Examples:
      kemp-score preds.parquet --ground-truth /data/womd/validation
      kemp-score submission.tar.gz -g shards/val --json val.json --per-agent val_agents.parquet
      kemp-score av1_preds.parquet --dataset av1 -g av1/val/data --map-dir map_files
      kemp-score challenge_submission.parquet --dataset av2 -g av2/val --task multi
    """
    from kemp_metrics.score.workers import start_early

    paths = [*ground_truth, *more_ground_truth]
    if dataset in (None, "womd"):  # first thing: the decode workers' fork server gets ready meanwhile
        start_early(paths, workers)
    from kemp_cli._warm import compile_ahead
    from kemp_metrics.io.womd.sources import raw_files, resolve_ground_truth
    from kemp_metrics.score.report import format_table
    from kemp_metrics.score.womd import score_womd
    from kemp_metrics.womd import MotionMetricsConfig
    from kemp_viz import require_matplotlib
    from kemp_viz.pr_curves import plot_pr_curves

    output = Output(quiet, json_path)
    bar = show_progress(progress, quiet)
    if not paths:
        raise click.UsageError("give the ground truth with --ground-truth PATH")
    if dataset is None:
        dataset = _dataset_of(paths)
    if dataset != "womd":
        _score_argoverse(predictions, paths, dataset, task, map_dir, dac, output, bar, per_agent, allow_missing,
                         womd_only={"--pr-curves": pr_curves is not None, "--rules": rules != "current",
                                           "--workers": workers is not None})
        return
    argoverse_only = {"--task": task != "single", "--map-dir": map_dir is not None, "--dac": dac}
    if any(argoverse_only.values()):
        raise click.UsageError(f"{', '.join(k for k, v in argoverse_only.items() if v)}: Argoverse options "
                               f"(--dataset av1/av2)")
    with fail_on_error():
        if pr_curves is not None:
            require_matplotlib("--pr-curves")  # fail before the long part
        config = MotionMetricsConfig(trajectory_rules=rules)  # type: ignore[arg-type]
        # Raw ground-truth files are decoded first: on a cold cache a helper compiles the metrics meanwhile.
        raw = raw_files(resolve_ground_truth(paths))
        warm = compile_ahead("score", output.note if bar else None) if raw else contextlib.nullcontext()
        with warm, count_bar(desc="ground truth", unit="scenario", disable=not bar) as update:
            result = score_womd(predictions, paths, config=config, allow_missing=allow_missing, workers=workers,
                                progress=update)
        _write_reports(result, output, per_agent)
        if pr_curves is not None:
            plot_pr_curves(result, pr_curves)
    output.say(format_table(result))
    n_units = result.evaluation.num_units
    what = "objects" if result.kind == "marginal" else "joint predictions"
    reported = result.metrics.summary["num_objects"]
    output.say(f"scored {n_units} {what} in {len(result.scenario_ids)} scenarios, {reported} of them vehicles, "
               f"pedestrians or cyclists (trajectory rules: {rules}; ranking metric: summary soft mAP)")
    if result.missing:
        output.note(f"missing (not scored): {result.missing.describe()}")


def _dataset_of(paths: list[Path]) -> str:
    """The dataset named by the manifests of the shard folders among `paths` (womd where there are none)."""
    from kemp_data.shards.manifest import MANIFEST, read_manifest

    found = set()
    for path in paths:
        if (path / MANIFEST).is_file():
            try:
                found.add(str(read_manifest(path).get("dataset", "womd")))
            except ValueError:
                continue  # a bad manifest: scoring reads it again and names what is wrong with it
    if len(found) > 1:
        raise click.UsageError(f"the ground-truth shard folders are of several datasets ({', '.join(sorted(found))}); "
                               f"score one at a time")
    return found.pop() if found else "womd"


def _score_argoverse(predictions: Path, paths: list[Path], dataset: str, task: str, map_dir: Path | None, dac: bool,
                     output: Output, bar: bool, per_agent: Path | None, allow_missing: bool,
                     womd_only: dict[str, bool]) -> None:
    """--dataset av1 / av2: `kemp_metrics.score.argoverse.score_argoverse`, its table, JSON and per-agent file."""
    given = [k for k, v in womd_only.items() if v]
    if given:
        raise click.UsageError(f"{', '.join(given)}: WOMD options, not for --dataset {dataset}")
    if dataset == "av1" and (task != "single" or dac):
        raise click.UsageError("--task multi and --dac are for av2 (av1: --map-dir adds the DAC)")
    if dataset == "av2" and map_dir is not None:
        raise click.UsageError("--map-dir is for av1 (av2: --dac reads each scenario's map JSON)")
    from kemp_metrics.score.argoverse import score_argoverse
    from kemp_metrics.score.report import format_table

    with fail_on_error():
        with count_bar(desc="ground truth", unit="scenario", disable=not bar) as update:
            result = score_argoverse(predictions, paths, dataset=dataset, task=task,  # type: ignore[arg-type]
                                     map_dir=map_dir, dac=dac or None, allow_missing=allow_missing,
                                     progress=update)
        _write_reports(result, output, per_agent)
    output.say(format_table(result))
    what = "scored agents" if task == "single" else "scored actors"
    output.say(f"scored {len(result.track_id)} {what} in {len(set(result.scenario_id))} scenarios ({dataset}, "
               f"{'single-agent' if task == 'single' else 'multi-world'}; miss threshold 2 m)")
    if result.missing:
        output.note(f"missing (not scored): {result.missing.describe()}")


def _write_reports(result: Any, output: Output, per_agent: Path | None) -> None:
    from kemp_metrics.score.report import write_per_agent

    output.json(result.to_dict())
    if per_agent is not None:
        write_per_agent(result, per_agent)


if __name__ == "__main__":
    sys.exit(main())
