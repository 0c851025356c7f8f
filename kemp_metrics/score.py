"""`score_womd`: predictions file + ground truth → the official WOMD motion metrics (what kemp-score runs).

The predictions are read and validated first (`kemp_metrics.predictions`). The ground truth then streams
scenario by scenario (`kemp_metrics.ground_truth`); each chunk of scenarios is matched to its predictions
(spec §9.3) and evaluated per unit by the metric kernels. Per-unit values depend only on their own
scenario, so chunking changes nothing: all units are put back in the predictions' order and every
sample is pooled at once (`aggregate_units`), the single global computation the server does (spec §7).
Memory is bounded by a chunk of ground truth plus the predictions, never by the whole ground truth.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from kemp_metrics.errors import GroundTruthError, PredictionError
from kemp_metrics.predictions import (
    MAX_LISTED,
    PredictionSet,
    ScenarioMatch,
    listed,
    match_scenario,
    read_predictions,
    to_metric_inputs,
)
from kemp_metrics.womd import (
    MotionMetricsConfig,
    MotionMetricsResult,
    UnitEvaluation,
    aggregate_units,
    evaluate_units,
)

__all__ = ["MissingReport", "ScoreResult", "check_predictions", "score_womd"]

CHUNK_SCENARIOS = 512  # ground-truth scenarios evaluated per kernel call (bounds memory, not the result)


@dataclass(frozen=True)
class MissingReport:
    """What the ground truth requires but the predictions lack.

    scenarios: ground-truth scenario ids with no prediction at all.
    agents: (scenario id, track id) of required agents without a prediction, in predicted scenarios; the track
    id is WOMD's Track.id (int) or, for Argoverse, the dataset's own track id string.
    """

    scenarios: tuple[str, ...] = ()
    agents: tuple[tuple[str, int | str], ...] = ()

    def __bool__(self) -> bool:
        return bool(self.scenarios or self.agents)

    def describe(self) -> str:
        parts = []
        if self.scenarios:
            parts.append(f"{len(self.scenarios)} scenario(s) ({listed([repr(s) for s in self.scenarios])})")
        if self.agents:
            parts.append(f"{len(self.agents)} agent(s) ({listed([f'{s!r} track {t!r}' for s, t in self.agents])})")
        return " and ".join(parts) if parts else "nothing"

    def to_dict(self) -> dict:
        return {
            "num_scenarios": len(self.scenarios),
            "num_agents": len(self.agents),
            "scenarios": list(self.scenarios),
            "agents": [{"scenario_id": s, "track_id": t if isinstance(t, str) else int(t)} for s, t in self.agents],
        }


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
    """What one unit of ground truth (a raw file or a shard folder) gave; small, so it travels back cheaply."""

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

    Pickling it sends only the folder, so every raw file's task stays small and the workers share the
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

    Runs where the ground truth is decoded (this process, or a worker process for each raw file): only the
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

    With worker processes, they are started first, so their start-up overlaps reading the predictions,
    which then reach them as memory-mapped files (`_SharedPredictions`).
    """
    from kemp_metrics.ground_truth import WorkerPool, default_workers, map_ground_truth, resolve_ground_truth

    if isinstance(ground_truth, str | os.PathLike):
        ground_truth = [ground_truth]
    sources_in = resolve_ground_truth(ground_truth)
    n_raw = sum(s.kind == "womd-tfrecord" for s in sources_in)
    n_workers = default_workers(sources_in) if workers is None else max(1, int(workers))
    with contextlib.ExitStack() as stack:
        pool = None
        if n_workers > 1 and n_raw > 1:
            folder = stack.enter_context(tempfile.TemporaryDirectory(prefix="kemp-score-"))
            pool = stack.enter_context(WorkerPool(min(n_workers, n_raw)))  # closed before the folder goes
        preds = predictions if isinstance(predictions, PredictionSet) else read_predictions(predictions)
        if pool is None:
            scorer, wanted = _Scorer(preds, config, evaluate, chunk_scenarios), preds.scenario_ids
        else:
            shared = _SharedPredictions.save(preds, folder)
            scorer, wanted = _Scorer(preds, config, evaluate, chunk_scenarios, shared), shared
        missing, num_gt, total = _merge(preds, map_ground_truth(ground_truth, scorer, scenario_ids=wanted,
                                                                pool=pool), progress)
    return preds, missing, num_gt, total


def _merge(preds: PredictionSet, parts: Iterator[_Partial], progress: Callable[[int], None] | None):  # noqa: ANN202
    sources: dict[str, str] = {}
    total = _Partial()
    for part in parts:
        for sid, src in part.gt:
            if sid in sources:
                raise GroundTruthError(f"{src}: scenario {sid!r} appears twice in the ground truth "
                                       f"(also in {sources[sid]})")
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
