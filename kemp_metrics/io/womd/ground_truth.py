"""What scoring needs of the ground truth: per-scenario `ScenarioTracks`, from raw files or from shards.

A ground-truth path is one of:

- a shard folder written by ``kemp-preprocess`` (it has a ``manifest.json``): the ``tracks-*.parquet``
  tables written beside the shards are read back with `kemp_data.shards.tracks.iter_scenario_tracks`;
- a raw WOMD Scenario TFRecord file, or a folder of them (``*.tfrecord``, ``*.tfrecord-*``), read with
  `kemp_data.womd.read_womd_file` and reduced with `ScenarioTracks.from_scene`.

Both go through `ScenarioTracks`, so the two give identical numbers. Scenarios stream one at a time, and
only the tracks of the requested scenarios are kept: memory is bounded by a file, never by the dataset.
`map_ground_truth` runs a consumer over each raw file (or span of one) in worker processes (kemp-score evaluates
each task's units where they were decoded, so only small per-unit results travel back).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable, Collection, Container, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from kemp_data.io.pool import WorkerProcesses
from kemp_data.io.tfrecord import Span, file_spans
from kemp_data.shards.reader import ShardError
from kemp_data.shards.tracks import ScenarioTracks, iter_scenario_tracks
from kemp_data.womd import read_womd_file
from kemp_metrics.errors import GroundTruthError
from kemp_metrics.io.sources import decode_workers
from kemp_metrics.io.womd.sources import RAW_KIND, GroundTruthSource, raw_files, resolve_ground_truth
from kemp_metrics.io.workers import worker_processes

T = TypeVar("T")

__all__ = [
    "GroundTruthItem",
    "GroundTruthSource",
    "iter_ground_truth",
    "load_scenario_tracks",
    "map_ground_truth",
    "raw_files",
    "resolve_ground_truth",
    "womd_workers",
]

# What every worker task needs, imported once by the workers' fork server.
WORKER_PRELOAD = ("kemp_data.shards.tracks", "kemp_data.womd", "kemp_metrics.womd.metrics")


@dataclass(frozen=True, eq=False)
class GroundTruthItem:
    """One ground-truth scenario. ``tracks`` is None when the scenario was not requested."""

    scenario_id: str
    source: str  # the file or shard folder it came from (for messages)
    tracks: ScenarioTracks | None


# ------------------------------------------------------------------------------------------------
# Streaming, in this process or in worker processes (a raw file, or a span of one, per task)
# ------------------------------------------------------------------------------------------------
def _iter_womd_file(path: str, wanted: Container[str] | None, span: Span | None = None) -> Iterator[GroundTruthItem]:
    """Every scenario of one raw file (or of a span of its records); tracks only for the wanted ones (None: all)."""
    for rec in read_womd_file(path, tracks_only=True, span=span):  # scoring needs no map: skip decoding it
        sid = rec.scene.scenario_id
        keep = wanted is None or sid in wanted
        yield GroundTruthItem(sid, path, ScenarioTracks.from_scene(rec.scene) if keep else None)


def _iter_shards(folder: Path, wanted: Container[str] | None) -> Iterator[GroundTruthItem]:
    try:
        for st in iter_scenario_tracks(folder):
            keep = wanted is None or st.scenario_id in wanted
            yield GroundTruthItem(st.scenario_id, str(folder), st if keep else None)
    except ShardError as exc:
        raise GroundTruthError(str(exc)) from exc


def _checked(items: Iterator[GroundTruthItem]) -> Iterator[GroundTruthItem]:
    for item in items:
        if item.tracks is not None and getattr(item.tracks, "dataset", "womd") != "womd":
            raise GroundTruthError(f"{item.source}: scenario {item.scenario_id} is from dataset "
                                   f"{item.tracks.dataset!r}, not WOMD")
        yield item


def _items(src: GroundTruthSource, wanted: Container[str] | None) -> Iterator[GroundTruthItem]:
    if src.kind == "shards":
        return _checked(_iter_shards(src.path, wanted))
    return _checked(_iter_womd_file(str(src.path), wanted))


def _work(consume: Callable, wanted: Container[str] | None, path: str, span: Span | None):
    return consume(_checked(_iter_womd_file(path, wanted, span)))


# A worker pool's tasks: whole raw files, or, where the files are few for the workers, spans of them, at least this
# many tasks per worker, so that the workers finish together (7 files on 2 workers: one would decode 4 files while
# the other, done with 3, waits).
TASKS_PER_WORKER = 4


def _tasks(sources: Sequence[GroundTruthSource], workers: int) -> Iterator[tuple[GroundTruthSource, Span | None]]:
    """Each source with the span of it a task reads (None: the whole file, or a shard folder), in order; a file
    is cut (its record headers read) only when its turn comes."""
    n_raw = sum(s.kind == RAW_KIND for s in sources)
    pieces = -(-TASKS_PER_WORKER * workers // n_raw) if n_raw else 1
    for src in sources:
        spans = file_spans(src.path, pieces=pieces) if src.kind == RAW_KIND and pieces > 1 else None
        if spans is None:  # a shard folder, enough files, or framing to be read whole (the reader reports it)
            yield src, None
        else:
            yield from ((src, span) for span in spans)


def womd_workers(workers: int, preload: Sequence[str] = WORKER_PRELOAD) -> WorkerProcesses:
    """Worker processes for raw WOMD files (`kemp_metrics.io.workers.worker_processes`), started at once;
    ``preload``: the modules their fork server imports (a consumer's own, such as kemp-score's, added)."""
    return worker_processes(workers, preload)


def _wanted(scenario_ids: Collection[str] | Container[str] | None) -> Container[str] | None:
    if scenario_ids is None or isinstance(scenario_ids, frozenset | set):
        return scenario_ids
    if isinstance(scenario_ids, Collection):
        return frozenset(scenario_ids)
    return scenario_ids  # any container with a fast `in` (e.g. one that loads itself in a worker)


def map_ground_truth(
    paths: Sequence[str | os.PathLike[str]],
    consume: Callable[[Iterator[GroundTruthItem]], T],
    *,
    scenario_ids: Collection[str] | Container[str] | None = None,
    workers: int | None = 1,
    pool: WorkerProcesses | None = None,
) -> Iterator[T]:
    """``consume(items)`` for the scenarios of each raw file and of each shard folder, in input order.

    With ``workers`` > 1 (or a pool from `womd_workers`), raw files are consumed in worker processes, at most two
    tasks per worker ahead, so memory stays bounded by a few files; where the files are few for the workers, a task
    is a span of a file's records (`TASKS_PER_WORKER`), and ``consume`` then runs once per span. ``consume`` and
    ``scenario_ids`` are pickled with every task (keep them light). Shard folders are always consumed in this process.
    workers: None picks `default_workers` (one per core for large raw inputs).
    """
    sources = resolve_ground_truth(paths)
    wanted = _wanted(scenario_ids)
    if pool is None:
        n_workers = decode_workers(raw_files(sources), workers)
        if n_workers > 1:
            with womd_workers(n_workers) as own:
                yield from map_ground_truth(paths, consume, scenario_ids=wanted, pool=own)
            return
        for src in sources:
            yield consume(_items(src, wanted))
        return
    pending: deque = deque()  # futures of raw files' tasks, or a shard folder's source (consumed here)
    todo = iter(_tasks(sources, pool.workers))
    exhausted = False

    def fill() -> None:
        nonlocal exhausted
        while not exhausted and len(pending) < 2 * pool.workers:
            task = next(todo, None)
            if task is None:
                exhausted = True
                return
            src, span = task
            pending.append(pool.submit(_work, consume, wanted, str(src.path), span) if src.kind == RAW_KIND
                           else src)

    fill()
    while pending:
        head = pending.popleft()
        result = consume(_items(head, wanted)) if isinstance(head, GroundTruthSource) else head.result()
        fill()
        yield result


def iter_ground_truth(
    paths: Sequence[str | os.PathLike[str]],
    *,
    scenario_ids: Collection[str] | None = None,
    workers: int | None = 1,
) -> Iterator[GroundTruthItem]:
    """Stream every ground-truth scenario of ``paths`` (see the module doc), in input order.

    scenario_ids: the scenarios whose tracks are wanted; the others are still listed (with
        ``tracks=None``) so a caller can tell which scenarios the predictions miss.
    workers: processes decoding raw files (1: in this process, one scenario at a time; more: files, or
        spans of them, are decoded ahead in workers, see `map_ground_truth`).
    """
    sources = resolve_ground_truth(paths)
    n_workers = decode_workers(raw_files(sources), workers)
    if n_workers <= 1:
        wanted = frozenset(scenario_ids) if scenario_ids is not None else None
        for src in sources:
            yield from _items(src, wanted)
        return
    for items in map_ground_truth(paths, list, scenario_ids=scenario_ids, workers=n_workers):
        yield from items


def load_scenario_tracks(
    paths: Sequence[str | os.PathLike[str]], scenario_ids: Collection[str] | None = None
) -> list:
    """The ScenarioTracks of ``paths`` (only ``scenario_ids`` if given), in memory. For small inputs."""
    return [it.tracks for it in iter_ground_truth(paths, scenario_ids=scenario_ids, workers=1)
            if it.tracks is not None]
