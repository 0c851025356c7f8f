"""Argoverse 1 motion forecasting adapter: sequence CSVs and city vector maps (XML) → Scene.

Every sequence is its own small CSV (~900 rows), so shards group sequences: the sorted CSV files of each
input folder are cut into runs of `per_shard` files (default 1000), and shard i holds run i
(`kemp_data.conversion.chunk_files`). The manifest lists every CSV as a source.
"""

from __future__ import annotations

from kemp_data.av1.adapter import (
    CURRENT_INDEX,
    Av1FormatError,
    Av1Sequence,
    parse_sequence_csv,
    read_av1_file,
    scene_from_sequence,
)
from kemp_data.av1.reader import DEFAULT_PER_SHARD, PATTERNS, Av1Reader, CityMaps
from kemp_data.av1.vector_map import (
    LaneSegment,
    VectorMap,
    VectorMapError,
    find_city_map,
    read_vector_map,
    write_vector_map,
)
from kemp_data.io.moved import moved_names

__all__ = [
    "CURRENT_INDEX", "DEFAULT_PER_SHARD", "PATTERNS", "Av1FormatError", "Av1Reader", "Av1Sequence", "CityMaps",
    "LaneSegment", "VectorMap", "VectorMapError", "find_city_map", "parse_sequence_csv", "read_av1_file",
    "read_vector_map", "scene_from_sequence", "write_vector_map",
]

__getattr__ = moved_names(__name__, {"convert_av1": "kemp_data.conversion:convert_av1"})
