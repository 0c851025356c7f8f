"""The scored futures of Argoverse scenarios, from raw files or from shard folders.

A ground-truth path is one of:

- a shard folder written by ``kemp-preprocess av1|av2`` (it has a ``manifest.json``): its per-scenario tracks
  tables, read with `kemp_data.shards.tracks.iter_scenario_tracks`;
- AV1: a forecasting CSV or a folder of them (`kemp_data.av1.read_av1_file`, the AGENT as the target);
- AV2: a scenario parquet, a scenario folder, or a split folder of scenario folders
  (`kemp_data.av2.parse_scenario_parquet` + `scene_from_scenario`; the map JSON only when DAC is asked for).

Raw scenes are reduced with `ScenarioTracks.from_scene`, exactly what the converter stores beside each shard,
so both routes give identical numbers (the tables keep float64 positions, as the raw files do).

Scored agents: the AV1 AGENT / AV2 focal track (single-agent), or the AV2 focal track plus every
SCORED_TRACK (multi-world; a shard folder must then have been converted with ``--targets scored``). In a
shard table they are the first / all of ``tracks_to_predict``, in that order.
"""

from __future__ import annotations

import os
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import numpy as np

from kemp_data.av1 import PATTERNS as AV1_PATTERNS
from kemp_data.av1 import Av1FormatError, read_av1_file
from kemp_data.av2 import PATTERNS as AV2_PATTERNS
from kemp_data.av2 import (
    Av2FormatError,
    Av2MapError,
    find_map_json,
    parse_scenario_parquet,
    read_map_json,
    scene_from_scenario,
)
from kemp_data.scene import SceneError
from kemp_data.shards.reader import ShardError, read_manifest
from kemp_data.shards.tracks import ScenarioTracks, iter_scenario_tracks
from kemp_metrics.argoverse.config import AV1_FUTURE_STEPS, AV2_FUTURE_STEPS, Dataset
from kemp_metrics.errors import GroundTruthError
from kemp_metrics.io.sources import expand_sources

if TYPE_CHECKING:
    from kemp_data.scene import MapFeatures

__all__ = ["GroundTruthSource", "ScoredScenario", "Task", "iter_argoverse_ground_truth",
           "resolve_argoverse_ground_truth"]

Task = Literal["single", "multi"]


@dataclass(frozen=True)
class GroundTruthSource:
    path: Path
    kind: Literal["shards", "av1-csv", "av2-scenario"]

    def scenario_id_from_name(self) -> str | None:
        """The scenario id the file name implies (AV1: the CSV stem; AV2: scenario_<id>.parquet), or None."""
        if self.kind == "av1-csv":
            return self.path.stem
        if self.kind == "av2-scenario":
            return self.path.stem.split("_")[-1]
        return None


@dataclass(frozen=True, eq=False)
class ScoredScenario:
    """One ground-truth scenario. ``tracks`` is None when the scenario was not requested.

    scored: (N,) rows of ``tracks`` that are scored, in order (single-agent: one row).
    city: the AV1/AV2 city (raw files only; "" from shards). map: the AV2 map (raw files with the map only).
    """

    scenario_id: str
    source: str
    tracks: ScenarioTracks | None
    scored: np.ndarray
    city: str = ""
    map: MapFeatures | None = None

    def _requested_tracks(self) -> ScenarioTracks:
        if self.tracks is None:
            raise GroundTruthError(f"{self.source}: scenario {self.scenario_id} was not requested: its tracks "
                                   f"were not read")
        return self.tracks

    @property
    def scored_names(self) -> tuple[str, ...]:
        tracks = self._requested_tracks()
        return tuple(tracks.track_name[i] for i in self.scored)

    def future(self, rows: np.ndarray, num_steps: int) -> tuple[np.ndarray, np.ndarray]:
        """(N, F, 2) float64 world-frame future x, y of the given track rows and their (N, F) validity."""
        tr = self._requested_tracks()
        start = tr.current_index + 1
        if tr.states.shape[1] < start + num_steps:
            raise GroundTruthError(f"{self.source}: scenario {self.scenario_id} has {tr.states.shape[1]} steps, no "
                                   f"{num_steps}-step future after step {tr.current_index} (a test split?)")
        xy = tr.states[rows, start : start + num_steps, :2].astype(np.float64)
        valid = tr.valid[rows, start : start + num_steps]
        return np.where(valid[..., None], xy, 0.0), valid


def _raw_kind(dataset: Dataset) -> Literal["av1-csv", "av2-scenario"]:
    return "av1-csv" if dataset == "av1" else "av2-scenario"


def resolve_argoverse_ground_truth(paths: Sequence[str | os.PathLike[str]],
                                   dataset: Dataset) -> list[GroundTruthSource]:
    """Expand shard folders, raw files and raw folders into sources, in the given order (folders sorted)."""
    if dataset not in ("av1", "av2"):
        raise GroundTruthError(f"dataset must be 'av1' or 'av2', not {dataset!r}")
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    if not paths:
        raise GroundTruthError("no ground-truth path given")
    patterns = AV1_PATTERNS if dataset == "av1" else AV2_PATTERNS
    what = ("AV1 forecasting CSVs (*.csv)" if dataset == "av1"
            else "AV2 scenarios (scenario_*.parquet, */scenario_*.parquet)")
    return expand_sources(paths, patterns=patterns, what=what, raw_kind=_raw_kind(dataset), make=GroundTruthSource)


def _scored(tracks, task: Task, source: str) -> np.ndarray:
    ttp = np.asarray(tracks.tracks_to_predict, dtype=np.int64)
    if not len(ttp):
        raise GroundTruthError(f"{source}: scenario {tracks.scenario_id} has no target track")
    if not tracks.track_name:
        raise GroundTruthError(f"{source}: scenario {tracks.scenario_id} has no track names (shards written before "
                               f"the track_name column; convert again)")
    return ttp[:1] if task == "single" else ttp


def _iter_raw(src: GroundTruthSource, dataset: Dataset, task: Task, wanted: Collection[str] | None,
              with_map: bool) -> Iterator[ScoredScenario]:
    name_id = src.scenario_id_from_name()
    if name_id is None:  # only a raw file's source comes here, and its name implies an id
        raise GroundTruthError(f"{src.path}: a {src.kind} source, not a raw {dataset} file")
    if wanted is not None and name_id not in wanted:
        yield ScoredScenario(name_id, str(src.path), None, np.zeros(0, np.int64))
        return
    mf = None
    if dataset == "av1":
        try:
            scene = read_av1_file(src.path, targets="agent")
        except Av1FormatError as exc:
            raise GroundTruthError(str(exc)) from None
    else:
        try:
            sc = parse_scenario_parquet(src.path)
            if with_map:
                mf = read_map_json(find_map_json(src.path.parent, sc.scenario_id), spacing_m=None)
            scene = scene_from_scenario(sc, None, targets="focal" if task == "single" else "scored")
        except (Av2FormatError, Av2MapError) as exc:
            raise GroundTruthError(str(exc)) from None
        except SceneError as exc:
            raise GroundTruthError(f"{src.path}: {exc}") from None
    tracks = ScenarioTracks.from_scene(scene)
    yield ScoredScenario(scene.scenario_id, str(src.path), tracks, _scored(tracks, task, str(src.path)),
                         city=scene.city, map=mf)


def _iter_shards(src: GroundTruthSource, dataset: Dataset, task: Task,
                 wanted: Collection[str] | None) -> Iterator[ScoredScenario]:
    try:
        manifest = read_manifest(src.path)
        if manifest.get("dataset") != dataset:
            raise GroundTruthError(f"{src.path}: shards of dataset {manifest.get('dataset')!r}, not {dataset}")
        if task == "multi":
            targets = (manifest.get(dataset) or {}).get("targets")
            if targets != "scored":
                raise GroundTruthError(f"{src.path}: converted with --targets {targets}; the multi-world metrics need "
                                       f"every scored track (convert with --targets scored)")
        for st in iter_scenario_tracks(src.path):
            if st.dataset != dataset:
                raise GroundTruthError(f"{src.path}: scenario {st.scenario_id} is from dataset {st.dataset!r}")
            if wanted is not None and st.scenario_id not in wanted:
                yield ScoredScenario(st.scenario_id, str(src.path), None, np.zeros(0, np.int64))
                continue
            yield ScoredScenario(st.scenario_id, str(src.path), st, _scored(st, task, str(src.path)))
    except ShardError as exc:
        raise GroundTruthError(str(exc)) from exc


def iter_argoverse_ground_truth(
    paths: Sequence[str | os.PathLike[str]],
    dataset: Dataset,
    *,
    task: Task = "single",
    scenario_ids: Collection[str] | None = None,
    with_map: bool = False,
) -> Iterator[ScoredScenario]:
    """Every ground-truth scenario of ``paths`` (module doc), in input order, one at a time.

    scenario_ids: the scenarios whose tracks are wanted; the others are still listed (``tracks=None``), so a
        caller can tell which scenarios the predictions miss. Raw files are matched by name first (AV1
        ``<id>.csv``, AV2 ``scenario_<id>.parquet``), so unwanted ones are not even read.
    with_map: read each AV2 scenario's map JSON (for the DAC); raw AV2 files only.
    """
    if task not in ("single", "multi"):
        raise GroundTruthError(f"task must be 'single' or 'multi', not {task!r}")
    if task == "multi" and dataset != "av2":
        raise GroundTruthError("the multi-world metrics exist for Argoverse 2 only")
    wanted = frozenset(scenario_ids) if scenario_ids is not None else None
    for src in resolve_argoverse_ground_truth(paths, dataset):
        if src.kind == "shards":
            yield from _iter_shards(src, dataset, task, wanted)
        else:
            yield from _iter_raw(src, dataset, task, wanted, with_map)


def num_future_steps(dataset: Dataset) -> int:
    return AV1_FUTURE_STEPS if dataset == "av1" else AV2_FUTURE_STEPS
