"""kemp-score --dataset av1 / av2's steps on tiny synthetic ground truth: to compile their kernels ahead
(``kemp-compile``, through `kemp_cli._warm`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from kemp_data.av1.synthetic import write_drivable_raster, write_synthetic_sequences
from kemp_data.av2.synthetic import write_synthetic_split
from kemp_metrics.argoverse.config import Dataset, ForecastingConfig
from kemp_metrics.io.argoverse.ground_truth import Task, iter_argoverse_ground_truth
from kemp_metrics.io.argoverse.predictions import predictions_from_arrays, write_argoverse_parquet
from kemp_metrics.score.argoverse import score_argoverse

__all__ = ["warm_argoverse_scoring"]


def warm_argoverse_scoring(work: Path) -> None:
    """kemp-score --dataset av1 / av2 on tiny synthetic ground truth written under `work` (made where missing):
    AV1 with the DAC of map_files rasters, AV2's single-agent task (also with the DAC of its map polygons) and its
    multi-world task. The predictions (the true futures, six modes) go through a Parquet file as the command reads
    them, so the kernels see the command's very types. A step of kemp-compile (`kemp_cli._warm`)."""
    work.mkdir(parents=True, exist_ok=True)
    av1 = work / "av1"
    write_synthetic_sequences(av1, 1, num_tracks=4)
    maps = work / "av1-maps"
    write_drivable_raster(maps, np.ones((8, 8)))  # drivable at x, y < 8 m
    av2 = work / "av2"
    write_synthetic_split(av2, 1, num_tracks=6)
    runs: list[tuple[Dataset, Path, Task, dict[str, Any]]] = [
        ("av1", av1, "single", {"map_dir": maps}), ("av2", av2, "single", {}), ("av2", av2, "single", {"dac": True}),
        ("av2", av2, "multi", {})]
    for dataset, ground_truth, task, options in runs:
        steps = ForecastingConfig.for_dataset(dataset).num_future_steps
        sids: list[str] = []
        tids: list[str] = []
        futures = []
        for item in iter_argoverse_ground_truth([ground_truth], dataset, task=task):
            xy, _ = item.future(item.scored, steps)
            sids += [item.scenario_id] * len(xy)
            tids += item.scored_names
            futures.append(xy)
        shift = np.arange(6.0)[:, None, None] * 0.5  # six modes apart (a repeated row is refused)
        trajectories = np.concatenate(futures)[:, None] + shift
        path = write_argoverse_parquet(work / f"{dataset}-{task}.parquet", predictions_from_arrays(
            dataset, sids, tids, trajectories, np.full((len(sids), 6), 1 / 6)))
        score_argoverse(path, [ground_truth], dataset=dataset, task=task, **options)
