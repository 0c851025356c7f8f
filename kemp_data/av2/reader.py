"""The AV2 reader the conversion runs: one scenario parquet (+ the map JSON beside it) → a Scene."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from kemp_data.av2.adapter import Av2FormatError, TargetMode, parse_scenario_parquet, scene_from_scenario
from kemp_data.av2.map_json import Av2MapError, find_map_json, read_map_json
from kemp_data.io.fs import InputPath
from kemp_data.io.patterns import AV2_PATTERNS
from kemp_data.io.stats import ReadStats, Span
from kemp_data.scene import Scene

# A scenario folder holds its parquet; a split folder holds scenario folders.
PATTERNS = AV2_PATTERNS
DEFAULT_PER_SHARD = 1000


def split_folder(path: Path) -> Path:
    return path.parent.parent  # <split>/<id>/scenario_<id>.parquet


@dataclass(frozen=True)
class Av2Reader:
    """Reads one AV2 scenario (parquet + the map JSON beside it) into a Scene (picklable)."""

    targets: TargetMode
    skip_corrupt: bool

    def __call__(self, path: InputPath, stats: ReadStats, span: Span | None = None) -> Iterator[Scene]:
        path = Path(path)  # local files only (URLs are for WOMD TFRecords)
        stats.records += 1
        try:
            sc = parse_scenario_parquet(path)
            stats.crc32c, stats.bytes_read = sc.crc32c, sc.num_bytes
            mf = read_map_json(find_map_json(path.parent, sc.scenario_id))
            scene = scene_from_scenario(sc, mf, targets=self.targets)
        except (Av2FormatError, Av2MapError, ValueError) as exc:
            if self.skip_corrupt:
                stats.skip_file(path, exc)
                return
            if isinstance(exc, Av2FormatError | Av2MapError):
                raise
            raise Av2FormatError(f"{path}: {exc}") from None
        yield scene
