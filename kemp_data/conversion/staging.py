"""The output folder's life: the lock, the staging folder and its done-files, resume checks, the commit.

Every shard is written into a staging folder inside the output folder (`.staging-<fingerprint>`, named after
the inputs and options), under a temporary name renamed when complete, and recorded in a small done-file
with its CRC-32C. Only when every shard is done do they move into place and the manifest is written (last).
A failed run leaves the output folder as it was. An interrupted one (Ctrl-C, SIGTERM, SIGKILL of the driver,
a worker killed under it), and a failed resumed one, leave the staging folder: a resume keeps the shards
whose files still match their done-files and redoes the rest. Nothing is fsynced (docs/scale.md#resuming).
A lock (flock) keeps two runs from writing the same folder at once.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from kemp_data import __version__
from kemp_data.conversion.plan import ShardTask
from kemp_data.conversion.results import ConversionError, ConversionSummary, InputFile, SourceResult
from kemp_data.io.atomic import write_failure_reason
from kemp_data.io.fs import RemoteError, as_input, input_crc32c, input_version, is_url
from kemp_data.shards.manifest import MANIFEST, MAPS_DIR, SAMPLES_DIR, TRACKS_DIR, crc32c_file, entry_files
from kemp_data.shards.schema import SCHEMA_NAME, columns, schema_version
from kemp_data.vectorize.config import VectorizeConfig

LOCK = ".kemp-lock"
STAGING_PREFIX = ".staging-"
DONE_DIR = "done"  # sub-folder of the staging folder: one JSON per finished shard


def write_error(path: Path, exc: OSError) -> ConversionError:
    """A clear one-line error for a failed write (full disk, quota, file size limit, read-only folder)."""
    reason = write_failure_reason(exc)
    for folder in path.parents:  # name the shard being written by the name it will have
        if folder.name.startswith(STAGING_PREFIX):
            rel = path.relative_to(folder)
            if rel.parts[0] == DONE_DIR:  # a done-file: name its shard
                rel = Path(SAMPLES_DIR) / rel.name.removesuffix(".json")
            path = folder.parent / rel
            break
    return ConversionError(f"{path}: cannot write the shard: {reason}; no shard of this run was committed")


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """Turn OSErrors raised while writing `path` into a ConversionError naming it (read errors keep theirs)."""
    try:
        yield
    except RemoteError:
        raise  # a URL input could not be read: its message names it
    except OSError as exc:
        if exc.filename is not None and not str(exc.filename).startswith(str(path.parent)):
            raise  # an input file could not be read: its own message names it
        raise write_error(path, exc) from exc


def staging_dirs(out: Path) -> list[Path]:
    return sorted(p for p in out.glob(f"{STAGING_PREFIX}*") if p.is_dir()) if out.is_dir() else []


def done_file(staging: Path, shard: str) -> Path:
    """The done-file of a shard (`samples/part-...` → `done/part-....json`)."""
    return staging / DONE_DIR / f"{Path(shard).name}.json"


def count_done(staging: Path) -> int:
    return len(list((staging / DONE_DIR).glob("*.json")))


def visible_files(out: Path) -> list[Path]:
    return [p for p in out.iterdir() if not p.name.startswith(".")]


@contextlib.contextmanager
def lock_folder(out: Path) -> Iterator[None]:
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


def check_out(out: Path, overwrite: bool, resume: bool, fp: str) -> tuple[Path | None, bool]:
    """What to do with the output folder: (the staging folder to continue, or None; whether `out` holds a
    finished conversion that resume should verify instead of converting). Raises when the folder holds
    something this run must not touch. Deletes nothing."""
    ours = out / f"{STAGING_PREFIX}{fp}"
    staged = staging_dirs(out)
    if resume and ours in staged:
        return ours, False
    if staged and not overwrite:
        s = staged[0]
        if resume:
            raise ConversionError(
                f"{out}: holds an interrupted conversion of other inputs or options ({s.name}); resume continues "
                "only the same command (same inputs and options), or pass --overwrite to discard it")
        raise ConversionError(f"{out}: holds an interrupted conversion ({count_done(s)} shard(s) finished); "
                              "pass --resume to continue it, or --overwrite to discard it and start over")
    if visible_files(out):
        if resume and not overwrite and (out / MANIFEST).exists():
            return None, True
        if not overwrite:
            raise ConversionError(f"{out}: output folder exists and is not empty (pass --overwrite to replace it)")
        if not (out / MANIFEST).exists():
            raise ConversionError(f"{out}: not a kemp shard folder (no {MANIFEST}); refusing to overwrite it")
    return None, False


def verify_complete(out: Path, fp: str) -> list[SourceResult] | None:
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
        for fname, _, crc, _ in entry_files(sh):
            if not (out / fname).is_file() or crc32c_file(out / fname) != crc:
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
            skips=[list(k) for k in sh.get("skipped", [])],
            **{k: sh[k] for k in ("maps_file", "maps_bytes", "maps_crc32c", "maps_rows") if k in sh}))
    return results


def input_changed(f: InputFile) -> bool:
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


def kept_shards(staging: Path, tasks: Sequence[ShardTask], changed: list[str] | None = None, *,
                map_layout: str = "samples") -> dict[int, SourceResult]:
    """The finished shards of an interrupted run whose files still match their done-files and whose inputs have
    not changed since (the inputs that have are appended to `changed`); a shard of the run's map layout only
    (with its map table exactly where the layout is "table")."""
    kept: dict[int, SourceResult] = {}
    for task in tasks:
        done = done_file(staging, task.name)
        try:
            result = SourceResult.from_dict(json.loads(done.read_text()))
        except (OSError, ValueError, TypeError, KeyError):
            continue  # not finished (or its record is damaged): convert it again
        ok = all((staging / f).is_file() and (staging / f).stat().st_size == size and crc32c_file(staging / f) == crc
                 for f, size, crc in result.files())
        if ok and result.shard == task.name and bool(result.maps_file) == (map_layout == "table"):
            stale = [f.path for f in result.input_files() if input_changed(f)]
            if stale:
                if changed is not None:
                    changed.extend(stale)
                continue
            kept[task.index] = result
    return kept


def commit(out: Path, staging: Path, summary: ConversionSummary, config: VectorizeConfig,
            extra: dict[str, Any]) -> None:
    """Replace the folder's previous shards and manifest with the staged ones."""
    manifest = build_manifest(summary, config, extra)
    with writing(staging / MANIFEST):
        (staging / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=False) + "\n")
    old_manifest = out / MANIFEST
    if old_manifest.exists():
        old_manifest.unlink()  # from here the folder is visibly incomplete until the new manifest lands
    # The previous shards: this layout's, and a schema-version-1 folder's (files at the top).
    subs = (SAMPLES_DIR, TRACKS_DIR, MAPS_DIR)
    for pattern in [f"{sub}/part-*-of-*" for sub in subs] + ["part-*-of-*", "tracks-*-of-*"]:
        for old in out.glob(pattern):
            if old.is_file():
                old.unlink()
    with contextlib.suppress(OSError):
        (out / MAPS_DIR).rmdir()  # a previous table-layout folder's, now empty
    for sub in subs[:2] + ((MAPS_DIR,) if any(src.maps_file for src in summary.sources) else ()):
        (out / sub).mkdir(exist_ok=True)
    for src in summary.sources:
        for rel, _, _ in src.files():
            os.replace(staging / rel, out / rel)
    os.replace(staging / MANIFEST, out / MANIFEST)
    shutil.rmtree(staging)


def build_manifest(summary: ConversionSummary, config: VectorizeConfig, extra: dict[str, Any]) -> dict[str, Any]:
    # Grouped shards list each of their input files as a source; `source` is the index of a shard's first.
    files = summary.source_files()
    first_source, n = [], 0
    for s in summary.sources:
        first_source.append(n)
        n += len(s.inputs) or 1
    return {
        "schema": SCHEMA_NAME,
        "schema_version": schema_version(extra.get("map_layout", "samples")),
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
                    **({"maps_file": s.maps_file, "maps_bytes": s.maps_bytes, "maps_crc32c": s.maps_crc32c,
                        "maps_rows": s.maps_rows} if s.maps_file else {}),
                    **({"skipped": s.skips} if s.skips else {})}
                   for i, s in enumerate(summary.sources)],
        "totals": {"scenarios": summary.scenarios, "samples": summary.samples,
                   "bytes_written": summary.bytes_written, "bytes_read": summary.bytes_read},
        **extra,
    }
