"""The converters of each dataset: its adapter's reader, its input patterns and grouping, and `convert`.

`convert_womd`, `convert_av1`, `convert_av2` are what `kemp-preprocess womd|av1|av2` runs; their options
(`workers`, `executor`, `address`, `resume`, `records_per_shard`, `compression`) are `convert`'s.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from kemp_data.av1.adapter import TARGET_MODES as AV1_TARGET_MODES
from kemp_data.av1.adapter import TargetMode as Av1TargetMode
from kemp_data.av1.reader import DEFAULT_PER_SHARD as AV1_PER_SHARD
from kemp_data.av1.reader import PATTERNS as AV1_PATTERNS
from kemp_data.av1.reader import Av1Reader, CityMaps
from kemp_data.av2.adapter import TARGET_MODES as AV2_TARGET_MODES
from kemp_data.av2.adapter import TargetMode as Av2TargetMode
from kemp_data.av2.reader import DEFAULT_PER_SHARD as AV2_PER_SHARD
from kemp_data.av2.reader import PATTERNS as AV2_PATTERNS
from kemp_data.av2.reader import Av2Reader, split_folder
from kemp_data.conversion.options import ConversionOptions, options_from
from kemp_data.conversion.plan import chunk_files
from kemp_data.conversion.results import ConversionError, ConversionSummary
from kemp_data.conversion.run import convert
from kemp_data.vectorize.config import VectorizeConfig
from kemp_data.womd.adapter import Decoder
from kemp_data.womd.reader import PATTERNS as WOMD_PATTERNS
from kemp_data.womd.reader import WomdReader

__all__ = ["convert_av1", "convert_av2", "convert_womd"]


def convert_womd(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: VectorizeConfig | None = None,
    options: ConversionOptions | None = None,
    *,
    decoder: Decoder = "numba",
    progress: Callable[[int, int], None] | None = None,
    **legacy: Any,
) -> ConversionSummary:
    """Convert WOMD Scenario TFRecord files (or folders of them, or URLs) to an agent-centric shard folder.

    `options`: how it runs and writes (`ConversionOptions`; `records_per_shard` cuts large files into shards
    of at most that many records). `decoder`: "numba" (the wire decoder) or "protobuf" (the reference).
    """
    config = config or VectorizeConfig.for_dataset("womd")
    opts = options_from("convert_womd", options, legacy)
    return convert(inputs, out_dir, dataset="womd", reader=WomdReader(decoder, opts.skip_corrupt),
                   patterns=WOMD_PATTERNS, config=config, options=opts, progress=progress,
                   extra_manifest={"decoder": decoder})


def convert_av1(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: VectorizeConfig | None = None,
    options: ConversionOptions | None = None,
    *,
    map_dir: str | os.PathLike[str] | None = None,
    targets: Av1TargetMode = "agent",
    per_shard: int = AV1_PER_SHARD,
    map_radius_m: float = 100.0,
    progress: Callable[[int, int], None] | None = None,
    **legacy: Any,
) -> ConversionSummary:
    """Convert AV1 forecasting CSVs (or folders of them) to an agent-centric shard folder.

    `targets`: "agent" (the AGENT track) or "all-observed" (also every track seen at all 20 history steps);
    `config.targets == "all"` instead makes a sample for every track valid at the current step.
    Without `map_dir` the samples carry no map. `per_shard` CSVs per shard. `options`: `ConversionOptions`.
    """
    config = config or VectorizeConfig.for_dataset("av1")
    opts = options_from("convert_av1", options, legacy)
    _no_record_spans("av1", opts)
    if targets not in AV1_TARGET_MODES:
        raise ConversionError(f"targets must be one of {', '.join(AV1_TARGET_MODES)}, not {targets!r}")
    if per_shard < 1:
        raise ConversionError(f"per_shard must be >= 1, not {per_shard}")
    if map_dir is not None and not Path(map_dir).is_dir():
        raise ConversionError(f"{map_dir}: map folder not found")
    maps = CityMaps(map_dir) if map_dir is not None else None
    reader = Av1Reader(maps, targets, map_radius_m, config.targets == "all", opts.skip_corrupt)

    extra = {"av1": {"targets": targets, "per_shard": per_shard, "map_dir": str(map_dir) if map_dir else None,
                     "map_radius_m": map_radius_m, "skip_corrupt": opts.skip_corrupt}}
    return convert(inputs, out_dir, dataset="av1", reader=reader, patterns=AV1_PATTERNS, config=config,
                   options=opts, progress=progress, extra_manifest=extra,
                   group=lambda files: chunk_files(files, per_shard))


def convert_av2(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: VectorizeConfig | None = None,
    options: ConversionOptions | None = None,
    *,
    targets: Av2TargetMode = "focal",
    per_shard: int = AV2_PER_SHARD,
    progress: Callable[[int, int], None] | None = None,
    **legacy: Any,
) -> ConversionSummary:
    """Convert AV2 scenarios to an agent-centric shard folder.

    `targets`: "focal" (the focal track) or "scored" (focal + SCORED_TRACKs); `config.targets == "all"`
    instead makes a sample for every track valid at the current step. `options.skip_corrupt` skips scenarios
    whose parquet or map JSON is invalid (counted in the summary) instead of stopping. `per_shard` scenarios
    per shard. `options`: `ConversionOptions`.
    """
    config = config or VectorizeConfig.for_dataset("av2")
    opts = options_from("convert_av2", options, legacy)
    _no_record_spans("av2", opts)
    if targets not in AV2_TARGET_MODES:
        raise ConversionError(f"targets must be one of {', '.join(AV2_TARGET_MODES)}, not {targets!r}")
    if per_shard < 1:
        raise ConversionError(f"per_shard must be >= 1, not {per_shard}")

    reader = Av2Reader(targets, opts.skip_corrupt)

    extra = {"av2": {"targets": targets, "per_shard": per_shard, "skip_corrupt": opts.skip_corrupt}}
    return convert(inputs, out_dir, dataset="av2", reader=reader, patterns=AV2_PATTERNS, config=config,
                   options=opts, progress=progress, extra_manifest=extra,
                   group=lambda files: chunk_files(files, per_shard, key=split_folder))


def _no_record_spans(dataset: str, opts: ConversionOptions) -> None:
    if opts.records_per_shard:
        raise ConversionError(f"records_per_shard cuts WOMD TFRecord files; {dataset} shards group whole files "
                              f"(per_shard)")
