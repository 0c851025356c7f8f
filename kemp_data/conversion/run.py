"""`convert`: input files → shard tasks → an executor → a shard folder with a manifest.

- `workers=1` converts shard after shard in this process;
- `workers=N` runs the shards on N local processes, and `executor="ray"` as Ray tasks (a local Ray instance
  or a cluster). Shards, tracks tables and the manifest are byte for byte those of a one-worker run.

The plan is kemp_data.conversion.plan's, the task kemp_data.conversion.worker's, the folder's life (lock,
staging, resume, commit) kemp_data.conversion.staging's.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from kemp_data.conversion.executors import ProcessExecutor, RayExecutor
from kemp_data.conversion.options import ConversionOptions
from kemp_data.conversion.plan import Job, SceneReader, ShardTask, expand_inputs, fingerprint, plan_tasks
from kemp_data.conversion.results import (
    ConversionError,
    ConversionSummary,
    SourceResult,
    WorkerDied,
)
from kemp_data.conversion.staging import (
    DONE_DIR,
    STAGING_PREFIX,
    check_out,
    commit,
    count_done,
    kept_shards,
    lock_folder,
    staging_dirs,
    verify_complete,
)
from kemp_data.conversion.worker import write_shard
from kemp_data.io.fs import is_url
from kemp_data.shards.manifest import MAPS_DIR, SAMPLES_DIR, TRACKS_DIR
from kemp_data.vectorize.config import VectorizeConfig


def convert(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    dataset: str,
    reader: SceneReader,
    patterns: Sequence[str],
    config: VectorizeConfig,
    options: ConversionOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
    extra_manifest: dict[str, Any] | None = None,
    group: Callable[[list[Path]], list[list[Path]]] | None = None,
) -> ConversionSummary:
    """Convert input files to a shard folder. `progress(bytes_done, scenarios_done)` is called as work finishes.

    `options` (`ConversionOptions`): format, compression, overwrite / resume, workers and executor, records per
    shard. `group` (optional) splits the sorted input files into the files of each shard (e.g. `chunk_files`);
    by default every input file is its own shard, or its record spans of at most `options.records_per_shard`
    records (readers with `spans`: WOMD). The output never depends on workers or executor.
    """
    opts = options or ConversionOptions()
    fmt, workers, executor, address = opts.fmt, opts.workers, opts.executor, opts.address
    records_per_shard, compression = opts.records_per_shard, opts.resolved_compression
    for option, value in (("max-neighbors", config.max_neighbors), ("max-polylines", config.max_polylines),
                          ("max-signals", config.max_signals)):
        if value < 1:  # a 0-size array column: Arrow's fixed-size lists cannot hold one
            raise ConversionError(f"--{option} must be >= 1, not {value}")
    extra = {**(extra_manifest or {}), "compression": compression,
             **({"records_per_shard": records_per_shard} if records_per_shard else {}),
             **({"map_layout": opts.map_layout} if opts.map_layout != "samples" else {})}
    files = expand_inputs(inputs, patterns)
    if group is not None and any(is_url(f) for f in files):
        raise ConversionError(f"{next(f for f in files if is_url(f))}: URL inputs are read for WOMD TFRecords; "
                              f"copy or mount {dataset} data on a local or shared file system")
    tasks = plan_tasks(files, fmt, reader, group, records_per_shard)
    fp = fingerprint(dataset, fmt, config, extra, tasks)
    out = Path(out_dir)
    t0 = time.perf_counter()
    summary = ConversionSummary(out_dir=str(out), dataset=dataset, format=fmt, workers=workers, executor=executor,
                                address=address if executor == "ray" else None)
    if out.exists() and not out.is_dir():
        raise ConversionError(f"{out}: exists and is not a folder")
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConversionError(f"{out}: cannot create the output folder: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK):
        raise ConversionError(f"{out}: output folder is not writable")
    staging = out / f"{STAGING_PREFIX}{fp}"
    with lock_folder(out):
        owns_staging = keep_staging = False
        continue_from: Path | None = None
        try:
            continue_from, finished = check_out(out, opts.overwrite, opts.resume, fp)
            if finished:
                summary.sources = verify_complete(out, fp) or []
                summary.already_complete, summary.resumed_shards = True, len(summary.sources)
                return summary
            owns_staging = True
            for stale in staging_dirs(out):
                if stale != continue_from:
                    shutil.rmtree(stale)  # only reached with --overwrite
            for sub in (DONE_DIR, SAMPLES_DIR, TRACKS_DIR) + ((MAPS_DIR,) if opts.map_layout == "table" else ()):
                (staging / sub).mkdir(parents=True, exist_ok=True)
            for tmp in staging.rglob(".*.tmp-*"):
                tmp.unlink()  # what a killed run was writing
            changed: list[str] = []
            kept = (kept_shards(staging, tasks, changed, map_layout=opts.map_layout) if continue_from is not None
                    else {})
            summary.resumed_shards, summary.changed_inputs = len(kept), changed
            job = Job(dataset=dataset, reader=reader, config=config, fmt=fmt, staging=str(staging),
                      grouped=group is not None, compression=compression, map_layout=opts.map_layout)
            todo = [t for t in tasks if t.index not in kept]
            try:
                results = run_tasks(job, todo, workers, executor, address, progress,
                               sum(r.bytes for r in kept.values()), sum(r.scenarios for r in kept.values()))
            except KeyboardInterrupt:
                keep_staging = True  # finished shards stay for --resume
                raise
            results.update(kept)
            summary.sources = [results[t.index] for t in tasks]
            summary.seconds = time.perf_counter() - t0
            if summary.scenarios == 0:
                raise ConversionError(_nothing_converted(summary, files))
            commit(out, staging, summary, config, {**extra, "fingerprint": fp, "grouped": group is not None})
        except WorkerDied as exc:  # the finished shards are good: keep them for --resume, and say so
            done = count_done(staging) if staging.is_dir() else 0
            raise WorkerDied(f"{exc}; {done} of {len(tasks)} shard(s) were finished and are kept in {staging}: run "
                             "the same command with --resume to continue") from None
        except BaseException:
            # A resumed run never deletes what the earlier run finished; an interrupted one keeps its own.
            keep_staging = keep_staging or continue_from is not None
            if owns_staging and not keep_staging:
                shutil.rmtree(staging, ignore_errors=True)
            if created and not keep_staging:
                shutil.rmtree(out, ignore_errors=True)
            raise
    return summary


def run_tasks(job: Job, todo: list[ShardTask], workers: int, executor: str, address: str | None,
         progress: Callable[[int, int], None] | None, base_bytes: int, base_scenarios: int,
         ) -> dict[int, SourceResult]:
    """Run the shard tasks; returns their results by shard index."""
    lock = threading.Lock()
    per_task: dict[str, tuple[int, int]] = {}

    def on_progress(key: str, nbytes: int, scenarios: int) -> None:
        with lock:
            per_task[key] = (nbytes, scenarios)
            b = base_bytes + sum(v[0] for v in per_task.values())
            s = base_scenarios + sum(v[1] for v in per_task.values())
        if progress is not None:
            progress(b, s)

    results: dict[int, SourceResult] = {}
    if executor == "local" and workers == 1:
        for task in todo:  # in this process, in order
            results[task.index] = write_shard(job, task, on_progress)
        return results
    ex: Any = (RayExecutor(workers, address, job) if executor == "ray" else ProcessExecutor(workers, on_progress))
    pending: dict[Any, ShardTask] = {}
    abort = True
    try:
        for task in todo:
            pending[ex.submit(write_shard, job, task)] = task
        while pending:
            for handle in ex.wait(list(pending)):
                task = pending.pop(handle)
                r = ex.result(handle)
                if executor == "ray":  # Ray tasks report once, when done
                    on_progress(task.name, r.bytes, r.scenarios)
                results[task.index] = r
        assert set(results) == {t.index for t in todo}
        abort = False
    finally:
        ex.close(abort=abort)
    return results


def _nothing_converted(summary: ConversionSummary, files: Sequence[str | os.PathLike[str]]) -> str:
    """The error of a conversion that read no scenario at all: an output of nothing is never committed."""
    skips = [k for s in summary.sources for k in s.skips]
    if skips:
        path, offset, why = skips[0]
        first = why if offset is None else f"at byte {offset:,}: {why}"
        return (f"{path}: no valid record in the {len(files)} input file(s): all {len(skips)} record(s) read were "
                f"corrupt and skipped (--skip-corrupt; the first {first}); nothing was written")
    return (f"{files[0]}: no records in the {len(files)} input file(s) (empty files?); nothing was written" if
            len(files) > 1 else f"{files[0]}: no records in it (an empty file?); nothing was written")


def summary_dict(summary: ConversionSummary) -> dict[str, Any]:
    return {**asdict(summary), "scenarios": summary.scenarios, "samples": summary.samples,
            "bytes_written": summary.bytes_written}
