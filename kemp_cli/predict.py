"""`kemp-predict`: predictions Parquet (kemp-score's format) from checkpoints or the constant-velocity baseline."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal, cast

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    count_bar,
    fail_on_error,
    json_option,
    out_option,
    overwrite_option,
    progress_option,
    quiet_option,
    show_progress,
    threads_option,
    use_threads,
    verbose_option,
    version_option,
)
from kemp_cli._exit import FastExitCommand

ENSEMBLE_FILE = "ensemble.json"  # {"members": [run dirs], "aggregate": "nms"|"cluster", "nms_threshold": m}
_ENSEMBLE_KEYS = ("aggregate", "nms_threshold")


def read_ensemble(folder: Path) -> tuple[list[Path], dict[str, object]]:
    """An ensemble directory's members' checkpoints (each member a run directory relative to it) and the
    settings it asks for (`aggregate`: "nms" or "cluster", `nms_threshold`: metres; each optional)."""
    path = folder / ENSEMBLE_FILE
    try:
        spec = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read it: {e}") from None
    members = spec.get("members") if isinstance(spec, dict) else None
    if not isinstance(members, list) or not members or not all(isinstance(m, str) for m in members):
        raise ValueError(f"{path}: needs \"members\", a list of run directories (relative to {folder})")
    unknown = sorted(set(spec) - {"members", *_ENSEMBLE_KEYS})
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {', '.join(unknown)} (known: members, {', '.join(_ENSEMBLE_KEYS)})")
    settings = {k: spec[k] for k in _ENSEMBLE_KEYS if k in spec}
    if settings.get("aggregate", "nms") not in ("nms", "cluster"):
        raise ValueError(f"{path}: \"aggregate\" must be \"nms\" or \"cluster\", not {settings['aggregate']!r}")
    threshold = settings.get("nms_threshold", 0.0)
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not threshold >= 0:
        raise ValueError(f"{path}: \"nms_threshold\" must be a distance in metres >= 0, not {threshold!r}")
    checkpoints = []
    for m in members:
        if not (folder / m / "last.pt").is_file():
            raise ValueError(f"{path}: member {m!r} has no {folder / m / 'last.pt'}")
        checkpoints.append(folder / m / "last.pt")
    return checkpoints, settings


def split_paths(paths: tuple[Path, ...]) -> tuple[list[Path], list[Path], dict[str, object]]:
    """Checkpoints, shard folders and the settings the ensemble directories ask for: a folder with
    manifest.json is shards, a run directory stands for its last.pt, an ensemble directory (ensemble.json)
    for its members' last.pt, anything else is a checkpoint file."""
    checkpoints, shards = [], []
    asked: dict[str, object] = {}
    for p in paths:
        if p.is_dir() and (p / "manifest.json").is_file():
            shards.append(p)
        elif p.is_dir() and (p / ENSEMBLE_FILE).is_file():
            members, settings = read_ensemble(p)
            checkpoints += members
            for key, value in settings.items():
                if asked.setdefault(key, value) != value:
                    raise ValueError(f"the ensemble directories ask for different {key} ({asked[key]}, {value}); "
                                     f"choose one with --{key.replace('_', '-')}")
        elif p.is_dir() and (p / "last.pt").is_file():
            checkpoints.append(p / "last.pt")
        elif p.is_dir():
            raise ValueError(f"{p}: neither a shard folder (no manifest.json) nor a run directory (no last.pt "
                             f"or {ENSEMBLE_FILE})")
        else:
            checkpoints.append(p)
    if not shards:
        raise ValueError("no shard folder given (a folder with a manifest.json, written by kemp-preprocess)")
    return checkpoints, shards, asked


@click.command(cls=FastExitCommand, context_settings=CONTEXT)
@version_option
@click.argument("paths", nargs=-1, required=True, type=click.Path(path_type=Path), metavar="[CHECKPOINT...] SHARDS...")
@out_option("The predictions Parquet file.")
@click.option("--baseline", type=click.Choice(["constant-velocity"]),
              help="Predict with a baseline instead of checkpoints.")
@click.option("--points", type=click.Choice(["16", "80"]), default="16", show_default=True,
              help="WOMD: 16 points at 2 Hz (track steps 15..90) or 80 at 10 Hz (11..90). Argoverse: always "
                   "every future step.")
@click.option("--keep", type=int, default=6, show_default=True, help="Trajectories kept per agent (K).")
@click.option("--nms-threshold", type=float, default=None,
              help="NMS: suppress candidates closer than this to a kept one (m). [default: an ensemble "
                   "directory's choice, else 2.5]")
@click.option("--nms-distance", type=click.Choice(["final", "max", "mean"]), default="final", show_default=True,
              help="NMS distance between two trajectories: of their final points, or the max / mean pointwise.")
@click.option("--aggregate", type=click.Choice(["nms", "cluster"]), default=None,
              help="How an ensemble's pooled candidates become --keep trajectories: nms keeps the most probable "
                   "ones --nms-threshold apart; cluster starts there and moves each to the probability-weighted "
                   "mean of the candidates nearest it (k-means). [default: an ensemble directory's choice, "
                   "else nms]")
@click.option("--batch-size", type=int, default=64, show_default=True, help="Samples per forward pass.")
@click.option("--device", default="auto", show_default=True, help="auto, cpu, cuda or cuda:N.")
@click.option("--loader-workers", type=click.IntRange(min=0), default=0, show_default=True,
              help="Data-loader processes reading the shards (0: in the main process).")
@threads_option
@overwrite_option()
@json_option("Write the summary (file, samples, rows, modes, points, seconds)")
@progress_option
@quiet_option
@verbose_option
def main(paths: tuple[Path, ...], out: Path, baseline: str | None, points: str, keep: int,
         nms_threshold: float | None,
         nms_distance: Literal["final", "max", "mean"], aggregate: str | None, batch_size: int, device: str,
         loader_workers: int, threads: int, overwrite: bool, json_path: Path | None, progress: bool | None,
         quiet: bool) -> None:
    """Predict every sample of the shard folders with the checkpoints (several: an ensemble, pooled).

    A run directory stands for its last.pt; an ensemble directory (an ensemble.json naming its members' run
    directories and, optionally, its --aggregate and --nms-threshold, as recipes/av1-cpu.sh writes) for all
    its members.

    \b
    Examples:
      kemp-predict runs/kemp-i/last.pt shards/womd-val --out preds.parquet
      kemp-predict runs/a runs/b runs/c shards/womd-val --out ensemble.parquet --aggregate cluster
      kemp-predict --baseline constant-velocity shards/womd-val --out cv.parquet
      kemp-score preds.parquet --ground-truth shards/womd-val
    """
    output = Output(quiet, json_path)
    with fail_on_error():
        checkpoints, shards, asked = split_paths(paths)
        if baseline is not None and checkpoints:
            raise ValueError(f"--baseline takes shard folders only, got checkpoint(s) {checkpoints[0]}")
        if baseline is None and not checkpoints:
            raise ValueError("give checkpoint(s) or --baseline constant-velocity")
        try:
            import torch  # noqa: F401
        except ImportError:
            raise RuntimeError("kemp-predict needs torch, the optional 'model' extra: pip install 'kemp[model]'"
                               ) from None
        from kemp_model.nms import DEFAULT_THRESHOLD_M
        from kemp_model.predict import predict, predict_constant_velocity

        with use_threads(threads), count_bar(desc="predicting", unit="sample",
                                             disable=not show_progress(progress, quiet)) as update:
            if baseline is not None:
                summary = predict_constant_velocity(shards, out, womd_points=int(points), overwrite=overwrite,
                                                    progress=update)
            else:
                how = cast(Literal["nms", "cluster"], aggregate or asked.get("aggregate", "nms"))
                threshold = nms_threshold if nms_threshold is not None else float(
                    cast(float, asked.get("nms_threshold", DEFAULT_THRESHOLD_M)))
                summary = predict(checkpoints, shards, out, keep=keep, threshold_m=threshold,
                                  distance=nms_distance, aggregate=how, womd_points=int(points), batch_size=batch_size,
                                  device=device, num_workers=loader_workers, overwrite=overwrite, progress=update)
        output.json(summary.to_dict())
        output.say(summary.describe())
