"""`kemp-train`: train a KEMP model (or a no-keyframe baseline) on shard folders."""

from __future__ import annotations

import contextlib
import json
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import click

from kemp_cli._common import (
    CONTEXT,
    fail_on_error,
    out_option,
    progress_option,
    quiet_option,
    show_progress,
    threads_option,
    use_threads,
    verbose_option,
    version_option,
)
from kemp_cli._exit import FastExitCommand

VARIANTS = ["KEMP-I-LSTM", "KEMP-I-MLP", "KEMP-S", "LSTM", "MLP"]  # kemp_model.config.VARIANTS (no torch import)


def _need_torch() -> None:
    try:
        import torch  # noqa: F401
    except ImportError:
        raise RuntimeError("kemp-train needs torch, the optional 'model' extra: pip install 'kemp[model]'") from None


def read_config_file(path: Path | None) -> tuple[dict[str, Any], dict[str, Any]]:
    """A JSON file {"model": {...}, "training": {...}} (both optional) → the two dicts."""
    if path is None:
        return {}, {}
    try:
        data = json.loads(Path(path).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict) or set(data) - {"model", "training"}:
        raise ValueError(f"{path}: expected an object with the keys 'model' and/or 'training'")
    model, training = data.get("model", {}), data.get("training", {})
    if not isinstance(model, dict) or not isinstance(training, dict):
        raise ValueError(f"{path}: 'model' and 'training' must be objects")
    return model, training


def _moved_workers(ctx: click.Context, param: click.Parameter, value: int | None) -> None:
    if value is not None:
        raise click.UsageError("kemp-train's data-loader processes are --loader-workers N (-j/--workers means worker "
                               "processes doing a command's work in every kemp command; training has none)", ctx)


@contextlib.contextmanager
def step_bar(max_steps: int, enabled: bool) -> Iterator[tuple[Callable[..., None] | None, Callable[[str], None]]]:
    """(progress callback, line printer): a tqdm bar over the optimizer steps with the loss and samples/s, and
    the log lines printed above it; without a bar, no callback and plain lines."""
    if not enabled:
        yield None, click.echo
        return
    from tqdm import tqdm

    with tqdm(total=max_steps, desc="training", unit="step", file=sys.stderr, dynamic_ncols=True) as bar:

        def update(step: int, total: int, figures: dict[str, float]) -> None:
            bar.update(step - bar.n)  # (a resumed run's first call jumps to its step)
            bar.set_postfix(loss=f"{figures['loss']:.3f}", samples_s=f"{figures['samples/s']:.0f}", refresh=False)

        yield update, lambda line: bar.write(line, file=sys.stdout)


@click.command(cls=FastExitCommand, context_settings=CONTEXT)
@version_option
@click.argument("shards", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option("--val", "val", multiple=True, type=click.Path(path_type=Path),
              help="Validation shard folder (repeatable); validated every --val-every steps and at the end.")
@out_option("Run directory: config.json, log.jsonl, last.pt, checkpoints/.", dest="run_dir", folder=True)
@click.option("--config", "config_file", type=click.Path(path_type=Path),
              help='JSON file {"model": {...}, "training": {...}}; options given here override it.')
@click.option("--variant", type=click.Choice(VARIANTS), help="Model variant [default: KEMP-I-LSTM].")
@click.option("--keyframes", type=int, help="Number of keyframes k (must divide the future steps; 0: no keyframes).")
@click.option("--max-steps", type=int, help="Optimizer steps in all [default: 1000].")
@click.option("--batch-size", type=int, help="Samples per step [default: 32].")
@click.option("--seed", type=int, help="Seed of the weights and the data order [default: 0].")
@click.option("--lr", "learning_rate", type=float, help="Adam learning rate [default: 3e-4].")
@click.option("--loader-workers", "num_workers", type=click.IntRange(min=0),
              help="Data-loader processes reading the shards [default: 0, in the main process].")
@click.option("--workers", "-j", "moved_workers", type=int, hidden=True, expose_value=False, callback=_moved_workers)
@click.option("--val-every", type=int, help="Validate every N steps [default: 1000].")
@click.option("--device", help="auto, cpu, cuda or cuda:N [default: auto].")
@click.option("--resume", is_flag=True,
              help="Continue the run in --out from its last.pt, with its configs (options given here override them).")
@threads_option
@progress_option
@quiet_option
@verbose_option
def main(shards: tuple[Path, ...], val: tuple[Path, ...], run_dir: Path, config_file: Path | None,
         variant: str | None, keyframes: int | None, max_steps: int | None, batch_size: int | None,
         seed: int | None, learning_rate: float | None, num_workers: int | None, val_every: int | None,
         device: str | None, resume: bool, threads: int, progress: bool | None, quiet: bool) -> None:
    """Train on the shard folders SHARDS (kemp-preprocess output) into the run directory --out.

    \b
    Examples:
      kemp-train shards/womd-train --val shards/womd-val --out runs/kemp-i --variant KEMP-I-LSTM --keyframes 4
      kemp-train shards/av2-train --out runs/av2-s --variant KEMP-S --keyframes 6 --max-steps 200000
      kemp-train shards/womd-train --out runs/kemp-i --max-steps 400000 --resume
    """
    with fail_on_error():
        _need_torch()
        from kemp_model.config import TrainConfig
        from kemp_model.train import model_config_for_shards, train

        model, training = {}, {}
        if resume and (run_dir / "config.json").is_file():  # resume from the run's own configs unless overridden
            path = run_dir / "config.json"
            try:
                saved = json.loads(path.read_text())
                model, training = dict(saved["model"]), dict(saved["training"])
            except (ValueError, KeyError, TypeError) as exc:  # empty, truncated, edited
                raise ValueError(f"{path}: not a kemp-train run config ({type(exc).__name__}: {exc}); it cannot be "
                                 "resumed: start a new run (another --out, or delete the folder)") from None
        file_model, file_training = read_config_file(config_file)
        model.update(file_model)
        training.update(file_training)
        for key, value in (("variant", variant), ("num_keyframes", keyframes)):
            if value is not None:
                model[key] = value
        if variant is not None and keyframes is None and "num_keyframes" in model and variant in ("LSTM", "MLP"):
            model["num_keyframes"] = 0  # the baselines have none, whatever the file says for a KEMP variant
        for key, setting in (("max_steps", max_steps), ("batch_size", batch_size), ("seed", seed),
                             ("learning_rate", learning_rate), ("num_workers", num_workers), ("val_every", val_every),
                             ("device", device)):
            if setting is not None:
                training[key] = setting
        model_config = model_config_for_shards(list(shards), **model)
        train_config = TrainConfig.from_dict(training)
        with use_threads(threads), step_bar(train_config.max_steps, show_progress(progress, quiet)) as (bar, echo):
            result = train(list(shards), run_dir, model_config, train_config, val_folders=list(val), resume=resume,
                           echo=None if quiet else echo, on_step=bar)
    if not quiet:
        click.echo(f"checkpoint {result.checkpoint} at step {result.step}")
