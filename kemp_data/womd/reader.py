"""The WOMD reader the conversion runs: one TFRecord file (or a span of its records) → Scenes."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from kemp_data.io.fs import InputPath
from kemp_data.io.patterns import WOMD_PATTERNS
from kemp_data.io.stats import ReadStats
from kemp_data.io.tfrecord import Span, file_spans
from kemp_data.scene import Scene
from kemp_data.womd.adapter import Decoder, read_womd_file

# Files of a folder that are taken as WOMD input (kemp_data.io.patterns).
PATTERNS = WOMD_PATTERNS


@dataclass(frozen=True)
class WomdReader:
    """Reads the scenes of one WOMD TFRecord file, or of a span of its records (picklable: sent to workers)."""

    decoder: Decoder = "numba"
    skip_corrupt: bool = False

    def __call__(self, path: InputPath, stats: ReadStats, span: Span | None = None) -> Iterator[Scene]:
        for rec in read_womd_file(path, decoder=self.decoder, skip_corrupt=self.skip_corrupt, stats=stats,
                                  span=span):
            yield rec.scene

    def spans(self, path: Path, max_records: int) -> list[Span] | None:
        """Cut the file into consecutive record spans of at most `max_records` records (of nearly equal
        counts), found by reading only the record headers; None when its framing is not clean (the file is
        then read whole, where the reader's own error handling applies)."""
        return file_spans(path, max_records=max_records)
