"""The shard schema: every column's dtype, shape and meaning, and its Arrow form. One row per sample.

Arrays are nested fixed-size lists, so the shape is part of the type every Arrow and Parquet tool sees
(`hist_xy`, (11, 2) float32, is `fixed_size_list<fixed_size_list<float, 2>, 11>`: polars `Array(Float32,
shape=(11, 2))`, DuckDB `FLOAT[2][11]`); the value fields are named `element`, as Parquet names them, so a
schema read back from Parquet is the one written. Frames: `_xy`, `_vel`, `_dir`, `_heading` columns are in the
agent frame (see kemp_data.vectorize.sample); `origin_*` are in the world frame. Units: metres, m/s, radians.
Documented for users in docs/shards.md; bump SCHEMA_VERSION on any incompatible change.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

import pyarrow as pa

from kemp_data.vectorize.columns import (
    COLUMNS,
    MAP_LAYOUTS,
    SEGMENT_COLUMNS,
    columns,
    dims,
    sample_columns,
    segment_columns,
    stored_columns,
)
from kemp_data.vectorize.config import VectorizeConfig

__all__ = ["COLUMNS", "MAP_LAYOUTS", "SCHEMA_NAME", "SCHEMA_VERSION", "SCHEMA_VERSIONS", "TABLE_SCHEMA_VERSION",
           "array_type", "arrow_schema", "columns", "dims", "maps_schema", "schema_version", "segment_columns",
           "shape_of", "stored_columns"]

# Version 2 (2026-12-17): nested fixed-size lists (shapes in the type), files in samples/ and tracks/, page
# checksums in Parquet files. Version 1 (flat lists, files at the top of the folder) is converted by
# `kemp-shards upgrade`. Version 3 (2026-12-24): version 2 with the map as a per-scenario table
# (`--map-layout table`): maps/ beside samples/ and tracks/, the samples holding `map_segment` instead of the
# map arrays. Both are read; a folder's layout fixes its version (2: "samples", 3: "table").
SCHEMA_VERSION = 2
TABLE_SCHEMA_VERSION = 3
SCHEMA_VERSIONS = (SCHEMA_VERSION, TABLE_SCHEMA_VERSION)
SCHEMA_NAME = "kemp-shards"


def schema_version(map_layout: str) -> int:
    """The schema version of a folder of that map layout."""
    if map_layout not in MAP_LAYOUTS:
        raise ValueError(f"unknown map layout {map_layout!r} (choose from {', '.join(MAP_LAYOUTS)})")
    return TABLE_SCHEMA_VERSION if map_layout == "table" else SCHEMA_VERSION

_ARROW = {"int64": pa.int64(), "int32": pa.int32(), "int8": pa.int8(), "bool": pa.bool_(),
          "float32": pa.float32(), "float64": pa.float64(), "str": pa.string()}


def array_type(value_type: pa.DataType, shape: tuple[int, ...]) -> pa.DataType:
    """Nested fixed-size lists of `value_type` with `shape` (outermost first), values never null."""
    t = value_type
    for n in reversed(shape):
        t = pa.list_(pa.field("element", t, nullable=False), n)
    return t


def _schema(spec: dict[str, tuple[str, tuple[str | int, ...], str]],
            shapes: Mapping[str, tuple[object, tuple[int, ...]]], meta: dict[str, str]) -> pa.Schema:
    fields = [pa.field(name, array_type(_ARROW[dtype], shapes[name][1]), nullable=False,
                       metadata={"description": desc}) for name, (dtype, _, desc) in spec.items()]
    return pa.schema(fields, metadata=meta)


def _meta(config: VectorizeConfig, map_layout: str, table: str | None = None) -> dict[str, str]:
    meta = {"kemp_schema": SCHEMA_NAME, "kemp_schema_version": str(schema_version(map_layout)),
            "kemp_vectorize_config": json.dumps(config.to_dict(), sort_keys=True)}
    if map_layout != "samples":
        meta["kemp_map_layout"] = map_layout
    if table is not None:
        meta["kemp_table"] = table
    return meta


def arrow_schema(config: VectorizeConfig, map_layout: str = "samples") -> pa.Schema:
    """The samples table's schema: every column of COLUMNS (map layout "samples", schema version 2), or with
    `map_segment` in place of the per-sample map columns ("table", version 3)."""
    return _schema(sample_columns(map_layout), stored_columns(config, map_layout), _meta(config, map_layout))


def maps_schema(config: VectorizeConfig) -> pa.Schema:
    """The map table's schema (maps/, map layout "table"): one row per segment, SEGMENT_COLUMNS."""
    return _schema(SEGMENT_COLUMNS, segment_columns(config), _meta(config, "table", "maps"))


def shape_of(t: pa.DataType) -> tuple[tuple[int, ...], pa.DataType]:
    """(shape, value type) of an Arrow type: the list sizes of nested fixed-size lists, outermost first."""
    shape = []
    while pa.types.is_fixed_size_list(t):
        shape.append(t.list_size)
        t = t.value_type
    return tuple(shape), t
