"""What a conversion reports: its errors, each shard's result (the done-files and the manifest hold these),
and the summary the CLI prints."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from kemp_data.shards.manifest import MANIFEST


class ConversionError(RuntimeError):
    """The conversion cannot run or stopped; the message names the file or record at fault."""


class WorkerDied(ConversionError):
    """A worker process (or Ray worker) died under the driver: killed, out of memory. Its shard is redone by
    --resume; every shard finished before is kept."""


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
    maps_file: str = ""  # the shard's map table (map layout "table"); "" if none
    maps_bytes: int = 0
    maps_crc32c: str = ""
    maps_rows: int = 0  # its segments

    def files(self) -> list[tuple[str, int, str]]:
        """(relative path, bytes, CRC-32C) of each file of the shard: samples, tracks table, map table if any."""
        out = [(self.shard, self.shard_bytes, self.shard_crc32c), (self.tracks_file, self.tracks_bytes,
                                                                   self.tracks_crc32c)]
        if self.maps_file:
            out.append((self.maps_file, self.maps_bytes, self.maps_crc32c))
        return out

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
        return sum(s.shard_bytes + s.tracks_bytes + s.maps_bytes for s in self.sources)

    @property
    def bytes_read(self) -> int:
        return sum(s.bytes for s in self.sources)

    def source_files(self) -> list[InputFile | SourceResult]:
        """The manifest's sources: each input file of a grouped shard, else the shard's result itself."""
        files: list[InputFile | SourceResult] = []
        for s in self.sources:
            files.extend(s.inputs if s.inputs else [s])
        return files

    @property
    def skipped_records(self) -> int:
        return sum(s.skipped_records for s in self.sources)

    @property
    def skipped_targets(self) -> int:
        return sum(s.skipped_targets for s in self.sources)

    def to_dict(self) -> dict[str, Any]:
        """The summary as data (`kemp-preprocess --json`): the totals, how it ran, and each shard's result."""
        return {
            "out_dir": self.out_dir, "dataset": self.dataset, "format": self.format,
            "already_complete": self.already_complete, "shards": len(self.sources), "scenarios": self.scenarios,
            "samples": self.samples, "bytes_read": self.bytes_read, "bytes_written": self.bytes_written,
            "skipped_records": self.skipped_records, "skipped_targets": self.skipped_targets,
            "seconds": round(self.seconds, 3), "workers": self.workers, "executor": self.executor,
            "address": self.address, "resumed_shards": self.resumed_shards, "changed_inputs": self.changed_inputs,
            "sources": [asdict(s) for s in self.sources],
        }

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
            lines += [f"    {skip_location(path, offset)}: {why}" for path, offset, why in skips[:MAX_SKIPS_SHOWN]]
            if len(skips) > MAX_SKIPS_SHOWN:
                lines.append(f"    ... and {len(skips) - MAX_SKIPS_SHOWN} more")
        empty = [f.path for f in self.source_files() if f.records == 0 and not f.skipped_records]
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


def skip_location(path: str, offset: int | None) -> str:
    return f"{path}" if offset is None else f"{path}: byte {offset:,}"
