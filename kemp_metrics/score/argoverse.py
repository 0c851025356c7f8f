"""`score_argoverse`: a predictions file + ground truth → the Argoverse metrics (what kemp-score runs).

The predictions are read and validated first (`kemp_metrics.io.argoverse.predictions`); the ground truth
then streams scenario by scenario (`kemp_metrics.io.argoverse.ground_truth`) and only the scored agents'
futures of predicted scenarios are kept (a few hundred bytes each), so memory is bounded by the predictions.
Every predicted agent must be a scored agent of its scenario; every scored agent must be predicted (unless
``allow_missing``, which scores what is there and reports the rest). Reports: `kemp_metrics.score.report`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from kemp_metrics.argoverse.config import Dataset, ForecastingConfig
from kemp_metrics.argoverse.metrics import (
    DrivableRasters,
    ForecastingMetrics,
    GroundTruthFutures,
    MultiWorldMetrics,
    WorldForecasts,
    compute_forecasting_metrics,
    compute_multi_world_metrics,
)
from kemp_metrics.errors import MAX_LISTED, GroundTruthError, PredictionError
from kemp_metrics.errors import listed as _listed
from kemp_metrics.io.argoverse.ground_truth import Task, iter_argoverse_ground_truth
from kemp_metrics.io.argoverse.maps import drivable_polygons, read_drivable_rasters
from kemp_metrics.io.argoverse.predictions import ArgoversePredictions, read_argoverse_predictions
from kemp_metrics.score.missing import MissingReport

__all__ = ["ArgoverseMissing", "ArgoverseScoreResult", "score_argoverse"]

# One report of what is missing for every dataset (Argoverse track ids are strings).
ArgoverseMissing = MissingReport


@dataclass(frozen=True, eq=False)
class ArgoverseScoreResult:
    """The metrics and what is needed to report them per agent.

    metrics: `ForecastingMetrics` (task "single") or `MultiWorldMetrics` (task "multi").
    scenario_id, track_id: (U,) the scored agents, in the metrics' row order (sorted by scenario, track).
    """

    dataset: Dataset
    task: Task
    metrics: ForecastingMetrics | MultiWorldMetrics
    scenario_id: tuple[str, ...]
    track_id: tuple[str, ...]
    missing: ArgoverseMissing
    num_ground_truth_scenarios: int
    predictions_source: str

    def to_dict(self) -> dict:
        out = self.metrics.to_dict()
        if self.missing:
            out["missing"] = self.missing.to_dict()
        return out


# ------------------------------------------------------------------------------------------------
# Scoring
# ------------------------------------------------------------------------------------------------
def _rasters(map_dir: str | os.PathLike[str], cities: list[str]) -> DrivableRasters:
    names = sorted(set(cities))
    if "" in names:
        raise GroundTruthError("the DAC needs each sequence's city: give the raw AV1 CSVs as ground truth "
                               "(shard folders do not record the city)")
    return read_drivable_rasters(map_dir, cities)


def score_argoverse(
    predictions: str | os.PathLike[str] | ArgoversePredictions,
    ground_truth_paths: Sequence[str | os.PathLike[str]] | str | os.PathLike[str],
    *,
    dataset: Dataset,
    task: Task = "single",
    config: ForecastingConfig | None = None,
    map_dir: str | os.PathLike[str] | None = None,
    dac: bool | None = None,
    allow_missing: bool = False,
    progress: Callable[[int], None] | None = None,
) -> ArgoverseScoreResult:
    """Score Argoverse predictions against the ground truth.

    predictions: the project's Parquet or an AV2 ChallengeSubmission (`read_argoverse_predictions`), or
        already-read `ArgoversePredictions`.
    ground_truth_paths: shard folders, raw files or raw folders (`ground_truth.py`).
    dataset: "av1" or "av2". task: "single" (AV1; AV2 single-agent) or "multi" (AV2 multi-world).
    config: default `ForecastingConfig.for_dataset(dataset)` (K = 6 and 1, miss threshold 2 m).
    map_dir: AV1 only, the release's ``map_files`` folder: the DAC from its drivable-area rasters.
    dac: AV2: compute the DAC from each scenario's drivable-area polygons (raw scenario folders only; not an
        official AV2 metric). Default: AV1 with a map_dir, AV2 no.
    allow_missing: score what is predicted when scenarios or scored agents have no prediction (reported in
        ``missing``); otherwise that is an error.
    progress: called with the number of ground-truth scenarios seen so far.
    """
    if dataset not in ("av1", "av2"):
        raise PredictionError(f"dataset must be 'av1' or 'av2', not {dataset!r}")
    config = config or ForecastingConfig.for_dataset(dataset)
    if config.dataset != dataset:
        raise PredictionError(f"config is for {config.dataset}, scoring {dataset}")
    if dac is None:
        dac = dataset == "av1" and map_dir is not None
    if dac and dataset == "av1" and map_dir is None:
        raise GroundTruthError("the AV1 DAC needs the drivable-area rasters: give map_dir (the release's map_files)")
    if dataset == "av2" and map_dir is not None:
        raise GroundTruthError("map_dir is for AV1; the AV2 DAC reads each scenario's map JSON (dac=True)")
    if dac and task == "multi":
        raise GroundTruthError("the DAC is defined for the single-agent task only")
    preds = predictions if isinstance(predictions, ArgoversePredictions) else \
        read_argoverse_predictions(predictions, dataset)
    if preds.dataset != dataset:
        raise PredictionError(f"{preds.source}: {preds.dataset} predictions, scoring {dataset}")
    horizon_steps = config.num_future_steps
    index_of = {sid: i for i, sid in enumerate(preds.scenario_ids)}

    gt_seen: dict[str, str] = {}
    found = np.zeros(len(preds.scenario_ids), np.bool_)
    row_gt: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    row_city: dict[int, str] = {}
    scenario_map: dict[int, object] = {}
    unknown: list[str] = []
    num_unknown = 0
    missing_agents: list[tuple[str, str]] = []
    missing_scenarios: list[str] = []
    n_seen = 0
    gt_items = iter_argoverse_ground_truth(ground_truth_paths, dataset, task=task,
                                           scenario_ids=preds.scenario_ids, with_map=bool(dac and dataset == "av2"))
    for item in gt_items:
        sid = item.scenario_id
        if sid in gt_seen:
            raise GroundTruthError(f"{item.source}: scenario {sid!r} appears twice in the ground truth (also in "
                                   f"{gt_seen[sid]})")
        gt_seen[sid] = item.source
        n_seen += 1
        if progress is not None:
            progress(n_seen)
        s = index_of.get(sid)
        if s is None:
            missing_scenarios.append(sid)
            continue
        found[s] = True
        scored = item.scored_names
        rows = preds.agents_of(s)
        predicted = {preds.track_ids[r]: r for r in range(rows.start, rows.stop)}
        names = item.tracks.track_name
        for tid in predicted:
            if tid not in scored:
                num_unknown += 1
                if len(unknown) < MAX_LISTED:
                    role = "is not scored" if tid in names else "is not a track of the scenario"
                    unknown.append(f"{sid!r} track {tid!r} ({role})")
        missing_agents.extend((sid, t) for t in scored if t not in predicted)
        xy, valid = item.future(item.scored, horizon_steps)  # also fails on a test split (no future)
        for j, t in enumerate(scored):
            r = predicted.get(t)
            if r is not None:
                row_gt[r] = (xy[j], valid[j])
                row_city[r] = item.city
        scenario_map[s] = item.map
    if num_unknown:
        what = ("the single-agent metrics score only the AV1 AGENT / the AV2 focal track" if task == "single"
                else "the multi-world metrics score the focal and SCORED_TRACK tracks")
        raise PredictionError(f"{preds.source}: {num_unknown} predicted agent(s) not scored ({what}): "
                              f"{_listed(unknown, num_unknown)}")
    if not found.all():
        extra = [preds.scenario_ids[i] for i in np.flatnonzero(~found)]
        raise PredictionError(f"{preds.source}: {len(extra)} predicted scenario(s) not in the ground truth: "
                              f"{_listed([repr(s) for s in extra])}")
    missing = ArgoverseMissing(tuple(missing_scenarios), tuple(missing_agents))
    if missing and not allow_missing:
        raise PredictionError(f"{preds.source}: no prediction for {missing.describe()} of the ground truth "
                              f"(allow_missing scores what is there)")
    if not row_gt:
        raise PredictionError(f"{preds.source}: no predicted agent is in the ground truth; nothing to score")
    rows = np.array(sorted(row_gt), np.int64)
    gt = GroundTruthFutures(np.stack([row_gt[r][0] for r in rows]), np.stack([row_gt[r][1] for r in rows]))
    scen = preds.agent_scenario[rows]
    if task == "single":
        drivable = None
        if dac and dataset == "av1":
            drivable = _rasters(map_dir, [row_city[r] for r in rows])
        elif dac:
            order = sorted(scenario_map)
            if any(scenario_map[s] is None for s in order):
                raise GroundTruthError("the AV2 DAC needs each scenario's map: give raw scenario folders as "
                                       "ground truth (shard folders do not hold the drivable areas)")
            drivable = drivable_polygons([scenario_map[s] for s in order], np.searchsorted(np.array(order), scen))
        metrics: ForecastingMetrics | MultiWorldMetrics = compute_forecasting_metrics(
            preds.forecasts(rows), gt, config, drivable=drivable)
    else:
        starts = np.flatnonzero(np.r_[True, scen[1:] != scen[:-1]])
        first = rows[starts]
        worlds = WorldForecasts(
            preds.trajectories[rows], np.r_[starts, len(rows)].astype(np.int64),
            None if preds.probabilities is None else preds.probabilities[first], preds.num_modes[first])
        metrics = compute_multi_world_metrics(worlds, gt, config)
    return ArgoverseScoreResult(
        dataset=dataset, task=task, metrics=metrics,
        scenario_id=tuple(preds.scenario_ids[s] for s in scen), track_id=tuple(preds.track_ids[r] for r in rows),
        missing=missing, num_ground_truth_scenarios=n_seen, predictions_source=preds.source,
    )
