"""Argoverse 2 motion forecasting: the scenario parquet + map JSON adapter, and conversion to shards.

Inputs are scenario folders (`<id>/scenario_<id>.parquet` + `<id>/log_map_archive_<id>.json`), parent
folders of them (a split: `val/`), or parquet files. Shards group scenarios: the sorted parquet files
under each parent folder are cut into runs of `per_shard` (default 1000) and shard i holds run i. The
manifest lists every parquet as a source (its map JSON is the file next to it).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from kemp_data.av2.adapter import (
    CURRENT_INDEX,
    TARGET_MODES,
    Av2FormatError,
    Av2Scenario,
    TargetMode,
    parse_scenario_parquet,
    read_av2_scenario,
    scene_from_scenario,
)
from kemp_data.av2.map_json import Av2MapError, find_map_json, read_map_json, write_map_json
from kemp_data.io.tfrecord import ReadStats
from kemp_data.pipeline import ConversionError, ConversionSummary, chunk_files, convert
from kemp_data.scene import Scene
from kemp_data.vectorize.config import VectorizeConfig

# A scenario folder holds its parquet; a split folder holds scenario folders.
PATTERNS = ("scenario_*.parquet", "*/scenario_*.parquet")
DEFAULT_PER_SHARD = 1000


def _split_folder(path: Path) -> Path:
    return path.parent.parent  # <split>/<id>/scenario_<id>.parquet


@dataclass(frozen=True)
class Av2Reader:
    """Reads one AV2 scenario (parquet + the map JSON beside it) into a Scene (picklable)."""

    targets: TargetMode
    skip_corrupt: bool

    def __call__(self, path: Path, stats: ReadStats, span: object = None) -> Iterator[Scene]:
        stats.records += 1
        try:
            sc = parse_scenario_parquet(path)
            stats.crc32c, stats.bytes_read = sc.crc32c, sc.num_bytes
            mf = read_map_json(find_map_json(path.parent, sc.scenario_id))
            scene = scene_from_scenario(sc, mf, targets=self.targets)
        except (Av2FormatError, Av2MapError, ValueError) as exc:
            if self.skip_corrupt:
                stats.skip(None, str(exc).removeprefix(f"{path}: "))
                stats.bytes_read = path.stat().st_size
                return
            if isinstance(exc, Av2FormatError | Av2MapError):
                raise
            raise Av2FormatError(f"{path}: {exc}") from None
        yield scene


def convert_av2(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: VectorizeConfig | None = None,
    *,
    targets: TargetMode = "focal",
    per_shard: int = DEFAULT_PER_SHARD,
    fmt: str = "parquet",
    overwrite: bool = False,
    skip_corrupt: bool = False,
    progress: Callable[[int, int], None] | None = None,
    workers: int = 1,
    executor: str = "local",
    address: str | None = None,
    resume: bool = False,
    compression: str | None = None,
) -> ConversionSummary:
    """Convert AV2 scenarios to an agent-centric shard folder.

    `targets`: "focal" (the focal track) or "scored" (focal + SCORED_TRACKs); `config.targets == "all"`
    instead makes a sample for every track valid at the current step. `skip_corrupt` skips scenarios whose
    parquet or map JSON is invalid (counted in the summary) instead of stopping. `workers`, `executor`,
    `address`, `resume`, `compression`: see `kemp_data.pipeline.convert`.
    """
    config = config or VectorizeConfig.for_dataset("av2")
    if targets not in TARGET_MODES:
        raise ConversionError(f"targets must be one of {', '.join(TARGET_MODES)}, not {targets!r}")
    if per_shard < 1:
        raise ConversionError(f"per_shard must be >= 1, not {per_shard}")

    reader = Av2Reader(targets, skip_corrupt)

    extra = {"av2": {"targets": targets, "per_shard": per_shard, "skip_corrupt": skip_corrupt}}
    return convert(inputs, out_dir, dataset="av2", reader=reader, patterns=PATTERNS, config=config, fmt=fmt,
                   overwrite=overwrite, progress=progress, extra_manifest=extra,
                   group=lambda files: chunk_files(files, per_shard, key=_split_folder), workers=workers,
                   executor=executor, address=address, resume=resume, compression=compression)


__all__ = [
    "CURRENT_INDEX", "DEFAULT_PER_SHARD", "PATTERNS", "Av2FormatError", "Av2MapError", "Av2Scenario", "convert_av2",
    "find_map_json", "parse_scenario_parquet", "read_av2_scenario", "read_map_json", "scene_from_scenario",
    "write_map_json",
]
