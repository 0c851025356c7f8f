"""Opening a Parquet file for reading, the one way kemp does it: `open_parquet`.

pyarrow's `ParquetFile` pre-buffers by default (``pre_buffer=True``): it reads each row group's column chunks in
a few large requests, a gain on object stores, and its `iter_batches` keeps those buffers until the file object
goes, so streaming a file batch by batch ends up holding all of its bytes (the column chunks read) in memory:
streaming the x, y columns of 44,100 scenarios' predictions (a 165 MB file of 6 row groups) held 158 MB of Arrow
memory after the last batch and 188 MB at most, against 57 MB and nothing left without pre-buffering, in 0.23
instead of 0.54 s from the page cache (`python bench/bench_parquet_read.py`, docs/benchmarks.md, "Memory of the
main process").
The same holds for any file streamed here (shards, tracks tables, predictions), so every kemp reader opens its
Parquet files with `open_parquet`, and ruff's banned-api rule (TID251, pyproject.toml) keeps it so.
"""

from __future__ import annotations

from typing import Any, TypeAlias

import pyarrow.parquet as pq

__all__ = ["ParquetFile", "open_parquet"]

ParquetFile: TypeAlias = pq.ParquetFile  # noqa: TID251 - the type, for annotations; open files with open_parquet


def open_parquet(source: Any, **options: Any) -> ParquetFile:
    """``pq.ParquetFile(source, pre_buffer=False, **options)``: memory bounded by a row group while streaming."""
    return ParquetFile(source, pre_buffer=False, **options)
