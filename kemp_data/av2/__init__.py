"""Argoverse 2 motion forecasting adapter: scenario parquet + map JSON → Scene.

Inputs are scenario folders (`<id>/scenario_<id>.parquet` + `<id>/log_map_archive_<id>.json`), parent
folders of them (a split: `val/`), or parquet files. Shards group scenarios: the sorted parquet files
under each parent folder are cut into runs of `per_shard` (default 1000) and shard i holds run i. The
manifest lists every parquet as a source (its map JSON is the file next to it).
"""

from __future__ import annotations

from kemp_data.av2.adapter import (
    CURRENT_INDEX,
    Av2FormatError,
    Av2Scenario,
    parse_scenario_parquet,
    read_av2_scenario,
    scene_from_scenario,
)
from kemp_data.av2.map_json import Av2MapError, find_map_json, read_map_json, write_map_json
from kemp_data.av2.reader import DEFAULT_PER_SHARD, PATTERNS, Av2Reader
from kemp_data.io.moved import moved_names

__all__ = [
    "CURRENT_INDEX", "DEFAULT_PER_SHARD", "PATTERNS", "Av2Reader", "Av2FormatError", "Av2MapError", "Av2Scenario",
    "find_map_json", "parse_scenario_parquet", "read_av2_scenario", "read_map_json", "scene_from_scenario",
    "write_map_json",
]

__getattr__ = moved_names(__name__, {"convert_av2": "kemp_data.conversion:convert_av2"})
