"""Conversion pipeline: input files → scenes → samples → shard folder with a manifest.

One shard per input file (`part-00003-of-00016` is input file 3 of 16, in sorted order), so a shard is a
pure function of its source. Datasets with one small file per scenario (Argoverse) pass a `group` function
instead: shard i then holds the i-th group of files (see `chunk_files`), still a pure function of its
sources. Shards are first written into a staging folder inside the output folder (each under a temporary
name, renamed when complete); only when every shard is done do they move into place and the manifest is
written. A failed run leaves the output folder as it was.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from kemp_data import __version__
from kemp_data.io.tfrecord import ReadStats
from kemp_data.scene import Scene
from kemp_data.shards.reader import MANIFEST
from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION, columns
from kemp_data.shards.tracks import ScenarioTracks, TracksWriter, tracks_name
from kemp_data.shards.writer import EXTENSION, FORMATS, ShardWriter, crc32c_file, shard_name
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.vectorize.sample import vectorize_scene


class ConversionError(RuntimeError):
    """The conversion cannot run or stopped; the message names the file or record at fault."""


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


@dataclass
class ConversionSummary:
    out_dir: str
    dataset: str
    format: str
    sources: list[SourceResult] = field(default_factory=list)
    seconds: float = 0.0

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
        rate = self.scenarios / self.seconds if self.seconds > 0 else float("nan")
        lines = [
            f"wrote {len(self.sources)} shard(s) to {self.out_dir}",
            f"  scenarios {self.scenarios}, samples {self.samples}, "
            f"bytes read {self.bytes_read:,}, bytes written {self.bytes_written:,}, "
            f"{self.seconds:.2f} s ({rate:.1f} scenarios/s)",
        ]
        if self.skipped_records:
            lines.append(f"  skipped {self.skipped_records} corrupt record(s) (--skip-corrupt)")
        other = sorted({s.payload_format for s in self.sources if s.payload_format not in ("", "Scenario")})
        for fmt in other:
            n = sum(1 for s in self.sources if s.payload_format == fmt)
            lines.append(f"  {n} input file(s) were in the {fmt} format and were converted from it")
        if self.skipped_targets:
            lines.append(f"  skipped {self.skipped_targets} target(s) not valid at the current step")
        return "\n".join(lines)


# A reader turns one input file into scenes, filling the ReadStats it is given.
SceneReader = Callable[[Path, ReadStats], Iterator[Scene]]


def expand_inputs(inputs: Sequence[str | os.PathLike[str]], patterns: Sequence[str]) -> list[Path]:
    """Files given directly, plus the files of given folders whose names match `patterns`; sorted, unique."""
    files: set[Path] = set()
    for item in inputs:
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
    return sorted(files)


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


def _prepare_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise ConversionError(f"{out_dir}: exists and is not a folder")
    if out_dir.exists() and any(p for p in out_dir.iterdir() if not p.name.startswith(".staging-")):
        if not overwrite:
            raise ConversionError(f"{out_dir}: output folder exists and is not empty (pass --overwrite to replace it)")
        if not (out_dir / MANIFEST).exists():
            raise ConversionError(f"{out_dir}: not a kemp shard folder (no {MANIFEST}); refusing to overwrite it")
    out_dir.mkdir(parents=True, exist_ok=True)
    if not os.access(out_dir, os.W_OK):
        raise ConversionError(f"{out_dir}: output folder is not writable")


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
) -> ConversionSummary:
    """Convert input files to a shard folder. `progress(bytes_done, scenarios_done)` is called per scenario.

    `group` (optional) splits the sorted input files into the files of each shard (e.g. `chunk_files`);
    by default every input file is its own shard.
    """
    if fmt not in FORMATS:
        raise ConversionError(f"unknown format {fmt!r} (choose from {', '.join(FORMATS)})")
    files = expand_inputs(inputs, patterns)
    tasks = group(files) if group is not None else [[f] for f in files]
    out = Path(out_dir)
    created = not out.exists()
    _prepare_out(out, overwrite)
    staging = out / f".staging-{uuid.uuid4().hex[:12]}"
    staging.mkdir()
    summary = ConversionSummary(out_dir=str(out), dataset=dataset, format=fmt)
    t0 = time.perf_counter()
    done_bytes, done_scenarios = 0, 0
    try:
        for i, task in enumerate(tasks):
            name = shard_name(i, len(tasks), fmt)
            tname = tracks_name(name)
            scenarios = samples = skipped_targets = 0
            task_inputs: list[InputFile] = []
            with ShardWriter(staging / name, config, fmt) as writer, TracksWriter(staging / tname) as twriter:
                for path in task:
                    stats = ReadStats()
                    for scene in reader(path, stats):
                        batch, skipped = vectorize_scene(scene, config)
                        writer.write(batch)
                        twriter.write(ScenarioTracks.from_scene(scene))
                        scenarios += 1
                        samples += len(batch["track_id"])
                        skipped_targets += skipped
                        if progress is not None:
                            progress(done_bytes + stats.bytes_read, done_scenarios + scenarios)
                    done_bytes += path.stat().st_size
                    task_inputs.append(InputFile(
                        path=str(path), bytes=path.stat().st_size, crc32c=stats.crc32c, records=stats.records,
                        skipped_records=stats.skipped, payload_format=stats.payload_format))
            done_scenarios += scenarios
            first = task_inputs[0]
            summary.sources.append(SourceResult(
                path=first.path, bytes=sum(f.bytes for f in task_inputs),
                crc32c=first.crc32c if len(task_inputs) == 1 else "",
                records=sum(f.records for f in task_inputs),
                skipped_records=sum(f.skipped_records for f in task_inputs), scenarios=scenarios, samples=samples,
                skipped_targets=skipped_targets, shard=name, shard_bytes=(staging / name).stat().st_size,
                shard_crc32c=crc32c_file(staging / name), tracks_file=tname,
                tracks_bytes=(staging / tname).stat().st_size, tracks_crc32c=crc32c_file(staging / tname),
                payload_format=first.payload_format,
                inputs=task_inputs if group is not None else [],
            ))
        summary.seconds = time.perf_counter() - t0
        _commit(out, staging, summary, config, extra_manifest or {})
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    return summary


def _commit(out: Path, staging: Path, summary: ConversionSummary, config: VectorizeConfig,
            extra: dict[str, Any]) -> None:
    """Replace the folder's previous shards and manifest with the staged ones."""
    manifest = build_manifest(summary, config, extra)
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
    staging.rmdir()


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
