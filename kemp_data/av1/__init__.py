"""Argoverse 1 motion forecasting: the CSV adapter, the vector-map XML reader, and conversion to shards.

Every sequence is its own small CSV (~900 rows), so shards group sequences: the sorted CSV files of each
input folder are cut into runs of `per_shard` files (default 1000), and shard i holds run i
(`kemp_data.pipeline.chunk_files`). The manifest lists every CSV as a source.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from kemp_data.av1.adapter import (
    CURRENT_INDEX,
    TARGET_MODES,
    Av1FormatError,
    Av1Sequence,
    TargetMode,
    parse_sequence_csv,
    read_av1_file,
    scene_from_sequence,
)
from kemp_data.av1.vector_map import (
    LaneSegment,
    VectorMap,
    VectorMapError,
    find_city_map,
    read_vector_map,
    write_vector_map,
)
from kemp_data.io.tfrecord import ReadStats
from kemp_data.pipeline import ConversionError, ConversionSummary, chunk_files, convert
from kemp_data.scene import Scene
from kemp_data.vectorize.config import VectorizeConfig

PATTERNS = ("*.csv",)
DEFAULT_PER_SHARD = 1000


# Each process loads a city's vector map once, whichever CityMaps asks (workers run many shards).
_MAP_CACHE: dict[tuple[str, float, str], VectorMap] = {}


class CityMaps:
    """Loads each city's vector map once (from `map_dir`) and keeps it for every later sequence."""

    def __init__(self, map_dir: str | os.PathLike[str], *, spacing_m: float = 0.5) -> None:
        self.map_dir = Path(map_dir)
        if not self.map_dir.is_dir():
            raise ConversionError(f"{self.map_dir}: map folder not found")
        self.spacing_m = spacing_m

    def __call__(self, city: str, csv_path: Path) -> VectorMap:
        key = (str(self.map_dir.resolve()), self.spacing_m, city)
        if key not in _MAP_CACHE:
            try:
                _MAP_CACHE[key] = read_vector_map(find_city_map(self.map_dir, city), spacing_m=self.spacing_m)
            except VectorMapError as exc:
                raise ConversionError(f"{exc} (needed by {csv_path})") from None
        return _MAP_CACHE[key]


@dataclass(frozen=True)
class Av1Reader:
    """Reads one AV1 sequence CSV into a Scene (picklable: sent to worker processes)."""

    maps: CityMaps | None
    targets: TargetMode
    map_radius_m: float
    map_around_all: bool
    skip_corrupt: bool

    def __call__(self, path: Path, stats: ReadStats, span: object = None) -> Iterator[Scene]:
        stats.records += 1
        try:
            seq = parse_sequence_csv(path)
        except Av1FormatError as exc:
            if self.skip_corrupt:
                stats.skip(None, str(exc).removeprefix(f"{path}: "))
                stats.bytes_read = path.stat().st_size
                return
            raise
        stats.crc32c, stats.bytes_read = seq.crc32c, seq.num_bytes
        vm = self.maps(seq.city, path) if self.maps is not None else None
        try:
            scene = scene_from_sequence(seq, targets=self.targets, vector_map=vm, map_radius_m=self.map_radius_m,
                                        map_around_all=self.map_around_all)
        except ValueError as exc:
            raise Av1FormatError(f"{path}: {exc}") from None
        yield scene


def convert_av1(
    inputs: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    config: VectorizeConfig | None = None,
    *,
    map_dir: str | os.PathLike[str] | None = None,
    targets: TargetMode = "agent",
    per_shard: int = DEFAULT_PER_SHARD,
    map_radius_m: float = 100.0,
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
    """Convert AV1 forecasting CSVs (or folders of them) to an agent-centric shard folder.

    `targets`: "agent" (the AGENT track) or "all-observed" (also every track seen at all 20 history steps);
    `config.targets == "all"` instead makes a sample for every track valid at the current step.
    Without `map_dir` the samples carry no map. `workers`, `executor`, `address`, `resume`, `compression`: see
    `kemp_data.pipeline.convert`.
    """
    config = config or VectorizeConfig.for_dataset("av1")
    if targets not in TARGET_MODES:
        raise ConversionError(f"targets must be one of {', '.join(TARGET_MODES)}, not {targets!r}")
    if per_shard < 1:
        raise ConversionError(f"per_shard must be >= 1, not {per_shard}")
    maps = CityMaps(map_dir) if map_dir is not None else None
    reader = Av1Reader(maps, targets, map_radius_m, config.targets == "all", skip_corrupt)

    extra = {"av1": {"targets": targets, "per_shard": per_shard, "map_dir": str(map_dir) if map_dir else None,
                     "map_radius_m": map_radius_m, "skip_corrupt": skip_corrupt}}
    return convert(inputs, out_dir, dataset="av1", reader=reader, patterns=PATTERNS, config=config, fmt=fmt,
                   overwrite=overwrite, progress=progress, extra_manifest=extra,
                   group=lambda files: chunk_files(files, per_shard), workers=workers, executor=executor,
                   address=address, resume=resume, compression=compression)


__all__ = [
    "CURRENT_INDEX", "DEFAULT_PER_SHARD", "PATTERNS", "Av1FormatError", "Av1Sequence", "CityMaps", "LaneSegment",
    "VectorMap", "VectorMapError", "convert_av1", "find_city_map", "parse_sequence_csv", "read_av1_file",
    "read_vector_map", "scene_from_sequence", "write_vector_map",
]
