"""Conversion pipeline: input files → shard tasks → an executor → a shard folder with a manifest.

One shard per input file (`samples/part-00003-of-00016.*` and `tracks/part-00003-of-00016.*` are input file 3
of 16, in sorted order; the layout is kemp_data.shards.manifest's), so a shard is a
pure function of its source. Datasets with one small file per scenario (Argoverse) pass a `group` function
instead: shard i then holds the i-th group of files (see `chunk_files`), still a pure function of its
sources. Large files can be cut into shards of at most `records_per_shard` records (record spans of the
file, found by reading only its record headers), again a function of the inputs and options alone. So the
output does not depend on how the work is spread:

- `workers=1` converts shard after shard in this process;
- `workers=N` runs the shards on N local processes, and `executor="ray"` as Ray tasks (a local Ray
  instance or a cluster). Shards, tracks tables and the manifest are byte for byte those of a one-worker run.

Every shard is written into a staging folder inside the output folder (`.staging-<fingerprint>`, named
after the inputs and options), under a temporary name renamed when complete, and recorded in a small
done-file with its CRC-32C. Only when every shard is done do they move into place and the manifest is
written (last). A failed run leaves the output folder as it was. An interrupted one (Ctrl-C, SIGTERM,
SIGKILL of the driver, a worker killed under it), and a failed resumed one, leave the staging folder:
`resume=True` keeps the shards whose files still match their done-files and redoes the rest. Nothing is
fsynced (docs/scale.md#resuming). A lock file keeps two runs from writing the same folder at once.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import queue
import shutil
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from kemp_data import __version__
from kemp_data.io.atomic import write_failure_reason
from kemp_data.io.fs import (
    RemoteError,
    as_input,
    expand_url,
    input_crc32c,
    input_identity,
    input_size,
    input_version,
    is_url,
)
from kemp_data.io.tfrecord import ReadStats, Span
from kemp_data.scene import Scene
from kemp_data.shards.manifest import MANIFEST, SAMPLES_DIR, TRACKS_DIR, crc32c_file, samples_file, tracks_file
from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION, columns
from kemp_data.shards.tracks import TracksWriter
from kemp_data.shards.writer import FORMATS, ShardWriter, resolve_compression
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import vectorize_scene

EXECUTORS = ("local", "ray")
LOCK = ".kemp-lock"
_STAGING = ".staging-"
_DONE = "done"  # sub-folder of the staging folder: one JSON per finished shard


class ConversionError(RuntimeError):
    """The conversion cannot run or stopped; the message names the file or record at fault."""


class WorkerDied(ConversionError):
    """A worker process (or Ray worker) died under the driver: killed, out of memory. Its shard is redone by
    --resume; every shard finished before is kept."""


class SceneReader(Protocol):
    """Turns one input file (or a span of it) into scenes, filling the ReadStats it is given.

    Readers are sent to worker processes, so they must pickle (a dataclass of options, not a closure).
    A reader that can cut a file into record spans also has `spans(path, max_records) -> list[Span] | None`:
    consecutive spans of at most `max_records` records covering the file (None when it cannot be cut).
    """

    def __call__(self, path: Path, stats: ReadStats, span: Span | None = None) -> Iterator[Scene]: ...


@dataclass
class InputFile:
    """One input file of a shard that holds several (a grouped conversion)."""

    path: str
    bytes: int
    crc32c: str
    records: int
    skipped_records: int
    payload_format: str = ""
    span: tuple[int, int] | None = None  # the bytes [start, end) of the file this shard holds, when cut
    version: str | None = None  # kemp_data.io.fs.input_version when it was read (done-files only)


@dataclass
class SourceResult:
    path: str
    bytes: int
    crc32c: str
    records: int
    skipped_records: int
    scenarios: int
    samples: int
    skipped_targets: int
    shard: str
    shard_bytes: int
    shard_crc32c: str
    tracks_file: str
    tracks_bytes: int
    tracks_crc32c: str
    payload_format: str = ""
    # The shard's input files when it holds several (then path is the first, bytes and counts are totals).
    inputs: list[InputFile] = field(default_factory=list)
    span: tuple[int, int] | None = None  # the byte range of `path` the shard holds, when files are cut
    version: str | None = None  # of `path` when it was read (single-input shards; done-files only)
    skips: list[list[Any]] = field(default_factory=list)  # [input, byte offset or None, why] of skipped records

    def input_files(self) -> list[InputFile]:
        """Every input of the shard, with what was recorded of it."""
        return self.inputs or [InputFile(path=self.path, bytes=self.bytes, crc32c=self.crc32c, records=self.records,
                                         skipped_records=self.skipped_records, span=self.span, version=self.version)]

    @staticmethod
    def from_dict(d: dict[str, Any]) -> SourceResult:
        span = tuple(d["span"]) if d.get("span") is not None else None
        inputs = [InputFile(**{**f, "span": tuple(f["span"]) if f.get("span") is not None else None})
                  for f in d.get("inputs", [])]
        return SourceResult(**{**d, "inputs": inputs, "span": span})


@dataclass
class ConversionSummary:
    out_dir: str
    dataset: str
    format: str
    sources: list[SourceResult] = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 1
    executor: str = "local"
    address: str | None = None  # the Ray cluster joined, if any
    resumed_shards: int = 0  # shards kept from an interrupted run (resume)
    changed_inputs: list[str] = field(default_factory=list)  # inputs changed since the interrupted run: redone
    already_complete: bool = False  # resume found the folder finished: nothing was converted

    @property
    def scenarios(self) -> int:
        return sum(s.scenarios for s in self.sources)

    @property
    def samples(self) -> int:
        return sum(s.samples for s in self.sources)

    @property
    def bytes_written(self) -> int:
        return sum(s.shard_bytes + s.tracks_bytes for s in self.sources)

    @property
    def bytes_read(self) -> int:
        return sum(s.bytes for s in self.sources)

    @property
    def skipped_records(self) -> int:
        return sum(s.skipped_records for s in self.sources)

    @property
    def skipped_targets(self) -> int:
        return sum(s.skipped_targets for s in self.sources)

    def describe(self) -> str:
        if self.already_complete:
            return (f"{self.out_dir} is already complete ({len(self.sources)} shard(s), {self.scenarios} scenarios, "
                    f"{self.samples} samples; every shard matches its manifest entry): nothing to do")
        rate = self.scenarios / self.seconds if self.seconds > 0 else float("nan")
        how = (f"the Ray cluster at {self.address}" if self.executor == "ray" and self.address
               else f"{self.workers} worker(s)" + (" on Ray" if self.executor == "ray" else ""))
        lines = [
            f"wrote {len(self.sources)} shard(s) to {self.out_dir}",
            f"  scenarios {self.scenarios}, samples {self.samples}, "
            f"bytes read {self.bytes_read:,}, bytes written {self.bytes_written:,}, "
            f"{self.seconds:.2f} s ({rate:.1f} scenarios/s) on {how}",
        ]
        if self.resumed_shards:
            lines.append(f"  resumed: {self.resumed_shards} of {len(self.sources)} shard(s) were kept from the "
                         "interrupted run (verified by CRC-32C); the rest were converted now")
        if self.changed_inputs:
            shown = ", ".join(self.changed_inputs[:5]) + (", ..." if len(self.changed_inputs) > 5 else "")
            lines.append(f"  redone: {len(self.changed_inputs)} input(s) changed since the interrupted run "
                         f"(CRC-32C of their bytes; ETag or modification time for URLs): {shown}")
        if self.skipped_records:
            skips = [k for s in self.sources for k in s.skips]
            lines.append(f"  skipped {self.skipped_records} corrupt record(s) (--skip-corrupt; each listed in "
                         f"{Path(self.out_dir) / MANIFEST} under its shard's \"skipped\"):")
            lines += [f"    {_where(path, offset)}: {why}" for path, offset, why in skips[:MAX_SKIPS_SHOWN]]
            if len(skips) > MAX_SKIPS_SHOWN:
                lines.append(f"    ... and {len(skips) - MAX_SKIPS_SHOWN} more")
        empty = [s.path for s in self.sources for s in (s.inputs or [s]) if s.records == 0 and not s.skipped_records]
        if empty:
            shown = ", ".join(map(str, empty[:5])) + (", ..." if len(empty) > 5 else "")
            lines.append(f"  note: {len(empty)} input file(s) held no record at all (empty files?): {shown}")
        other = sorted({s.payload_format for s in self.sources if s.payload_format not in ("", "Scenario")})
        for fmt in other:
            n = sum(1 for s in self.sources if s.payload_format == fmt)
            lines.append(f"  {n} input file(s) were in the {fmt} format and were converted from it")
        if self.skipped_targets:
            lines.append(f"  skipped {self.skipped_targets} target(s) not valid at the current step")
        return "\n".join(lines)


MAX_SKIPS_SHOWN = 10


def _where(path: str, offset: int | None) -> str:
    return f"{path}" if offset is None else f"{path}: byte {offset:,}"


def expand_inputs(inputs: Sequence[str | os.PathLike[str]], patterns: Sequence[str]) -> list[Path]:
    """Files given directly, plus the files of given folders whose names match `patterns`; sorted, unique.

    URLs (gs://, s3://, file://, ...: `kemp_data.io.fs`) stay strings: a file, a folder, or a glob.
    """
    files: set[Any] = set()
    for item in inputs:
        if is_url(item):
            try:
                files.update(expand_url(str(item), patterns))
            except (OSError, ValueError) as exc:
                raise ConversionError(str(exc).strip("'\"")) from None
            continue
        p = Path(item)
        if p.is_dir():
            found = [f for pat in patterns for f in p.glob(pat) if f.is_file() and not f.name.startswith(".")]
            if not found:
                raise ConversionError(f"{p}: no input files matching {', '.join(patterns)}")
            files.update(found)
        elif p.is_file():
            files.add(p)
        else:
            raise ConversionError(f"{p}: no such file or folder")
    if not files:
        raise ConversionError("no input files given")
    return sorted(files, key=str)


def chunk_files(files: Sequence[Path], per_shard: int,
                key: Callable[[Path], Any] = lambda p: p.parent) -> list[list[Path]]:
    """Split sorted files into shards: consecutive runs of at most `per_shard` files with the same `key`.

    The default key is the file's folder, so a shard never mixes two input folders (train and val).
    Deterministic: the same files always give the same groups.
    """
    if per_shard < 1:
        raise ConversionError(f"files per shard must be >= 1, not {per_shard}")
    groups: list[list[Path]] = []
    last_key: Any = object()
    for f in files:
        k = key(f)
        if not groups or k != last_key or len(groups[-1]) >= per_shard:
            groups.append([])
            last_key = k
        groups[-1].append(f)
    return groups


# ----------------------------------------------------------------------------------------------------------------
# The plan: what each shard holds, and the job every task carries


@dataclass(frozen=True)
class ShardTask:
    index: int
    name: str  # samples/part-00003-of-00016.parquet, relative to the folder
    tracks: str  # tracks/part-00003-of-00016.parquet (.arrow beside Arrow shards)
    files: tuple[str, ...]
    span: Span | None = None  # the records of files[0] this shard holds, when large files are cut


@dataclass(frozen=True)
class Job:
    """What every task needs (options only, small): pickled with each task, or put once in Ray's object store."""

    dataset: str
    reader: SceneReader
    config: VectorizeConfig
    fmt: str
    staging: str
    grouped: bool
    compression: str | None = None  # a codec of writer.COMPRESSIONS[fmt]; None: the format's default


def fingerprint(dataset: str, fmt: str, config: VectorizeConfig, extra: dict[str, Any],
                tasks: Sequence[ShardTask]) -> str:
    """A hash of everything the output depends on: inputs (absolute path or URL, size, the span of a cut
    file), dataset, format, options, kemp version."""
    spec = {
        "schema_version": SCHEMA_VERSION, "kemp_version": __version__, "dataset": dataset, "format": fmt,
        "config": config.to_dict(), "extra": extra,
        "shards": [[[input_identity(as_input(p)), input_size(as_input(p))] for p in t.files]
                   + ([[t.span.start, t.span.end]] if t.span is not None else []) for t in tasks],
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------------------------------
# Tasks: plain functions of picklable arguments, run in this process, in worker processes or as Ray tasks

_progress_queue: Any = None  # set in worker processes by _init_worker


_driver_pid: int | None = None  # set in worker processes by _init_worker


def _driver_alive() -> bool:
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
    import select

    try:
        fd = os.pidfd_open(driver_pid)
    except (AttributeError, OSError):  # no pidfds (old kernel, not Linux): poll
        while _driver_alive():
            time.sleep(0.1)
    else:
        select.select([fd], [], [])
    os._exit(70)


def _init_worker(progress_queue: Any, driver_pid: int | None = None) -> None:
    import signal

    global _progress_queue, _driver_pid
    _progress_queue = progress_queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C and stops the workers
    with contextlib.suppress(Exception):  # Linux: die with the parent rather than write on as an orphan
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if driver_pid is not None:
        _driver_pid = driver_pid
        threading.Thread(target=_exit_with, args=(driver_pid,), daemon=True, name="kemp-driver-watch").start()


class _Reporter:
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


def _write_error(path: Path, exc: OSError) -> ConversionError:
    """A clear one-line error for a failed write (full disk, quota, file size limit, read-only folder)."""
    reason = write_failure_reason(exc)
    for folder in path.parents:  # name the shard being written by the name it will have
        if folder.name.startswith(_STAGING):
            rel = path.relative_to(folder)
            if rel.parts[0] == _DONE:  # a done-file: name its shard
                rel = Path(SAMPLES_DIR) / rel.name.removesuffix(".json")
            path = folder.parent / rel
            break
    return ConversionError(f"{path}: cannot write the shard: {reason}; no shard of this run was committed")


@contextlib.contextmanager
def _writing(path: Path) -> Iterator[None]:
    """Turn OSErrors raised while writing `path` into a ConversionError naming it (read errors keep theirs)."""
    try:
        yield
    except RemoteError:
        raise  # a URL input could not be read: its message names it
    except OSError as exc:
        if exc.filename is not None and not str(exc.filename).startswith(str(path.parent)):
            raise  # an input file could not be read: its own message names it
        raise _write_error(path, exc) from exc


def _finish(job: Job, task: ShardTask, inputs: list[InputFile], scenarios: int, samples: int,
            skipped_targets: int, skips: list[list[Any]]) -> SourceResult:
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
    )
    if not _driver_alive():  # the driver was killed: this shard must not count as done in a folder nobody holds
        os._exit(70)
    done = _done_file(staging, task.name)
    tmp = done.with_name(f".{done.name}.tmp-{os.getpid()}")
    with _writing(done):
        tmp.write_text(json.dumps(asdict(result)))
        os.replace(tmp, done)
    return result


def write_shard(job: Job, task: ShardTask, progress: Callable[[str, int, int], None] | None = None) -> SourceResult:
    """Convert a whole shard: read its files, vectorize, write the shard and its tracks table."""
    staging = Path(job.staging)
    report = _Reporter(task.name, progress)
    scenarios = samples = skipped_targets = 0
    done_bytes = 0
    inputs: list[InputFile] = []
    skips: list[list[Any]] = []
    with _writing(staging / task.name):
        with ShardWriter(staging / task.name, job.config, job.fmt, compression=job.compression) as writer, \
                TracksWriter(staging / task.tracks, job.compression) as twriter:
            for name in task.files:
                path = as_input(name)
                version = input_version(path)  # before reading: a change while it is read is noticed later
                stats = ReadStats()
                span = task.span
                start = span.start if span is not None else 0
                scenes = job.reader(path, stats, span) if span is not None else job.reader(path, stats)
                for scene in scenes:  # type: ignore[arg-type]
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
        return _finish(job, task, inputs, scenarios, samples, skipped_targets, skips)


# ----------------------------------------------------------------------------------------------------------------
# Executors: submit(fn, *args) -> handle, wait(handles) -> finished handles, result(handle), close()


class _ProcessExecutor:
    def __init__(self, workers: int, on_progress: Callable[[str, int, int], None]) -> None:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        # forkserver: workers do not inherit the driver's threads (progress bar, pyarrow pools); its server
        # imports the pipeline once so that each worker starts warm.
        ctx = mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")
        if ctx.get_start_method() == "forkserver":
            ctx.set_forkserver_preload(["kemp_data.pipeline", "kemp_data.womd", "kemp_data.av1", "kemp_data.av2",
                                        "kemp_data._warmup"])
        self._queue = ctx.Queue()
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                         initargs=(self._queue, os.getpid()))
        self._stop = threading.Event()
        self._drain = threading.Thread(target=self._drain_progress, args=(on_progress,), daemon=True)
        self._drain.start()

    def _drain_progress(self, on_progress: Callable[[str, int, int], None]) -> None:
        while not self._stop.is_set():
            try:
                key, nbytes, scenarios = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            on_progress(key, nbytes, scenarios)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._pool.submit(fn, *args)

    def wait(self, handles: list[Any]) -> list[Any]:
        from concurrent.futures import FIRST_COMPLETED, wait

        return list(wait(handles, timeout=0.5, return_when=FIRST_COMPLETED).done)

    def result(self, handle: Any) -> Any:
        from concurrent.futures.process import BrokenProcessPool

        try:
            return handle.result()
        except BrokenProcessPool:
            raise WorkerDied("a worker process died (killed, or out of memory?)") from None

    def close(self, *, abort: bool) -> None:
        if abort:
            for p in list(getattr(self._pool, "_processes", {}).values()):
                with contextlib.suppress(Exception):
                    p.terminate()
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._stop.set()
        self._drain.join(timeout=2)
        with contextlib.suppress(Exception):
            while True:  # progress sent after the last drain
                self._queue.get_nowait()
        self._queue.close()
        self._queue.join_thread()


def _unreachable(address: str, timeout: float = 5.0) -> str | None:
    """Why nothing answers at a Ray address of the form [ray://]HOST:PORT (a TCP connect within `timeout`
    seconds), or None if something does or the address is another form (`auto`: Ray resolves it)."""
    import socket

    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return None
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout).close()
    except OSError as exc:
        return exc.strerror or str(exc) or type(exc).__name__
    return None


class _RayExecutor:
    """The same tasks as Ray remote functions, on a local Ray instance or the cluster at `address`."""

    def __init__(self, workers: int, address: str | None, job: Job) -> None:
        try:
            import ray
        except ImportError:
            raise ConversionError("--executor ray needs Ray: pip install 'kemp[ray]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": "ERROR",
                                      "log_to_driver": False}
            if address:
                kwargs["address"] = address
            else:
                # A local instance of our own, always: without an address, ray.init() would join the cluster
                # named in Ray's temp folder (ray_current_cluster) or RAY_ADDRESS, even one long gone.
                kwargs["address"] = "local"
                kwargs["num_cpus"] = workers
            if address:
                unreachable = _unreachable(address)
                if unreachable:  # ray.init would retry for many minutes
                    raise ConversionError(f"cannot reach the Ray cluster at {address}: {unreachable}")
            try:
                ray.init(**kwargs)
            except Exception as exc:  # noqa: BLE001 - Ray raises many kinds; the user needs the message
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                if address:
                    raise ConversionError(f"cannot reach the Ray cluster at {address}: {first}") from None
                raise ConversionError(f"cannot start a local Ray instance: {first}") from None
        self._remote = {write_shard: ray.remote(write_shard)}
        self._job = ray.put(job)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._remote[fn].remote(self._job, *args[1:])

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = self._ray.wait(handles, num_returns=1, timeout=0.5)
        return done

    def result(self, handle: Any) -> Any:
        from ray.exceptions import RayTaskError, WorkerCrashedError

        try:
            return self._ray.get(handle)
        except RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise ConversionError(str(exc).splitlines()[0]) from None
        except WorkerCrashedError:
            raise WorkerDied("a Ray worker died (killed, or out of memory?)") from None

    def close(self, *, abort: bool) -> None:
        if self._started:
            self._ray.shutdown()


# ----------------------------------------------------------------------------------------------------------------
# The driver


def _staging_dirs(out: Path) -> list[Path]:
    return sorted(p for p in out.glob(f"{_STAGING}*") if p.is_dir()) if out.is_dir() else []


def _done_file(staging: Path, shard: str) -> Path:
    """The done-file of a shard (`samples/part-...` → `done/part-....json`)."""
    return staging / _DONE / f"{Path(shard).name}.json"


def _count_done(staging: Path) -> int:
    return len(list((staging / _DONE).glob("*.json")))


def _visible(out: Path) -> list[Path]:
    return [p for p in out.iterdir() if not p.name.startswith(".")]


@contextlib.contextmanager
def _locked(out: Path) -> Iterator[None]:
    """Hold an exclusive lock on the output folder for the whole run (POSIX; a no-op elsewhere)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - Windows
        yield
        return
    # The holder deletes the lock file when it is done, so a run that opened the file just before may then lock
    # a deleted file while a third run creates and locks a new one. So a lock counts only if, once taken, the
    # path still names the file locked; otherwise the lock of a deleted file is dropped and taken again.
    lock_path = out / LOCK
    while True:
        fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise ConversionError(f"{out}: another conversion is writing to this folder right now") from None
        try:
            now = os.stat(lock_path)
            held = os.fstat(fd)
            if (now.st_ino, now.st_dev) == (held.st_ino, held.st_dev):
                break
        except FileNotFoundError:
            pass
        os.close(fd)  # the file was deleted (or replaced) by the run that held it: take the lock anew
    try:
        yield
    finally:
        with contextlib.suppress(OSError):
            lock_path.unlink()  # while still holding it
        os.close(fd)


def _check_out(out: Path, overwrite: bool, resume: bool, fp: str) -> tuple[Path | None, bool]:
    """What to do with the output folder: (the staging folder to continue, or None; whether `out` holds a
    finished conversion that resume should verify instead of converting). Raises when the folder holds
    something this run must not touch. Deletes nothing."""
    ours = out / f"{_STAGING}{fp}"
    staged = _staging_dirs(out)
    if resume and ours in staged:
        return ours, False
    if staged and not overwrite:
        s = staged[0]
        if resume:
            raise ConversionError(
                f"{out}: holds an interrupted conversion of other inputs or options ({s.name}); resume continues "
                "only the same command (same inputs and options), or pass --overwrite to discard it")
        raise ConversionError(f"{out}: holds an interrupted conversion ({_count_done(s)} shard(s) finished); "
                              "pass --resume to continue it, or --overwrite to discard it and start over")
    if _visible(out):
        if resume and not overwrite and (out / MANIFEST).exists():
            return None, True
        if not overwrite:
            raise ConversionError(f"{out}: output folder exists and is not empty (pass --overwrite to replace it)")
        if not (out / MANIFEST).exists():
            raise ConversionError(f"{out}: not a kemp shard folder (no {MANIFEST}); refusing to overwrite it")
    return None, False


def _verify_complete(out: Path, fp: str) -> list[SourceResult] | None:
    """If `out` holds a finished conversion with this fingerprint whose files all match the manifest, its
    shards as SourceResults; None if it holds none. Raises if it holds a different or damaged one."""
    mpath = out / MANIFEST
    if not mpath.exists():
        return None
    try:
        manifest = json.loads(mpath.read_text())
    except (OSError, ValueError) as exc:
        raise ConversionError(f"{mpath}: unreadable manifest ({exc}); pass --overwrite to start over") from None
    if manifest.get("fingerprint") != fp:
        raise ConversionError(f"{out}: holds a finished conversion of other inputs or options; resume continues only "
                              "the same command (pass --overwrite to replace it)")
    results = []
    sources = manifest["sources"]
    for sh in manifest["shards"]:
        for fname, key in ((sh["file"], "crc32c"), (sh["tracks_file"], "tracks_crc32c")):
            if not (out / fname).is_file() or crc32c_file(out / fname) != sh[key]:
                raise ConversionError(f"{out / fname}: missing or does not match its manifest entry (CRC-32C); "
                                      "pass --overwrite to convert again")
        srcs = sources[sh["source"]: sh["source"] + sh["num_sources"]]
        inputs = [InputFile(path=s["path"], bytes=s["bytes"], crc32c=s["crc32c"], records=s["records"],
                            skipped_records=s["skipped_records"], payload_format=s["format"],
                            span=tuple(s["span"]) if "span" in s else None) for s in srcs]
        first = inputs[0]
        results.append(SourceResult(
            path=first.path, bytes=sum(f.bytes for f in inputs), crc32c=first.crc32c if len(inputs) == 1 else "",
            records=sum(f.records for f in inputs), skipped_records=sum(f.skipped_records for f in inputs),
            scenarios=sh["scenarios"], samples=sh["samples"], skipped_targets=sh["skipped_targets"],
            shard=sh["file"], shard_bytes=sh["bytes"], shard_crc32c=sh["crc32c"], tracks_file=sh["tracks_file"],
            tracks_bytes=sh["tracks_bytes"], tracks_crc32c=sh["tracks_crc32c"], payload_format=first.payload_format,
            inputs=inputs if sh["num_sources"] > 1 or manifest.get("grouped") else [], span=first.span,
            skips=[list(k) for k in sh.get("skipped", [])]))
    return results


def _input_changed(f: InputFile) -> bool:
    """Whether an input differs from what a done-file recorded of it. Same size is given (the fingerprint holds
    every input's size). A local file's bytes are read again and their CRC-32C decides (a file rewritten in
    place can keep its size and get its old modification time back); a URL's unchanged modification time or
    ETag is trusted instead, since reading it again means downloading it again."""
    path = as_input(f.path)
    try:
        if is_url(f.path) and f.version is not None and input_version(path) == f.version:
            return False
        start, end = f.span if f.span is not None else (0, None)
        return not f.crc32c or input_crc32c(path, start, end) != f.crc32c
    except OSError:
        return True  # gone or unreadable: convert it again (and fail there, naming it)


def _kept_shards(staging: Path, tasks: Sequence[ShardTask],
                 changed: list[str] | None = None) -> dict[int, SourceResult]:
    """The finished shards of an interrupted run whose files still match their done-files and whose inputs have
    not changed since (the inputs that have are appended to `changed`)."""
    kept: dict[int, SourceResult] = {}
    for task in tasks:
        done = _done_file(staging, task.name)
        try:
            result = SourceResult.from_dict(json.loads(done.read_text()))
        except (OSError, ValueError, TypeError, KeyError):
            continue  # not finished (or its record is damaged): convert it again
        ok = all((staging / f).is_file() and (staging / f).stat().st_size == size and crc32c_file(staging / f) == crc
                 for f, size, crc in ((result.shard, result.shard_bytes, result.shard_crc32c),
                                      (result.tracks_file, result.tracks_bytes, result.tracks_crc32c)))
        if ok and result.shard == task.name:
            stale = [f.path for f in result.input_files() if _input_changed(f)]
            if stale:
                if changed is not None:
                    changed.extend(stale)
                continue
            kept[task.index] = result
    return kept


def plan_tasks(files: Sequence[Any], fmt: str, reader: SceneReader,
               group: Callable[[list[Path]], list[list[Path]]] | None, records_per_shard: int | None,
               ) -> list[ShardTask]:
    """The shards: one per input file, or per group of files, or per run of at most `records_per_shard`
    records of a file (files whose framing is not clean stay whole). A function of the inputs and options."""
    if group is not None:
        groups: list[tuple[list[Any], Span | None]] = [(g, None) for g in group(list(files))]
    elif records_per_shard:
        splitter = getattr(reader, "spans", None)
        if splitter is None:
            raise ConversionError("records per shard: this dataset's files cannot be cut (use its files per shard)")
        groups = []
        for f in files:
            spans = splitter(f, records_per_shard)
            if spans and len(spans) > 1:
                groups.extend(([f], span) for span in spans)
            else:
                groups.append(([f], None))
    else:
        groups = [([f], None) for f in files]
    n = len(groups)
    return [ShardTask(i, samples_file(i, n, fmt), tracks_file(i, n, fmt), tuple(str(f) for f in g), span)
            for i, (g, span) in enumerate(groups)]


def convert(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    dataset: str,
    reader: SceneReader,
    patterns: Sequence[str],
    config: VectorizeConfig,
    fmt: str = "parquet",
    overwrite: bool = False,
    progress: Callable[[int, int], None] | None = None,
    extra_manifest: dict[str, Any] | None = None,
    group: Callable[[list[Path]], list[list[Path]]] | None = None,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    resume: bool = False,
    records_per_shard: int | None = None,
    compression: str | None = None,
) -> ConversionSummary:
    """Convert input files to a shard folder. `progress(bytes_done, scenarios_done)` is called as work finishes.

    `group` (optional) splits the sorted input files into the files of each shard (e.g. `chunk_files`);
    by default every input file is its own shard. `workers` processes (or Ray tasks with `executor="ray"`,
    on the cluster at `address` if given) convert shards in parallel; `records_per_shard` cuts large files
    into shards of at most that many records (readers with `spans`: WOMD). `resume` continues an
    interrupted run of the same inputs and options. `compression`: a codec of
    `kemp_data.shards.writer.COMPRESSIONS[fmt]` (None: the format's default; recorded in the manifest). The
    output never depends on workers or executor.
    """
    if fmt not in FORMATS:
        raise ConversionError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    try:
        compression = resolve_compression(fmt, compression)
    except ValueError as exc:
        raise ConversionError(str(exc)) from None
    if executor not in EXECUTORS:
        raise ConversionError(f"unknown executor {executor!r} (choose from {', '.join(EXECUTORS)})")
    for option, value in (("max-neighbors", config.max_neighbors), ("max-polylines", config.max_polylines),
                          ("max-signals", config.max_signals)):
        if value < 1:  # a 0-size array column: Arrow's fixed-size lists cannot hold one
            raise ConversionError(f"--{option} must be >= 1, not {value}")
    if workers < 1:
        raise ConversionError(f"workers must be >= 1, not {workers}")
    if records_per_shard is not None and records_per_shard < 0:
        raise ConversionError(f"records per shard must be >= 1 (or 0: whole files), not {records_per_shard}")
    extra = {**(extra_manifest or {}), "compression": compression,
             **({"records_per_shard": records_per_shard} if records_per_shard else {})}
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
    staging = out / f"{_STAGING}{fp}"
    with _locked(out):
        owns_staging = keep_staging = False
        continue_from: Path | None = None
        try:
            continue_from, finished = _check_out(out, overwrite, resume, fp)
            if finished:
                summary.sources = _verify_complete(out, fp) or []
                summary.already_complete, summary.resumed_shards = True, len(summary.sources)
                return summary
            owns_staging = True
            for stale in _staging_dirs(out):
                if stale != continue_from:
                    shutil.rmtree(stale)  # only reached with --overwrite
            for sub in (_DONE, SAMPLES_DIR, TRACKS_DIR):
                (staging / sub).mkdir(parents=True, exist_ok=True)
            for tmp in staging.rglob(".*.tmp-*"):
                tmp.unlink()  # what a killed run was writing
            changed: list[str] = []
            kept = _kept_shards(staging, tasks, changed) if continue_from is not None else {}
            summary.resumed_shards, summary.changed_inputs = len(kept), changed
            job = Job(dataset=dataset, reader=reader, config=config, fmt=fmt, staging=str(staging),
                      grouped=group is not None, compression=compression)
            todo = [t for t in tasks if t.index not in kept]
            try:
                results = _run(job, todo, workers, executor, address, progress,
                               sum(r.bytes for r in kept.values()), sum(r.scenarios for r in kept.values()))
            except KeyboardInterrupt:
                keep_staging = True  # finished shards stay for --resume
                raise
            results.update(kept)
            summary.sources = [results[t.index] for t in tasks]
            summary.seconds = time.perf_counter() - t0
            if summary.scenarios == 0:
                raise ConversionError(_nothing_converted(summary, files))
            _commit(out, staging, summary, config, {**extra, "fingerprint": fp, "grouped": group is not None})
        except WorkerDied as exc:  # the finished shards are good: keep them for --resume, and say so
            done = _count_done(staging) if staging.is_dir() else 0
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


def _run(job: Job, todo: list[ShardTask], workers: int, executor: str, address: str | None,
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
    ex: Any = (_RayExecutor(workers, address, job) if executor == "ray" else _ProcessExecutor(workers, on_progress))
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


def _commit(out: Path, staging: Path, summary: ConversionSummary, config: VectorizeConfig,
            extra: dict[str, Any]) -> None:
    """Replace the folder's previous shards and manifest with the staged ones."""
    manifest = build_manifest(summary, config, extra)
    with _writing(staging / MANIFEST):
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n")
    old_manifest = out / MANIFEST
    if old_manifest.exists():
        old_manifest.unlink()  # from here the folder is visibly incomplete until the new manifest lands
    # The previous shards: this layout's, and a schema-version-1 folder's (files at the top).
    for pattern in [f"{sub}/part-*-of-*" for sub in (SAMPLES_DIR, TRACKS_DIR)] + ["part-*-of-*", "tracks-*-of-*"]:
        for old in out.glob(pattern):
            if old.is_file():
                old.unlink()
    for sub in (SAMPLES_DIR, TRACKS_DIR):
        (out / sub).mkdir(exist_ok=True)
    for src in summary.sources:
        os.replace(staging / src.shard, out / src.shard)
        os.replace(staging / src.tracks_file, out / src.tracks_file)
    os.replace(staging / MANIFEST, out / MANIFEST)
    shutil.rmtree(staging)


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


def build_manifest(summary: ConversionSummary, config: VectorizeConfig, extra: dict[str, Any]) -> dict[str, Any]:
    # Grouped shards list each of their input files as a source; `source` is the index of a shard's first.
    files = [f for s in summary.sources for f in (s.inputs or [s])]
    first_source, n = [], 0
    for s in summary.sources:
        first_source.append(n)
        n += len(s.inputs) or 1
    return {
        "schema": SCHEMA_NAME,
        "schema_version": SCHEMA_VERSION,
        "kemp_version": __version__,
        "dataset": summary.dataset,
        "format": summary.format,
        "config": config.to_dict(),
        "columns": {k: {"dtype": str(d), "shape": list(s)} for k, (d, s) in columns(config).items()},
        "sources": [{"path": s.path, "bytes": s.bytes, "crc32c": s.crc32c, "records": s.records,
                     "skipped_records": s.skipped_records, "format": s.payload_format,
                     **({"span": list(s.span)} if s.span is not None else {})} for s in files],
        "shards": [{"file": s.shard, "source": first_source[i], "num_sources": len(s.inputs) or 1,
                    "scenarios": s.scenarios, "samples": s.samples,
                    "skipped_targets": s.skipped_targets, "bytes": s.shard_bytes, "crc32c": s.shard_crc32c,
                    "tracks_file": s.tracks_file, "tracks_bytes": s.tracks_bytes, "tracks_crc32c": s.tracks_crc32c,
                    **({"skipped": s.skips} if s.skips else {})}
                   for i, s in enumerate(summary.sources)],
        "totals": {"scenarios": summary.scenarios, "samples": summary.samples,
                   "bytes_written": summary.bytes_written, "bytes_read": summary.bytes_read},
        **extra,
    }


def summary_dict(summary: ConversionSummary) -> dict[str, Any]:
    return {**asdict(summary), "scenarios": summary.scenarios, "samples": summary.samples,
            "bytes_written": summary.bytes_written}
