"""What a reader saw of one input file (`ReadStats`: records read and skipped, where and why, bytes, CRC,
format), and which part of it a shard holds (`Span`).

Every adapter's reader fills a ReadStats (TFRecord files, AV1 CSVs, AV2 parquet files); the conversion records
it in the done-files and the manifest. Readers that can cut a file into record spans (WOMD's TFRecords) take
a Span; the others are given none.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

__all__ = ["ReadStats", "Span"]


@dataclass
class ReadStats:
    records: int = 0
    skipped: int = 0  # corrupt records skipped (only with skip_corrupt)
    bytes_read: int = 0
    crc32c: str = ""  # CRC-32C of the whole file (hex), filled when the file has been read to its end
    payload_format: str = ""  # what the records hold, as the adapter that read them reports it
    skips: list[tuple[int | None, str]] = field(default_factory=list)  # (byte offset or None, why) of each skip

    def skip(self, offset: int | None, reason: str) -> None:
        """Count a skipped record (or, offset None, a skipped whole file) and say where and why."""
        self.skipped += 1
        self.skips.append((offset, reason))

    def skip_file(self, path: str | os.PathLike[str], error: Exception) -> None:
        """Count a whole file skipped (a reader of one scene per file, with skip_corrupt): why, without the path
        the error's message starts with, and the file's size as the bytes read."""
        self.skip(None, str(error).removeprefix(f"{path}: "))
        self.bytes_read = os.path.getsize(path)


@dataclass(frozen=True)
class Span:
    """Bytes [start, end) of a file that begin and end at record boundaries; `first_record` is the index of
    the record at `start`, `records` how many the span holds."""

    start: int
    end: int
    first_record: int
    records: int
