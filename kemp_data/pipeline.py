"""Conversion pipeline: input files → shard tasks → an executor → a shard folder with a manifest.

One shard per input file (`part-00003-of-00016` is input file 3 of 16, in sorted order), so a shard is a
pure function of its source. Datasets with one small file per scenario (Argoverse) pass a `group` function
instead: shard i then holds the i-th group of files (see `chunk_files`), still a pure function of its
sources. Because of that, the output does not depend on how the work is spread:

- `workers=1` converts shard after shard in this process;
- `workers=N` runs the shards on N local processes, and `executor="ray"` as Ray tasks (a local Ray
  instance or a cluster). When there are fewer shards than workers can use, shards are cut into pieces
  (record spans of one TFRecord file, or runs of a group's files); a piece's samples go to a temporary file,
  and once all its pieces are done one task writes the shard from them, in order, through the same writer
  a serial run uses. Shards, tracks tables and the manifest are byte for byte those of a one-worker run.

Every shard is written into a staging folder inside the output folder (`.staging-<fingerprint>`, named
after the inputs and options), under a temporary name renamed when complete, and recorded in a small
done-file with its CRC-32C. Only when every shard is done do they move into place and the manifest is
written (last). A failed run leaves the output folder as it was. An interrupted one (Ctrl-C, SIGTERM,
SIGKILL, a power cut) leaves its staging folder: `resume=True` keeps the shards whose files still match
their done-files and redoes the rest. A lock file keeps two runs from writing the same folder at once.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import math
import os
import pickle
import queue
import shutil
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

from kemp_data import __version__
from kemp_data.io.crc import combine_hex
from kemp_data.io.fs import as_input, expand_url, input_identity, input_size, is_url
from kemp_data.io.tfrecord import ReadStats, Span
from kemp_data.scene import Scene
from kemp_data.shards.reader import MANIFEST
from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION, columns
from kemp_data.shards.tracks import ScenarioTracks, TracksWriter, tracks_name
from kemp_data.shards.writer import EXTENSION, FORMATS, ShardWriter, crc32c_file, shard_name
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import vectorize_scene

EXECUTORS = ("local", "ray")
LOCK = ".kemp-lock"
_STAGING = ".staging-"
_DONE = "done"  # sub-folder of the staging folder: one JSON per finished shard
_PIECES = "pieces"  # sub-folder of the staging folder: finished pieces of shards not yet written


class ConversionError(RuntimeError):
    """The conversion cannot run or stopped; the message names the file or record at fault."""


class SceneReader(Protocol):
    """Turns one input file (or a span of it) into scenes, filling the ReadStats it is given.

    Readers are sent to worker processes, so they must pickle (a dataclass of options, not a closure).
    A reader that can cut a file into record spans also has `spans(path, pieces) -> list[Span] | None`.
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

    @staticmethod
    def from_dict(d: dict[str, Any]) -> SourceResult:
        return SourceResult(**{**d, "inputs": [InputFile(**f) for f in d.get("inputs", [])]})


@dataclass
class ConversionSummary:
    out_dir: str
    dataset: str
    format: str
    sources: list[SourceResult] = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 1
    executor: str = "local"
    resumed_shards: int = 0  # shards kept from an interrupted run (resume)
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
        how = f"{self.workers} worker(s)" + (" on Ray" if self.executor == "ray" else "")
        lines = [
            f"wrote {len(self.sources)} shard(s) to {self.out_dir}",
            f"  scenarios {self.scenarios}, samples {self.samples}, "
            f"bytes read {self.bytes_read:,}, bytes written {self.bytes_written:,}, "
            f"{self.seconds:.2f} s ({rate:.1f} scenarios/s) on {how}",
        ]
        if self.resumed_shards:
            lines.append(f"  resumed: {self.resumed_shards} of {len(self.sources)} shard(s) were kept from the "
                         "interrupted run (verified by CRC-32C); the rest were converted now")
        if self.skipped_records:
            lines.append(f"  skipped {self.skipped_records} corrupt record(s) (--skip-corrupt)")
        other = sorted({s.payload_format for s in self.sources if s.payload_format not in ("", "Scenario")})
        for fmt in other:
            n = sum(1 for s in self.sources if s.payload_format == fmt)
            lines.append(f"  {n} input file(s) were in the {fmt} format and were converted from it")
        if self.skipped_targets:
            lines.append(f"  skipped {self.skipped_targets} target(s) not valid at the current step")
        return "\n".join(lines)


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
    name: str  # part-00003-of-00016.parquet
    tracks: str  # tracks-00003-of-00016.parquet
    files: tuple[str, ...]


@dataclass(frozen=True)
class Piece:
    """Part of a shard: a span of its one TFRecord file, or a run of its files."""

    shard: int
    index: int
    files: tuple[tuple[str, Span | None], ...]


@dataclass(frozen=True)
class Job:
    """What every task needs; sent once to each worker."""

    dataset: str
    reader: SceneReader
    config: VectorizeConfig
    fmt: str
    staging: str
    grouped: bool


def fingerprint(dataset: str, fmt: str, config: VectorizeConfig, extra: dict[str, Any],
                groups: Sequence[Sequence[Path]]) -> str:
    """A hash of everything the output depends on: inputs (absolute path, size), dataset, format, options."""
    spec = {
        "schema_version": SCHEMA_VERSION, "kemp_version": __version__, "dataset": dataset, "format": fmt,
        "config": config.to_dict(), "extra": extra,
        "shards": [[[input_identity(p), input_size(p)] for p in g] for g in groups],
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------------------------------
# Tasks: plain functions of picklable arguments, run in this process, in worker processes or as Ray tasks

_progress_queue: Any = None  # set in worker processes by _init_worker


def _init_worker(progress_queue: Any) -> None:
    import signal

    global _progress_queue
    _progress_queue = progress_queue
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver handles Ctrl-C and stops the workers
    with contextlib.suppress(Exception):  # Linux: die with the parent rather than write on as an orphan
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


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
    reason = exc.strerror or str(exc)
    code = exc.errno
    if code is None:  # pyarrow reports I/O errors without errno; recognise the common ones by their text
        text = str(exc).lower()
        code = (errno.ENOSPC if "no space left" in text else errno.EFBIG if "file too large" in text
                else errno.EDQUOT if "quota" in text else None)
    if code in (errno.ENOSPC, errno.EDQUOT):
        reason = "no space left on the output device"
    elif code == errno.EFBIG:
        reason = "file too large for the output file system or the process's file size limit"
    elif code in (errno.EROFS, errno.EACCES, errno.EPERM):
        reason = "output is not writable"
    for folder in path.parents:  # name the shard being written by the name it will have
        if folder.name.startswith(_STAGING):
            name = path.name.split(".piece-")[0]
            path = folder.parent / (name[: -len(".json")] if name.endswith(".json") else name)
            break
    return ConversionError(f"{path}: cannot write the shard: {reason}; no shard of this run was committed")


@contextlib.contextmanager
def _writing(path: Path) -> Iterator[None]:
    """Turn OSErrors raised while writing `path` into a ConversionError naming it (read errors keep theirs)."""
    try:
        yield
    except OSError as exc:
        if exc.filename is not None and not str(exc.filename).startswith(str(path.parent)):
            raise  # an input file could not be read: its own message names it
        raise _write_error(path, exc) from exc


def _finish(job: Job, task: ShardTask, inputs: list[InputFile], scenarios: int, samples: int,
            skipped_targets: int) -> SourceResult:
    staging = Path(job.staging)
    first = inputs[0]
    result = SourceResult(
        path=first.path, bytes=sum(f.bytes for f in inputs), crc32c=first.crc32c if len(inputs) == 1 else "",
        records=sum(f.records for f in inputs), skipped_records=sum(f.skipped_records for f in inputs),
        scenarios=scenarios, samples=samples, skipped_targets=skipped_targets, shard=task.name,
        shard_bytes=(staging / task.name).stat().st_size, shard_crc32c=crc32c_file(staging / task.name),
        tracks_file=task.tracks, tracks_bytes=(staging / task.tracks).stat().st_size,
        tracks_crc32c=crc32c_file(staging / task.tracks), payload_format=first.payload_format,
        inputs=inputs if job.grouped else [],
    )
    done = staging / _DONE / f"{task.name}.json"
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
    with _writing(staging / task.name):
        with ShardWriter(staging / task.name, job.config, job.fmt) as writer, \
                TracksWriter(staging / task.tracks) as twriter:
            for name in task.files:
                path = as_input(name)
                stats = ReadStats()
                for scene in job.reader(path, stats):  # type: ignore[arg-type]
                    batch, skipped = vectorize_scene(scene, job.config)
                    writer.write(batch)
                    twriter.write(ScenarioTracks.from_scene(scene))
                    scenarios += 1
                    samples += len(batch["track_id"])
                    skipped_targets += skipped
                    report(done_bytes + stats.bytes_read, scenarios)
                size = input_size(path)
                done_bytes += size
                inputs.append(InputFile(path=name, bytes=size, crc32c=stats.crc32c, records=stats.records,
                                        skipped_records=stats.skipped, payload_format=stats.payload_format))
        report(done_bytes, scenarios, final=True)
        return _finish(job, task, inputs, scenarios, samples, skipped_targets)


@dataclass
class PieceInput:
    path: str
    span: Span | None
    bytes: int  # bytes of the span (or of the whole file)
    crc32c: str  # of those bytes
    records: int
    skipped_records: int
    payload_format: str


@dataclass
class PieceResult:
    shard: int
    index: int
    file: str
    inputs: list[PieceInput]
    scenarios: int
    samples: int
    skipped_targets: int


def _piece_file(job: Job, task_name: str, index: int) -> Path:
    return Path(job.staging) / _PIECES / f"{task_name}.piece-{index:05d}.pkl"


def write_piece(job: Job, task: ShardTask, piece: Piece) -> PieceResult:
    """Read and vectorize one piece of a shard into a temporary file of pickled (batch, tracks) per scenario."""
    out = _piece_file(job, task.name, piece.index)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    report = _Reporter(f"{task.name}#{piece.index}", None)
    scenarios = samples = skipped_targets = 0
    done_bytes = 0
    inputs: list[PieceInput] = []
    with _writing(out):
        try:
            with open(tmp, "wb") as f:
                for name, span in piece.files:
                    path = as_input(name)
                    stats = ReadStats()
                    start = span.start if span is not None else 0
                    for scene in job.reader(path, stats, span):
                        batch, skipped = vectorize_scene(scene, job.config)
                        pickle.dump((batch, ScenarioTracks.from_scene(scene)), f, protocol=pickle.HIGHEST_PROTOCOL)
                        scenarios += 1
                        samples += len(batch["track_id"])
                        skipped_targets += skipped
                        report(done_bytes + stats.bytes_read - start, scenarios)
                    nbytes = span.end - span.start if span is not None else input_size(path)
                    done_bytes += nbytes
                    inputs.append(PieceInput(name, span, nbytes, stats.crc32c, stats.records, stats.skipped,
                                             stats.payload_format))
            os.replace(tmp, out)
        finally:
            tmp.unlink(missing_ok=True)
    report(done_bytes, scenarios, final=True)
    return PieceResult(task.index, piece.index, str(out), inputs, scenarios, samples, skipped_targets)


def assemble_shard(job: Job, task: ShardTask, pieces: list[PieceResult]) -> SourceResult:
    """Write a shard from its finished pieces, in order, through the same writers as `write_shard`."""
    staging = Path(job.staging)
    pieces = sorted(pieces, key=lambda p: p.index)
    with _writing(staging / task.name):
        with ShardWriter(staging / task.name, job.config, job.fmt) as writer, \
                TracksWriter(staging / task.tracks) as twriter:
            for piece in pieces:
                with open(piece.file, "rb") as f:
                    while True:
                        try:
                            batch, tracks = pickle.load(f)
                        except EOFError:
                            break
                        writer.write(batch)
                        twriter.write(tracks)
        # One InputFile per input file: the pieces of a file (spans, in order) combine into it.
        inputs: list[InputFile] = []
        parts: dict[str, list[PieceInput]] = {}
        for piece in pieces:
            for pi in piece.inputs:
                parts.setdefault(pi.path, []).append(pi)
        for name in task.files:
            ps = parts[name]
            formats = {p.payload_format for p in ps if p.payload_format}
            if len(formats) > 1:
                raise ConversionError(f"{name}: records of more than one format ({', '.join(sorted(formats))}); "
                                      "a file holds one format")
            crc = ps[0].crc32c if len(ps) == 1 else combine_hex([(p.crc32c, p.bytes) for p in ps])
            inputs.append(InputFile(path=name, bytes=sum(p.bytes for p in ps), crc32c=crc,
                                    records=sum(p.records for p in ps),
                                    skipped_records=sum(p.skipped_records for p in ps),
                                    payload_format=formats.pop() if formats else ""))
        result = _finish(job, task, inputs, sum(p.scenarios for p in pieces), sum(p.samples for p in pieces),
                         sum(p.skipped_targets for p in pieces))
    for piece in pieces:
        Path(piece.file).unlink(missing_ok=True)
    return result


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
            ctx.set_forkserver_preload(["kemp_data.pipeline", "kemp_data.womd", "kemp_data.av1", "kemp_data.av2"])
        self._queue = ctx.Queue()
        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                         initargs=(self._queue,))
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
            raise ConversionError("a worker process died (killed, or out of memory?); the shards finished so "
                                  "far are kept: run again with --resume to continue") from None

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
                kwargs["num_cpus"] = workers
            try:
                ray.init(**kwargs)
            except Exception as exc:  # noqa: BLE001 - Ray raises many kinds; the user needs the message
                raise ConversionError(f"cannot start or reach Ray{f' at {address}' if address else ''}: "
                                      f"{str(exc).splitlines()[0]}") from None
        self._remote = {fn: ray.remote(fn) for fn in (write_shard, write_piece, assemble_shard)}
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
            raise ConversionError("a Ray worker died (killed, or out of memory?); the shards finished so far "
                                  "are kept: run again with --resume to continue") from None

    def close(self, *, abort: bool) -> None:
        if self._started:
            self._ray.shutdown()


# ----------------------------------------------------------------------------------------------------------------
# The driver


def _staging_dirs(out: Path) -> list[Path]:
    return sorted(p for p in out.glob(f"{_STAGING}*") if p.is_dir()) if out.is_dir() else []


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
    lock_path = out / LOCK
    with open(lock_path, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ConversionError(f"{out}: another conversion is writing to this folder right now") from None
        try:
            yield
        finally:
            with contextlib.suppress(OSError):
                lock_path.unlink()
            fcntl.flock(f, fcntl.LOCK_UN)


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
                            skipped_records=s["skipped_records"], payload_format=s["format"]) for s in srcs]
        first = inputs[0]
        results.append(SourceResult(
            path=first.path, bytes=sum(f.bytes for f in inputs), crc32c=first.crc32c if len(inputs) == 1 else "",
            records=sum(f.records for f in inputs), skipped_records=sum(f.skipped_records for f in inputs),
            scenarios=sh["scenarios"], samples=sh["samples"], skipped_targets=sh["skipped_targets"],
            shard=sh["file"], shard_bytes=sh["bytes"], shard_crc32c=sh["crc32c"], tracks_file=sh["tracks_file"],
            tracks_bytes=sh["tracks_bytes"], tracks_crc32c=sh["tracks_crc32c"], payload_format=first.payload_format,
            inputs=inputs if sh["num_sources"] > 1 or manifest.get("grouped") else []))
    return results


def _kept_shards(staging: Path, tasks: Sequence[ShardTask]) -> dict[int, SourceResult]:
    """The finished shards of an interrupted run whose files still match their done-files."""
    kept: dict[int, SourceResult] = {}
    for task in tasks:
        done = staging / _DONE / f"{task.name}.json"
        try:
            result = SourceResult.from_dict(json.loads(done.read_text()))
        except (OSError, ValueError, TypeError, KeyError):
            continue  # not finished (or its record is damaged): convert it again
        ok = all((staging / f).is_file() and (staging / f).stat().st_size == size and crc32c_file(staging / f) == crc
                 for f, size, crc in ((result.shard, result.shard_bytes, result.shard_crc32c),
                                      (result.tracks_file, result.tracks_bytes, result.tracks_crc32c)))
        if ok and result.shard == task.name:
            kept[task.index] = result
    return kept


def _plan_pieces(job: Job, todo: Sequence[ShardTask], workers: int,
                 pieces_per_shard: int | None) -> dict[int, list[Piece]]:
    """Pieces of the shards to be cut (a shard absent here is one task). Cutting pays off only when there are
    fewer shards than about 4 per worker (idle workers at the end of the run otherwise)."""
    if pieces_per_shard is None:
        if workers <= 1 or len(todo) >= 4 * workers:
            return {}
        pieces_per_shard = math.ceil(4 * workers / len(todo))
    if pieces_per_shard <= 1:
        return {}
    plan: dict[int, list[Piece]] = {}
    splitter = getattr(job.reader, "spans", None)
    for task in todo:
        if len(task.files) == 1:
            spans = splitter(as_input(task.files[0]), pieces_per_shard) if splitter is not None else None
            if spans and len(spans) > 1:
                plan[task.index] = [Piece(task.index, i, ((task.files[0], s),)) for i, s in enumerate(spans)]
        else:
            k = min(pieces_per_shard, len(task.files))
            cuts = [round(i * len(task.files) / k) for i in range(k + 1)]
            plan[task.index] = [Piece(task.index, i, tuple((f, None) for f in task.files[a:b]))
                                for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:], strict=True))]
    return plan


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
    pieces_per_shard: int | None = None,
) -> ConversionSummary:
    """Convert input files to a shard folder. `progress(bytes_done, scenarios_done)` is called as work finishes.

    `group` (optional) splits the sorted input files into the files of each shard (e.g. `chunk_files`);
    by default every input file is its own shard. `workers` processes (or Ray tasks with `executor="ray"`,
    on the cluster at `address` if given) convert shards in parallel; `pieces_per_shard` forces cutting
    shards into pieces (by default only when there are few shards per worker). `resume` continues an
    interrupted run of the same inputs and options. The output never depends on workers or executor.
    """
    if fmt not in FORMATS:
        raise ConversionError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    if executor not in EXECUTORS:
        raise ConversionError(f"unknown executor {executor!r} (choose from {', '.join(EXECUTORS)})")
    if workers < 1:
        raise ConversionError(f"workers must be >= 1, not {workers}")
    extra = extra_manifest or {}
    files = expand_inputs(inputs, patterns)
    if group is not None and any(is_url(f) for f in files):
        raise ConversionError(f"{next(f for f in files if is_url(f))}: URL inputs are read for WOMD TFRecords; "
                              f"copy or mount {dataset} data on a local or shared file system")
    groups = group(files) if group is not None else [[f] for f in files]
    tasks = [ShardTask(i, shard_name(i, len(groups), fmt), tracks_name(shard_name(i, len(groups), fmt)),
                       tuple(str(f) for f in g)) for i, g in enumerate(groups)]
    fp = fingerprint(dataset, fmt, config, extra, groups)
    out = Path(out_dir)
    t0 = time.perf_counter()
    summary = ConversionSummary(out_dir=str(out), dataset=dataset, format=fmt, workers=workers, executor=executor)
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
            for sub in (_DONE, _PIECES):
                (staging / sub).mkdir(parents=True, exist_ok=True)
            for tmp in staging.rglob(".*.tmp-*"):
                tmp.unlink()  # what a killed run was writing
            kept = _kept_shards(staging, tasks) if continue_from is not None else {}
            summary.resumed_shards = len(kept)
            job = Job(dataset=dataset, reader=reader, config=config, fmt=fmt, staging=str(staging),
                      grouped=group is not None)
            todo = [t for t in tasks if t.index not in kept]
            try:
                results = _run(job, todo, workers, executor, address, pieces_per_shard, progress,
                               sum(r.bytes for r in kept.values()), sum(r.scenarios for r in kept.values()))
            except KeyboardInterrupt:
                keep_staging = True  # finished shards stay for --resume
                raise
            results.update(kept)
            summary.sources = [results[t.index] for t in tasks]
            summary.seconds = time.perf_counter() - t0
            _commit(out, staging, summary, config, {**extra, "fingerprint": fp, "grouped": group is not None})
        except BaseException:
            if owns_staging and not keep_staging:
                shutil.rmtree(staging, ignore_errors=True)
            if created and not keep_staging:
                shutil.rmtree(out, ignore_errors=True)
            raise
    return summary


def _run(job: Job, todo: list[ShardTask], workers: int, executor: str, address: str | None,
         pieces_per_shard: int | None, progress: Callable[[int, int], None] | None, base_bytes: int,
         base_scenarios: int) -> dict[int, SourceResult]:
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
    if executor == "local" and workers == 1 and not pieces_per_shard:
        for task in todo:  # in this process, in order
            results[task.index] = write_shard(job, task, on_progress)
        return results
    pieces = _plan_pieces(job, todo, workers, pieces_per_shard)
    ex: Any = (_RayExecutor(workers, address, job) if executor == "ray" else _ProcessExecutor(workers, on_progress))
    pending: dict[Any, tuple[str, ShardTask]] = {}
    finished_pieces: dict[int, list[PieceResult]] = {}
    abort = True
    try:
        for task in todo:
            if task.index in pieces:
                for piece in pieces[task.index]:
                    pending[ex.submit(write_piece, job, task, piece)] = ("piece", task)
            else:
                pending[ex.submit(write_shard, job, task)] = ("shard", task)
        while pending:
            for handle in ex.wait(list(pending)):
                kind, task = pending.pop(handle)
                r = ex.result(handle)
                if executor == "ray" and (kind == "piece" or task.index not in pieces):  # Ray tasks report once
                    key = f"{task.name}#{r.index}" if kind == "piece" else task.name
                    on_progress(key, sum(i.bytes for i in r.inputs) if kind == "piece" else r.bytes, r.scenarios)
                if kind == "piece":
                    finished_pieces.setdefault(task.index, []).append(r)
                    if len(finished_pieces[task.index]) == len(pieces[task.index]):
                        pending[ex.submit(assemble_shard, job, task, finished_pieces.pop(task.index))] = \
                            ("shard", task)
                else:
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
    for pattern in [f"part-*-of-*{ext}" for ext in EXTENSION.values()] + ["tracks-*-of-*.parquet"]:
        for old in out.glob(pattern):
            old.unlink()
    for src in summary.sources:
        os.replace(staging / src.shard, out / src.shard)
        os.replace(staging / src.tracks_file, out / src.tracks_file)
    os.replace(staging / MANIFEST, out / MANIFEST)
    shutil.rmtree(staging)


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
                     "skipped_records": s.skipped_records, "format": s.payload_format} for s in files],
        "shards": [{"file": s.shard, "source": first_source[i], "num_sources": len(s.inputs) or 1,
                    "scenarios": s.scenarios, "samples": s.samples,
                    "skipped_targets": s.skipped_targets, "bytes": s.shard_bytes, "crc32c": s.shard_crc32c,
                    "tracks_file": s.tracks_file, "tracks_bytes": s.tracks_bytes, "tracks_crc32c": s.tracks_crc32c}
                   for i, s in enumerate(summary.sources)],
        "totals": {"scenarios": summary.scenarios, "samples": summary.samples,
                   "bytes_written": summary.bytes_written, "bytes_read": summary.bytes_read},
        **extra,
    }


def summary_dict(summary: ConversionSummary) -> dict[str, Any]:
    return {**asdict(summary), "scenarios": summary.scenarios, "samples": summary.samples,
            "bytes_written": summary.bytes_written}
