"""`score_womd`: predictions file + ground truth → the official WOMD motion metrics (what kemp-score runs).

The predictions are read and validated first (`kemp_metrics.io.womd.predictions`). The ground truth then
streams scenario by scenario (`kemp_metrics.io.womd.ground_truth`); each chunk of scenarios is matched to
its predictions (spec §9.3) and evaluated per unit by the metric kernels. Per-unit values depend only on
their own scenario, so chunking changes nothing: all units are put back in the predictions' order and every
sample is pooled at once (`aggregate_units`), the single global computation the server does (spec §7).
Memory is bounded by a chunk of ground truth plus the predictions, never by the whole ground truth.
Reports: `kemp_metrics.score.report`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import tempfile
from collections.abc import Callable, Collection, Container, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from kemp_data.io.pool import WorkerProcesses
from kemp_data.shards.tracks import ScenarioTracks
from kemp_metrics.errors import MAX_LISTED, GroundTruthError, PredictionError, listed
from kemp_metrics.io.sources import decode_workers
from kemp_metrics.io.womd.ground_truth import map_ground_truth, raw_files, resolve_ground_truth, womd_workers
from kemp_metrics.io.womd.predictions import PredictionSet, read_predictions
from kemp_metrics.score.missing import MissingReport
from kemp_metrics.score.workers import PRELOAD, start_server_now
from kemp_metrics.womd import (
    GroundTruth,
    MotionMetricsConfig,
    MotionMetricsResult,
    Predictions,
    UnitEvaluation,
    aggregate_units,
    evaluate_units,
)

__all__ = ["MissingReport", "ScenarioMatch", "ScoreResult", "check_predictions", "match_scenario", "score_womd",
           "to_metric_inputs"]

CHUNK_SCENARIOS = 512  # ground-truth scenarios evaluated per kernel call (bounds memory, not the result)


@dataclass(frozen=True, eq=False)
class ScoreResult:
    """The metrics plus what is needed to report them per agent.

    metrics: the breakdowns and the leaderboard summary (`MotionMetricsResult`).
    evaluation: per-unit values in the predictions' unit order (`UnitEvaluation`); its
        ``per_object.scenario_index`` indexes ``scenario_ids``.
    scenario_ids: (S,) the predicted scenarios, sorted. track_id: (U, N) each unit's agents.
    num_modes: (U,) int64. difficulty: (U,) int8, the highest RequiredPrediction difficulty of the unit's agents.
    missing: what was not predicted (only ever non-empty with ``allow_missing``).
    num_ground_truth_scenarios: scenarios seen in the ground truth.
    """

    metrics: MotionMetricsResult
    evaluation: UnitEvaluation
    kind: str
    scenario_ids: tuple[str, ...]
    track_id: np.ndarray
    num_modes: np.ndarray
    difficulty: np.ndarray
    missing: MissingReport
    num_ground_truth_scenarios: int
    predictions_source: str

    def to_dict(self) -> dict:
        """The JSON report: {"dataset", "metrics": [breakdowns with objects], "summary"} (+ "missing")."""
        out = self.metrics.to_dict()
        if self.missing:
            out["missing"] = self.missing.to_dict()
        return out


def _difficulty(match: ScenarioMatch) -> np.ndarray:
    tracks = match.tracks
    ttp = np.asarray(tracks.tracks_to_predict, dtype=np.int64)
    diff = np.asarray(tracks.difficulty, dtype=np.int8)
    level = np.zeros(len(tracks.track_id), np.int8)
    level[ttp] = diff
    return level[match.track_index].max(axis=1)


@dataclass
class _Partial:
    """What one unit of ground truth (a raw file, a span of one, or a shard folder) gave; small, so it travels
    back cheaply."""

    gt: list[tuple[str, str]] = field(default_factory=list)  # (scenario id, source) of every GT scenario
    found: list[int] = field(default_factory=list)  # predicted scenarios found
    unknown: list[str] = field(default_factory=list)  # a few "'scenario' track id" not in tracks_to_predict
    num_unknown: int = 0
    missing_agents: list[tuple[str, int]] = field(default_factory=list)
    parts: list[UnitEvaluation] = field(default_factory=list)
    unit_index: list[np.ndarray] = field(default_factory=list)
    difficulty: list[np.ndarray] = field(default_factory=list)


_ARRAYS = ("unit_scenario", "track_id", "trajectories", "scores", "num_modes")
_LOADED: dict[str, tuple[PredictionSet, dict[str, int]]] = {}  # per process: mapped predictions, id -> index


class _SharedPredictions:
    """A PredictionSet saved as .npy files in a folder, memory-mapped by the worker processes.

    Pickling it sends only the folder, so every task stays small and the workers share the
    predictions' pages instead of each holding a copy. It is also the workers' scenario filter (``in``).
    """

    def __init__(self, folder: str) -> None:
        self.folder = folder

    @staticmethod
    def save(preds: PredictionSet, folder: str) -> _SharedPredictions:
        for name in _ARRAYS:
            np.save(os.path.join(folder, f"{name}.npy"), getattr(preds, name))
        np.save(os.path.join(folder, "scenario_ids.npy"), np.array(preds.scenario_ids, dtype=str))
        with open(os.path.join(folder, "meta.json"), "w") as f:
            json.dump({"source": preds.source, "kind": preds.kind}, f)
        return _SharedPredictions(folder)

    def trajectories(self) -> np.ndarray:
        """The saved trajectories, memory-mapped (read-only)."""
        return np.load(os.path.join(self.folder, "trajectories.npy"), mmap_mode="r")

    def load(self) -> tuple[PredictionSet, dict[str, int]]:
        if self.folder not in _LOADED:
            with open(os.path.join(self.folder, "meta.json")) as f:
                meta = json.load(f)
            arrays = {n: np.load(os.path.join(self.folder, f"{n}.npy"), mmap_mode="r") for n in _ARRAYS}
            ids = tuple(np.load(os.path.join(self.folder, "scenario_ids.npy")).tolist())
            _LOADED.clear()  # one scoring run at a time per worker
            preds = PredictionSet(source=meta["source"], kind=meta["kind"], scenario_ids=ids, **arrays)
            _LOADED[self.folder] = (preds, {sid: i for i, sid in enumerate(ids)})
        return _LOADED[self.folder]

    def __contains__(self, scenario_id: object) -> bool:
        return scenario_id in self.load()[1]


class _Scorer:
    """Matches a stream of ground-truth scenarios to the predictions and evaluates them per unit, in chunks.

    Runs where the ground truth is decoded (this process, or a worker process per task): only the
    per-unit values come back. Evaluation stops as soon as an agent not in tracks_to_predict is seen (the
    result is an error anyway); matching goes on to count the problems. Pickled (for a worker), it carries
    the `_SharedPredictions` handle only.
    """

    def __init__(self, preds: PredictionSet, config: MotionMetricsConfig, evaluate: bool, chunk_scenarios: int,
                 shared: _SharedPredictions | None = None):
        self._preds, self.shared = preds, shared
        self._code_of: dict[str, int] | None = None
        self.config, self.evaluate, self.chunk_scenarios = config, evaluate, chunk_scenarios

    def __getstate__(self) -> dict:
        if self.shared is None:
            return self.__dict__
        return {**self.__dict__, "_preds": None, "_code_of": None}

    @property
    def preds(self) -> PredictionSet:
        if self._preds is None:
            self._preds, self._code_of = self.shared.load()
        return self._preds

    @property
    def code_of(self) -> dict[str, int]:
        if self._code_of is None:
            if self.shared is not None and self._preds is None:
                self._preds, self._code_of = self.shared.load()
            else:
                self._code_of = {sid: i for i, sid in enumerate(self.preds.scenario_ids)}
        return self._code_of

    def __call__(self, items: Iterator) -> _Partial:
        preds, code_of = self.preds, self.code_of
        part = _Partial()
        seen: set[str] = set()
        buffer: list[ScenarioMatch] = []
        for item in items:
            sid = item.scenario_id
            if sid in seen:
                raise GroundTruthError(f"{item.source}: scenario {sid!r} appears twice in the ground truth")
            seen.add(sid)
            part.gt.append((sid, item.source))
            s = code_of.get(sid)
            if s is None:
                continue
            part.found.append(s)
            match, extra = match_scenario(preds, s, item.tracks)
            if extra:
                part.num_unknown += len(extra)
                part.unknown.extend(f"{sid!r} track {t}" for t in extra[: max(0, MAX_LISTED - len(part.unknown))])
            part.missing_agents.extend((sid, int(t)) for t in match.missing)
            if self.evaluate and not part.num_unknown:
                buffer.append(match)
                if len(buffer) >= self.chunk_scenarios:
                    self._evaluate(buffer, part)
                    buffer = []
        if buffer and self.evaluate and not part.num_unknown:
            self._evaluate(buffer, part)
        return part

    def _evaluate(self, matches: list[ScenarioMatch], part: _Partial) -> None:
        gt, chunk_preds, unit_index = to_metric_inputs(self.preds, matches, self.config.num_track_steps)
        ev = evaluate_units(gt, chunk_preds, self.config)
        part.parts.append(ev.with_scenario_index(self.preds.unit_scenario[unit_index]))
        part.unit_index.append(unit_index)
        part.difficulty.append(np.concatenate([_difficulty(m) for m in matches]))


def _run(
    predictions: str | os.PathLike[str] | PredictionSet,
    ground_truth: Sequence[str | os.PathLike[str]],
    config: MotionMetricsConfig,
    *,
    evaluate: bool,
    workers: int | None,
    chunk_scenarios: int,
    progress: Callable[[int], None] | None,
) -> tuple[PredictionSet, MissingReport, int, _Partial]:
    """Read the predictions, match (and evaluate) every ground-truth scenario; raise on unknown agents or
    scenarios. Returns the predictions, what is missing, the number of ground-truth scenarios and the merged
    partial results (the caller decides whether missing is an error).

    With worker processes, their fork server is started first (kemp-score starts it earlier still:
    `kemp_metrics.score.workers`), so that it gets ready while the predictions are read; the workers forked
    from it then get the predictions as memory-mapped files (`_SharedPredictions`).
    """
    if isinstance(ground_truth, str | os.PathLike):
        ground_truth = [ground_truth]
    n_workers = decode_workers(raw_files(resolve_ground_truth(ground_truth)), workers)
    if n_workers > 1:
        start_server_now()
    with contextlib.ExitStack() as stack:
        preds = predictions if isinstance(predictions, PredictionSet) else read_predictions(predictions)
        pool: WorkerProcesses | None = None
        if n_workers > 1:
            folder = stack.enter_context(tempfile.TemporaryDirectory(prefix="kemp-score-"))
            pool = stack.enter_context(womd_workers(n_workers, PRELOAD))  # closed before the folder goes
        wanted: Collection[str] | Container[str]
        if pool is None:
            scorer, wanted = _Scorer(preds, config, evaluate, chunk_scenarios), preds.scenario_ids
        else:
            shared = _SharedPredictions.save(preds, folder)
            if not isinstance(predictions, PredictionSet):
                # The workers match and evaluate the raw files from the saved files: this process keeps the
                # points (most of the predictions' memory: 152 MB of 44,100 scenarios' 161) only as a mapping
                # of them, read here only for the scenarios of shard folders (consumed in this process).
                preds = dataclasses.replace(preds, trajectories=shared.trajectories())
            scorer, wanted = _Scorer(preds, config, evaluate, chunk_scenarios, shared), shared
        parts = map_ground_truth(ground_truth, scorer, scenario_ids=wanted, pool=pool)
        if pool is not None and evaluate:
            parts = _aggregating_early(parts, config)
        missing, num_gt, total = _merge(preds, parts, progress)
    return preds, missing, num_gt, total


def _aggregating_early(parts: Iterator[_Partial], config: MotionMetricsConfig) -> Iterator[_Partial]:
    """The parts as they come; the first one with units is also aggregated once, its result thrown away, so
    that this process loads the aggregation's numba kernels (once per process) while the workers are still
    decoding, instead of after the last part, when it is all that is left to do."""
    warmed = False
    for part in parts:
        if not warmed and part.parts:
            aggregate_units(part.parts[0], config)
            warmed = True
        yield part


def _merge(preds: PredictionSet, parts: Iterator[_Partial], progress: Callable[[int], None] | None):
    sources: dict[str, str] = {}
    total = _Partial()
    for part in parts:
        for sid, src in part.gt:
            if sid in sources:  # (two spans of one file: the same words as one file read whole)
                also = "" if sources[sid] == src else f" (also in {sources[sid]})"
                raise GroundTruthError(f"{src}: scenario {sid!r} appears twice in the ground truth{also}")
            sources[sid] = src
        total.found += part.found
        total.unknown += part.unknown[: max(0, MAX_LISTED - len(total.unknown))]
        total.num_unknown += part.num_unknown
        total.missing_agents += part.missing_agents
        total.parts += part.parts
        total.unit_index += part.unit_index
        total.difficulty += part.difficulty
        if progress is not None:
            progress(len(sources))
    if total.num_unknown:
        raise PredictionError(
            f"{preds.source}: predictions for {total.num_unknown} agent(s) not in tracks_to_predict "
            f"({listed(total.unknown, total.num_unknown)})"
        )
    found = set(total.found)
    if len(found) < preds.num_scenarios:
        absent = [sid for s, sid in enumerate(preds.scenario_ids) if s not in found]
        raise PredictionError(
            f"{preds.source}: {len(absent)} predicted scenario(s) are not in the ground truth "
            f"({listed([repr(s) for s in absent])}); check --ground-truth"
        )
    predicted = set(preds.scenario_ids)
    missing = MissingReport(tuple(sid for sid in sources if sid not in predicted), tuple(total.missing_agents))
    return missing, len(sources), total


def _raise_missing(preds: PredictionSet, missing: MissingReport) -> None:
    raise PredictionError(
        f"{preds.source}: predictions are missing for {missing.describe()}; "
        f"allow_missing (--allow-missing) scores what is present and reports what is missing"
    )


def check_predictions(
    predictions: str | os.PathLike[str] | PredictionSet,
    ground_truth: Sequence[str | os.PathLike[str]],
    *,
    allow_missing: bool = False,
    workers: int | None = 1,
) -> MissingReport:
    """Check predictions against the ground truth's tracks_to_predict without scoring (spec §9.3).

    Works on any split, the test set included (no future is needed). Raises a PredictionError for agents
    not in tracks_to_predict, scenarios not in the ground truth, and (unless allow_missing) anything missing.
    """
    preds, missing, _, _ = _run(predictions, ground_truth, MotionMetricsConfig(), evaluate=False,
                                workers=workers, chunk_scenarios=CHUNK_SCENARIOS, progress=None)
    if missing and not allow_missing:
        _raise_missing(preds, missing)
    return missing


def score_womd(
    predictions: str | os.PathLike[str] | PredictionSet,
    ground_truth: Sequence[str | os.PathLike[str]],
    *,
    config: MotionMetricsConfig | None = None,
    allow_missing: bool = False,
    workers: int | None = 1,
    chunk_scenarios: int = CHUNK_SCENARIOS,
    progress: Callable[[int], None] | None = None,
) -> ScoreResult:
    """Score WOMD predictions against the ground truth with the official metrics (spec §3–§7).

    predictions: a Parquet file/folder, a serialized MotionChallengeSubmission, a .tar.gz of them, or
        an already read `PredictionSet`.
    ground_truth: raw WOMD Scenario TFRecord files or folders, and/or kemp-preprocess shard folders.
    allow_missing: score what is present when scenarios or tracks_to_predict agents have no prediction
        (reported in ``ScoreResult.missing``) instead of raising.
    workers: processes decoding and evaluating raw TFRecord files (1: this process; None: one per core for
        large inputs; with more than 1, a calling script needs the ``if __name__ == "__main__":`` guard).
    chunk_scenarios: scenarios per kernel call; changes memory, never the result.
    """
    cfg = config or MotionMetricsConfig()
    if not isinstance(cfg, MotionMetricsConfig):
        raise TypeError(f"config must be a MotionMetricsConfig, got {type(cfg).__name__}")
    if chunk_scenarios < 1:
        raise ValueError("chunk_scenarios must be >= 1")
    preds, missing, num_gt, total = _run(predictions, ground_truth, cfg, evaluate=True, workers=workers,
                                         chunk_scenarios=chunk_scenarios, progress=progress)
    if missing and not allow_missing:
        _raise_missing(preds, missing)
    unit_index = np.concatenate(total.unit_index)
    if unit_index.size != preds.num_units:  # every predicted scenario was matched above
        raise AssertionError(f"scored {unit_index.size} of {preds.num_units} units")
    # Back to the predictions' unit order: the pooled means then never depend on the ground truth's order.
    order = np.argsort(unit_index, kind="stable")
    evaluation = UnitEvaluation.concatenate(total.parts).take(order)
    difficulty = np.concatenate(total.difficulty)[order]
    return ScoreResult(
        metrics=aggregate_units(evaluation, cfg),
        evaluation=evaluation,
        kind=preds.kind,
        scenario_ids=preds.scenario_ids,
        track_id=preds.track_id,
        num_modes=preds.num_modes,
        difficulty=difficulty,
        missing=missing,
        num_ground_truth_scenarios=num_gt,
        predictions_source=preds.source,
    )


# ------------------------------------------------------------------------------------------------
# Matching to the ground truth (spec §9.3)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ScenarioMatch:
    """The predicted units of one scenario matched to its ScenarioTracks.

    scenario_index: into PredictionSet.scenario_ids. units: the scenario's units (a slice).
    track_index: (n_units, N) int64 rows of each agent in ``tracks``.
    missing: Track.ids in tracks_to_predict that no unit predicts (marginal), or the scenario's
        tracks_to_predict when its joint prediction is missing.
    """

    scenario_index: int
    tracks: ScenarioTracks
    units: slice
    track_index: np.ndarray
    missing: tuple[int, ...]


def match_scenario(preds: PredictionSet, scenario_index: int, tracks) -> tuple[ScenarioMatch, list[int]]:
    """Match one scenario's units to its tracks. Returns the match and the predicted ids that are not in
    tracks_to_predict (the caller reports them: an error whatever ``allow_missing`` says)."""
    units = preds.units_of(scenario_index)
    ids = preds.track_id[units]  # (n, N)
    ttp_ids = tracks.track_id[tracks.tracks_to_predict].astype(np.int64)
    order = np.argsort(tracks.track_id, kind="stable")
    sorted_ids = tracks.track_id[order]
    pos = np.clip(np.searchsorted(sorted_ids, ids), 0, max(len(sorted_ids) - 1, 0))
    found = (sorted_ids[pos] == ids) if len(sorted_ids) else np.zeros(ids.shape, bool)
    in_ttp = np.isin(ids, ttp_ids) & found
    unknown = sorted(set(ids[~in_ttp].tolist()))
    track_index = order[pos] if len(sorted_ids) else np.zeros(ids.shape, np.int64)
    # §9.3: the predicted ids must equal the ids in tracks_to_predict (a joint unit holds all of them).
    missing = tuple(sorted(set(ttp_ids.tolist()) - set(ids.ravel().tolist())))
    return ScenarioMatch(scenario_index, tracks, units, track_index.astype(np.int64), missing), unknown


def _finite_states(tracks) -> np.ndarray:
    """(A, T, 7) states (as stored: float64 or float32) with non-finite values at invalid steps replaced by 0.

    Invalid steps are never scored except as box sizes for overlap, where a NaN size (no intersection in the
    official code) and a zero size (no intersection here) agree.
    """
    # The official op takes its ground truth as a float32 tensor; the tables keep float64 (Argoverse scores in
    # float64, as av2 does), so WOMD rounds here, to the op's own precision.
    states = tracks.states.astype(np.float32)
    if np.isfinite(states).all():
        return states
    bad = ~np.isfinite(states)
    if (bad & tracks.valid[:, :, None]).any():
        raise GroundTruthError(f"scenario {tracks.scenario_id}: non-finite state at a valid step")
    return np.where(bad, np.float32(0), states)


def to_metric_inputs(preds: PredictionSet, matches: Sequence[ScenarioMatch], num_track_steps: int = 91):
    """Pool matched scenarios into the metrics' `GroundTruth` and `Predictions`.

    Returns (gt, predictions, unit_index): unit_index (U',) are the PredictionSet units, in the pooled order.
    Every track of every scenario is kept (the overlap rate checks all objects valid at the current step).
    """
    if not matches:
        raise PredictionError("to_metric_inputs needs at least one matched scenario")
    for m in matches:
        t = m.tracks.states.shape[1]
        if t != num_track_steps:
            raise GroundTruthError(
                f"scenario {m.tracks.scenario_id}: tracks have {t} steps, scoring needs {num_track_steps} "
                f"(the test split has no future to score against)"
            )
    counts = np.array([len(m.tracks.track_id) for m in matches], dtype=np.int64)
    offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
    gt = GroundTruth(
        states=np.concatenate([_finite_states(m.tracks) for m in matches]),
        valid=np.concatenate([m.tracks.valid for m in matches]),
        object_id=np.concatenate([m.tracks.track_id for m in matches]).astype(np.int64),
        object_type=np.concatenate([m.tracks.object_type for m in matches]).astype(np.int64),
        scenario_offsets=offsets,
        scenario_id=tuple(m.tracks.scenario_id for m in matches),
    )
    unit_index = np.concatenate([np.arange(m.units.start, m.units.stop) for m in matches]).astype(np.int64)
    track_index = np.concatenate([m.track_index + off for m, off in zip(matches, offsets[:-1], strict=True)])
    predictions = Predictions(
        trajectories=preds.trajectories[unit_index],
        scores=preds.scores[unit_index],
        track_index=track_index,
        num_modes=preds.num_modes[unit_index],
    )
    return gt, predictions, unit_index
