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

import pyarrow as pa

from kemp_data.vectorize.columns import COLUMNS, columns, dims
from kemp_data.vectorize.config import VectorizeConfig

__all__ = ["COLUMNS", "SCHEMA_NAME", "SCHEMA_VERSION", "array_type", "arrow_schema", "columns", "dims", "shape_of"]

# Version 2 (2026-12-17): nested fixed-size lists (shapes in the type), files in samples/ and tracks/, page
# checksums in Parquet files. Version 1 (flat lists, files at the top of the folder) is converted by
# `kemp-shards upgrade`.
SCHEMA_VERSION = 2
SCHEMA_NAME = "kemp-shards"

_ARROW = {"int64": pa.int64(), "int32": pa.int32(), "int8": pa.int8(), "bool": pa.bool_(),
          "float32": pa.float32(), "float64": pa.float64(), "str": pa.string()}


def array_type(value_type: pa.DataType, shape: tuple[int, ...]) -> pa.DataType:
    """Nested fixed-size lists of `value_type` with `shape` (outermost first), values never null."""
    t = value_type
    for n in reversed(shape):
        t = pa.list_(pa.field("element", t, nullable=False), n)
    return t


def arrow_schema(config: VectorizeConfig) -> pa.Schema:
    fields = []
    shapes = columns(config)
    for name, (dtype, _, desc) in COLUMNS.items():
        fields.append(pa.field(name, array_type(_ARROW[dtype], shapes[name][1]), nullable=False,
                               metadata={"description": desc}))
    meta = {"kemp_schema": SCHEMA_NAME, "kemp_schema_version": str(SCHEMA_VERSION),
            "kemp_vectorize_config": json.dumps(config.to_dict(), sort_keys=True)}
    return pa.schema(fields, metadata=meta)


def shape_of(t: pa.DataType) -> tuple[tuple[int, ...], pa.DataType]:
    """(shape, value type) of an Arrow type: the list sizes of nested fixed-size lists, outermost first."""
    shape = []
    while pa.types.is_fixed_size_list(t):
        shape.append(t.list_size)
        t = t.value_type
    return tuple(shape), t
