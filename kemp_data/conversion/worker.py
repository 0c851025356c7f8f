"""One shard task: read its files, vectorize, write the shard and its tracks table into the staging folder,
then its done-file. Plain functions of picklable arguments, run in the driver, in worker processes or as
Ray tasks; a worker exits when its driver is gone and never records a shard after that."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from kemp_data.conversion.plan import Job, ShardTask
from kemp_data.conversion.results import InputFile, SourceResult
from kemp_data.conversion.staging import done_file, writing
from kemp_data.io.fs import as_input, input_size, input_version
from kemp_data.io.memory import keep_freed_memory
from kemp_data.io.tfrecord import ReadStats
from kemp_data.shards.manifest import crc32c_file, maps_file
from kemp_data.shards.tracks import TracksWriter
from kemp_data.shards.writer import ShardWriter
from kemp_data.vectorize.sample import vectorize_scene, vectorize_scene_table

_progress_queue: Any = None  # set in worker processes by init_worker


_driver_pid: int | None = None  # set in worker processes by init_worker


def driver_alive() -> bool:
    """In a worker: whether the driver that started it still runs (True outside workers)."""
    if _driver_pid is None:
        return True
    try:
        os.kill(_driver_pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _exit_with(driver_pid: int) -> None:
    """Block until the driver process is gone, then end this worker at once: a worker's parent is the fork
    server, not the driver, so PR_SET_PDEATHSIG alone leaves workers converting (and writing shards into a
    folder nobody holds the lock of) after a kill -9 of the driver."""
    try:
        fd = os.pidfd_open(driver_pid)
    except (AttributeError, OSError):  # no pidfds (old kernel, not Linux): poll
        while driver_alive():
            time.sleep(0.1)
    else:
        select.select([fd], [], [])
    os._exit(70)


def init_worker(progress_queue: Any, driver_pid: int | None = None) -> None:
    global _progress_queue, _driver_pid
    _progress_queue = progress_queue
    keep_freed_memory()  # a kemp worker process: malloc keeps its freed blocks (kemp_data.io.memory)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C and stops the workers
    with contextlib.suppress(Exception):  # Linux: die with the parent rather than write on as an orphan
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if driver_pid is not None:
        _driver_pid = driver_pid
        threading.Thread(target=_exit_with, args=(driver_pid,), daemon=True, name="kemp-driver-watch").start()


class Reporter:
    """Sends (task key, bytes done, scenarios done) to the driver, at most every 0.2 s, and at the end."""

    def __init__(self, key: str, sink: Callable[[str, int, int], None] | None) -> None:
        self.key, self.sink, self.last = key, sink, 0.0
        if sink is None and _progress_queue is not None:
            q = _progress_queue
            self.sink = lambda k, b, s: q.put((k, b, s))

    def __call__(self, nbytes: int, scenarios: int, *, final: bool = False) -> None:
        if self.sink is None:
            return
        now = time.monotonic()
        if final or now - self.last >= 0.2:
            self.last = now
            self.sink(self.key, nbytes, scenarios)


def _maps_entry(job: Job, staging: Path, task: ShardTask, rows: int) -> dict[str, Any]:
    """The map table's part of a shard's result (map layout "table"; nothing otherwise)."""
    if job.map_layout != "table":
        return {}
    rel = maps_file(task.name)
    return {"maps_file": rel, "maps_bytes": (staging / rel).stat().st_size, "maps_crc32c": crc32c_file(staging / rel),
            "maps_rows": rows}


def finish_shard(job: Job, task: ShardTask, inputs: list[InputFile], scenarios: int, samples: int,
                 skipped_targets: int, skips: list[list[Any]], maps_rows: int = 0) -> SourceResult:
    staging = Path(job.staging)
    first = inputs[0]
    result = SourceResult(
        path=first.path, bytes=sum(f.bytes for f in inputs), crc32c=first.crc32c if len(inputs) == 1 else "",
        records=sum(f.records for f in inputs), skipped_records=sum(f.skipped_records for f in inputs),
        scenarios=scenarios, samples=samples, skipped_targets=skipped_targets, shard=task.name,
        shard_bytes=(staging / task.name).stat().st_size, shard_crc32c=crc32c_file(staging / task.name),
        tracks_file=task.tracks, tracks_bytes=(staging / task.tracks).stat().st_size,
        tracks_crc32c=crc32c_file(staging / task.tracks), payload_format=first.payload_format,
        inputs=inputs if job.grouped else [], span=first.span if len(inputs) == 1 else None,
        version=first.version if len(inputs) == 1 else None, skips=skips,
        **_maps_entry(job, staging, task, maps_rows),
    )
    if not driver_alive():  # the driver was killed: this shard must not count as done in a folder nobody holds
        os._exit(70)
    done = done_file(staging, task.name)
    tmp = done.with_name(f".{done.name}.tmp-{os.getpid()}")
    with writing(done):
        tmp.write_text(json.dumps(asdict(result)))
        os.replace(tmp, done)
    return result


def write_shard(job: Job, task: ShardTask, progress: Callable[[str, int, int], None] | None = None) -> SourceResult:
    """Convert a whole shard: read its files, vectorize, write the shard and its tracks table."""
    staging = Path(job.staging)
    report = Reporter(task.name, progress)
    scenarios = samples = skipped_targets = 0
    done_bytes = 0
    inputs: list[InputFile] = []
    skips: list[list[Any]] = []
    with writing(staging / task.name):
        table = job.map_layout == "table"
        with ShardWriter(staging / task.name, job.config, job.fmt, compression=job.compression,
                         map_layout=job.map_layout, maps_path=staging / maps_file(task.name) if table else None
                         ) as writer, TracksWriter(staging / task.tracks, job.compression) as twriter:
            for name in task.files:
                path = as_input(name)
                version = input_version(path)  # before reading: a change while it is read is noticed later
                stats = ReadStats()
                span = task.span
                start = span.start if span is not None else 0
                scenes = job.reader(path, stats, span) if span is not None else job.reader(path, stats)
                for scene in scenes:
                    if table:
                        batch, segments, skipped = vectorize_scene_table(scene, job.config)
                        writer.write(batch, segments)
                    else:
                        batch, skipped = vectorize_scene(scene, job.config)
                        writer.write(batch)
                    twriter.write_scene(scene)
                    scenarios += 1
                    samples += len(batch["track_id"])
                    skipped_targets += skipped
                    report(done_bytes + stats.bytes_read - start, scenarios)
                size = span.end - span.start if span is not None else input_size(path)
                done_bytes += size
                inputs.append(InputFile(path=name, bytes=size, crc32c=stats.crc32c, records=stats.records,
                                        skipped_records=stats.skipped, payload_format=stats.payload_format,
                                        span=(span.start, span.end) if span is not None else None,
                                        version=version))
                skips += [[name, offset, why] for offset, why in stats.skips]
        report(done_bytes, scenarios, final=True)
        return finish_shard(job, task, inputs, scenarios, samples, skipped_targets, skips, writer.maps_rows)
