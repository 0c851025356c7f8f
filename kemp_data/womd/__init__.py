"""Waymo Open Motion Dataset: the Scenario schema, the TFRecord adapter, and conversion to shards."""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from kemp_data.io.tfrecord import ReadStats
from kemp_data.pipeline import ConversionSummary, convert
from kemp_data.scene import Scene
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.womd.adapter import Decoder, WomdFormatError, decode_scenario, read_womd_file

# Files of a folder that are taken as WOMD input: `*.tfrecord` and the release's `*.tfrecord-00000-of-00150`.
PATTERNS = ("*.tfrecord", "*.tfrecord-*")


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
) -> ConversionSummary:
    """Convert WOMD Scenario TFRecord files (or folders of them) to an agent-centric shard folder."""
    config = config or VectorizeConfig.for_dataset("womd")

    def reader(path: Path, stats: ReadStats) -> Iterator[Scene]:
        for rec in read_womd_file(path, decoder=decoder, skip_corrupt=skip_corrupt, stats=stats):
            yield rec.scene

    return convert(inputs, out_dir, dataset="womd", reader=reader, patterns=PATTERNS, config=config, fmt=fmt,
                   overwrite=overwrite, progress=progress, extra_manifest={"decoder": decoder})


__all__ = ["PATTERNS", "WomdFormatError", "convert_womd", "decode_scenario", "read_womd_file"]
