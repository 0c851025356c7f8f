"""Waymo Open Motion Dataset: the Scenario schema, the TFRecord adapter, and conversion to shards."""

from __future__ import annotations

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

    def spans(self, path: Path, pieces: int) -> list[Span] | None:
        """Cut the file into about `pieces` record spans; None when its framing is not clean (read it whole)."""
        offsets = index_tfrecord(path)
        if not offsets or len(offsets) < 2:
            return None
        return split_spans(offsets, input_size(path), pieces)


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
    pieces_per_shard: int | None = None,
) -> ConversionSummary:
    """Convert WOMD Scenario TFRecord files (or folders of them) to an agent-centric shard folder.

    `workers`, `executor`, `address`, `resume`, `pieces_per_shard`: see `kemp_data.pipeline.convert`.
    """
    config = config or VectorizeConfig.for_dataset("womd")
    return convert(inputs, out_dir, dataset="womd", reader=WomdReader(decoder, skip_corrupt), patterns=PATTERNS,
                   config=config, fmt=fmt, overwrite=overwrite, progress=progress,
                   extra_manifest={"decoder": decoder}, workers=workers, executor=executor, address=address,
                   resume=resume, pieces_per_shard=pieces_per_shard)


__all__ = ["PATTERNS", "WomdFormatError", "WomdReader", "convert_womd", "decode_scenario", "read_womd_file"]
