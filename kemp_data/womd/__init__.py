"""Waymo Open Motion Dataset: the Scenario schema, the TFRecord adapter, and conversion to shards."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from kemp_data.io.fs import input_size
from kemp_data.io.tfrecord import ReadStats, Span, index_tfrecord, split_spans
from kemp_data.pipeline import ConversionSummary, convert
from kemp_data.scene import Scene
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.womd.adapter import Decoder, WomdFormatError, decode_scenario, read_womd_file

# Files of a folder that are taken as WOMD input: `*.tfrecord` and the release's `*.tfrecord-00000-of-00150`.
PATTERNS = ("*.tfrecord", "*.tfrecord-*")


@dataclass(frozen=True)
class WomdReader:
    """Reads the scenes of one WOMD TFRecord file, or of a span of its records (picklable: sent to workers)."""

    decoder: Decoder = "numba"
    skip_corrupt: bool = False

    def __call__(self, path: Path, stats: ReadStats, span: Span | None = None) -> Iterator[Scene]:
        for rec in read_womd_file(path, decoder=self.decoder, skip_corrupt=self.skip_corrupt, stats=stats,
                                  span=span):
            yield rec.scene

    def spans(self, path: Path, max_records: int) -> list[Span] | None:
        """Cut the file into consecutive record spans of at most `max_records` records (of nearly equal
        counts), found by reading only the record headers; None when its framing is not clean (the file is
        then read whole, where the reader's own error handling applies)."""
        offsets = index_tfrecord(path)
        if not offsets:
            return None
        return split_spans(offsets, input_size(path), math.ceil(len(offsets) / max_records))


def convert_womd(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: VectorizeConfig | None = None,
    *,
    fmt: str = "parquet",
    overwrite: bool = False,
    skip_corrupt: bool = False,
    decoder: Decoder = "numba",
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    resume: bool = False,
    records_per_shard: int | None = None,
    compression: str | None = None,
) -> ConversionSummary:
    """Convert WOMD Scenario TFRecord files (or folders of them) to an agent-centric shard folder.

    `workers`, `executor`, `address`, `resume`, `records_per_shard` (cut files into shards of at most that
    many records; 0 or None: one shard per file), `compression`: see `kemp_data.pipeline.convert`.
    """
    config = config or VectorizeConfig.for_dataset("womd")
    return convert(inputs, out_dir, dataset="womd", reader=WomdReader(decoder, skip_corrupt), patterns=PATTERNS,
                   config=config, fmt=fmt, overwrite=overwrite, progress=progress,
                   extra_manifest={"decoder": decoder}, workers=workers, executor=executor, address=address,
                   resume=resume, records_per_shard=records_per_shard or None, compression=compression)


__all__ = ["PATTERNS", "WomdFormatError", "WomdReader", "convert_womd", "decode_scenario", "read_womd_file"]
