"""The AV1 reader the conversion runs: one sequence CSV → a Scene, with its city's vector map."""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from kemp_data.av1.adapter import Av1FormatError, TargetMode, parse_sequence_csv, scene_from_sequence
from kemp_data.av1.vector_map import VectorMap, VectorMapError, find_city_map, read_vector_map
from kemp_data.io.fs import InputPath
from kemp_data.io.patterns import AV1_PATTERNS
from kemp_data.io.stats import ReadStats, Span
from kemp_data.scene import Scene

PATTERNS = AV1_PATTERNS
DEFAULT_PER_SHARD = 1000


# Each process loads a city's vector map once, whichever CityMaps asks (workers run many shards).
_MAP_CACHE: dict[tuple[str, float, str], VectorMap] = {}


class CityMaps:
    """Loads each city's vector map once (from `map_dir`) and keeps it for every later sequence."""

    def __init__(self, map_dir: str | os.PathLike[str], *, spacing_m: float = 0.5) -> None:
        self.map_dir = Path(map_dir)
        if not self.map_dir.is_dir():
            raise VectorMapError(f"{self.map_dir}: map folder not found")
        self.spacing_m = spacing_m

    def __call__(self, city: str, csv_path: Path) -> VectorMap:
        key = (str(self.map_dir.resolve()), self.spacing_m, city)
        if key not in _MAP_CACHE:
            try:
                _MAP_CACHE[key] = read_vector_map(find_city_map(self.map_dir, city), spacing_m=self.spacing_m)
            except VectorMapError as exc:
                raise VectorMapError(f"{exc} (needed by {csv_path})") from None
        return _MAP_CACHE[key]


@dataclass(frozen=True)
class Av1Reader:
    """Reads one AV1 sequence CSV into a Scene (picklable: sent to worker processes)."""

    maps: CityMaps | None
    targets: TargetMode
    map_radius_m: float
    map_around_all: bool
    skip_corrupt: bool

    def __call__(self, path: InputPath, stats: ReadStats, span: Span | None = None) -> Iterator[Scene]:
        path = Path(path)  # local files only (URLs are for WOMD TFRecords)
        stats.records += 1
        try:
            seq = parse_sequence_csv(path)
        except Av1FormatError as exc:
            if self.skip_corrupt:
                stats.skip_file(path, exc)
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
