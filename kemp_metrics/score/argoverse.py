"""`score_argoverse`: a predictions file + ground truth → the Argoverse metrics (what kemp-score runs).

The predictions are read and validated first (`kemp_metrics.io.argoverse.predictions`); the ground truth
then streams scenario by scenario (`kemp_metrics.io.argoverse.ground_truth`) and only the scored agents'
futures of predicted scenarios are kept (a few hundred bytes each), so memory is bounded by the predictions.
Every predicted agent must be a scored agent of its scenario; every scored agent must be predicted (unless
``allow_missing``, which scores what is there and reports the rest). Reports: `kemp_metrics.score.report`.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from kemp_metrics.argoverse.config import Dataset, ForecastingConfig
from kemp_metrics.argoverse.metrics import (
    DrivablePolygons,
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
from kemp_metrics.io.argoverse.ground_truth import ScoredScenario, Task, iter_argoverse_ground_truth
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
    config, dac = _checked_options(dataset, task, config, map_dir, dac)
    preds = predictions if isinstance(predictions, ArgoversePredictions) else \
        read_argoverse_predictions(predictions, dataset)
    if preds.dataset != dataset:
        raise PredictionError(f"{preds.source}: {preds.dataset} predictions, scoring {dataset}")
    if isinstance(ground_truth_paths, str | os.PathLike):
        ground_truth_paths = [ground_truth_paths]
    gt_items = iter_argoverse_ground_truth(ground_truth_paths, dataset, task=task,
                                           scenario_ids=preds.scenario_ids, with_map=bool(dac and dataset == "av2"))
    matched = _match(preds, gt_items, task, config.num_future_steps, progress)
    if matched.missing and not allow_missing:
        raise PredictionError(f"{preds.source}: no prediction for {matched.missing.describe()} of the ground truth "
                              f"(allow_missing scores what is there)")
    if not matched.row_gt:
        raise PredictionError(f"{preds.source}: no predicted agent is in the ground truth; nothing to score")
    rows = np.array(sorted(matched.row_gt), np.int64)
    gt = GroundTruthFutures(np.stack([matched.row_gt[r][0] for r in rows]),
                            np.stack([matched.row_gt[r][1] for r in rows]))
    scen = preds.agent_scenario[rows]
    metrics: ForecastingMetrics | MultiWorldMetrics
    if task == "single":
        drivable = _drivable(matched, rows, scen, map_dir) if dac else None
        metrics = compute_forecasting_metrics(preds.forecasts(rows), gt, config, drivable=drivable)
    else:
        metrics = compute_multi_world_metrics(_worlds(preds, rows, scen), gt, config)
    return ArgoverseScoreResult(
        dataset=dataset, task=task, metrics=metrics,
        scenario_id=tuple(preds.scenario_ids[s] for s in scen), track_id=tuple(preds.track_ids[r] for r in rows),
        missing=matched.missing, num_ground_truth_scenarios=matched.num_ground_truth,
        predictions_source=preds.source,
    )


def _checked_options(dataset: Dataset, task: Task, config: ForecastingConfig | None,
                     map_dir: str | os.PathLike[str] | None, dac: bool | None) -> tuple[ForecastingConfig, bool]:
    """The config (the dataset's leaderboard values by default) and whether the DAC is computed."""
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
    return config, dac


@dataclass
class _Matched:
    """The predicted agents matched to the ground truth, scenario by scenario.

    row_gt: predicted agent row -> its (F, 2) future and (F,) validity; row_city: its city (raw AV1 / AV2);
    scenario_map: predicted scenario -> its map (raw AV2 with the map) or None; missing: what the ground truth
    requires and nothing predicts.
    """

    row_gt: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    row_city: dict[int, str] = field(default_factory=dict)
    scenario_map: dict[int, object] = field(default_factory=dict)
    missing: MissingReport = field(default_factory=MissingReport)
    num_ground_truth: int = 0


def _match(preds: ArgoversePredictions, gt_items: Iterator[ScoredScenario], task: Task, horizon_steps: int,
           progress: Callable[[int], None] | None) -> _Matched:
    """Stream the ground truth once; raise on a scenario seen twice, a predicted agent that is not scored, or a
    predicted scenario the ground truth lacks."""
    index_of = {sid: i for i, sid in enumerate(preds.scenario_ids)}
    out = _Matched()
    gt_seen: dict[str, str] = {}
    found = np.zeros(len(preds.scenario_ids), np.bool_)
    unknown: list[str] = []
    num_unknown = 0
    missing_agents: list[tuple[str, int | str]] = []
    missing_scenarios: list[str] = []
    for item in gt_items:
        sid = item.scenario_id
        if sid in gt_seen:
            raise GroundTruthError(f"{item.source}: scenario {sid!r} appears twice in the ground truth (also in "
                                   f"{gt_seen[sid]})")
        gt_seen[sid] = item.source
        out.num_ground_truth += 1
        if progress is not None:
            progress(out.num_ground_truth)
        s = index_of.get(sid)
        if s is None:
            missing_scenarios.append(sid)
            continue
        found[s] = True
        scored = item.scored_names
        rows = preds.agents_of(s)
        predicted = {preds.track_ids[r]: r for r in range(rows.start, rows.stop)}
        assert item.tracks is not None  # a wanted scenario comes with its tracks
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
                out.row_gt[r] = (xy[j], valid[j])
                out.row_city[r] = item.city
        out.scenario_map[s] = item.map
    if num_unknown:
        what = ("the single-agent metrics score only the AV1 AGENT / the AV2 focal track" if task == "single"
                else "the multi-world metrics score the focal and SCORED_TRACK tracks")
        raise PredictionError(f"{preds.source}: {num_unknown} predicted agent(s) not scored ({what}): "
                              f"{_listed(unknown, num_unknown)}")
    if not found.all():
        extra = [preds.scenario_ids[i] for i in np.flatnonzero(~found)]
        raise PredictionError(f"{preds.source}: {len(extra)} predicted scenario(s) not in the ground truth: "
                              f"{_listed([repr(s) for s in extra])}")
    out.missing = ArgoverseMissing(tuple(missing_scenarios), tuple(missing_agents))
    return out


def _drivable(matched: _Matched, rows: np.ndarray, scen: np.ndarray,
              map_dir: str | os.PathLike[str] | None) -> DrivableRasters | DrivablePolygons:
    """The drivable areas of the scored agents: AV1's city rasters (map_dir), or AV2's scenario polygons."""
    if map_dir is not None:
        return _rasters(map_dir, [matched.row_city[r] for r in rows])
    order = sorted(matched.scenario_map)
    maps = [matched.scenario_map[s] for s in order]
    if any(m is None for m in maps):
        raise GroundTruthError("the AV2 DAC needs each scenario's map: give raw scenario folders as "
                               "ground truth (shard folders do not hold the drivable areas)")
    return drivable_polygons(maps, np.searchsorted(np.array(order), scen))  # type: ignore[arg-type]


def _worlds(preds: ArgoversePredictions, rows: np.ndarray, scen: np.ndarray) -> WorldForecasts:
    """The multi-world forecasts: each scenario's scored actors share its K worlds and their probabilities."""
    starts = np.flatnonzero(np.r_[True, scen[1:] != scen[:-1]])
    first = rows[starts]
    return WorldForecasts(
        preds.trajectories[rows], np.r_[starts, len(rows)].astype(np.int64),
        None if preds.probabilities is None else preds.probabilities[first], preds.num_modes[first])
