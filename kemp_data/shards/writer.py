"""Shard writers: Parquet (default: fixed-size list columns, zstd) and NPZ, written under a temporary name
and renamed only when complete, so a crash never leaves a file that looks done."""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import google_crc32c
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kemp_data.shards.schema import COLUMNS, arrow_schema, columns
from kemp_data.vectorize.config import VectorizeConfig

FORMATS = ("parquet", "npz")
EXTENSION = {"parquet": ".parquet", "npz": ".npz"}


def shard_name(index: int, total: int, fmt: str) -> str:
    return f"part-{index:05d}-of-{total:05d}{EXTENSION[fmt]}"


def to_arrow(batch: dict[str, np.ndarray], schema: pa.Schema) -> pa.RecordBatch:
    """Column arrays (leading sample axis) → a RecordBatch of `schema` (fixed-size lists, flattened)."""
    arrays = []
    for field in schema:
        a = batch[field.name]
        if pa.types.is_fixed_size_list(field.type):
            flat = np.ascontiguousarray(a).reshape(-1)
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(flat, type=field.type.value_type),
                                                            field.type.list_size))
        elif pa.types.is_string(field.type):
            arrays.append(pa.array([str(x) for x in a], pa.string()))
        else:
            arrays.append(pa.array(np.ascontiguousarray(a), type=field.type))
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


def crc32c_file(path: Path) -> str:
    """CRC-32C of a file as 8 hex digits (the checksum kept in manifests; hardware-accelerated)."""
    c = google_crc32c.Checksum()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            c.update(chunk)
    return c.hexdigest().decode()


class ShardWriter:
    """Writes one shard. Use as a context manager: the file appears under its final name only on success."""

    def __init__(self, path: Path, config: VectorizeConfig, fmt: str = "parquet", *, row_group_size: int = 128,
                 compression_level: int = 1) -> None:
        if fmt not in FORMATS:
            raise ValueError(f"unknown shard format {fmt!r} (choose from {', '.join(FORMATS)})")
        self.path = Path(path)
        self.fmt = fmt
        self.config = config
        self.schema = arrow_schema(config)
        self.rows = 0
        self._tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self._row_group_size = row_group_size
        self._pending: list[pa.RecordBatch] = []
        self._pending_rows = 0
        self._npz_parts: dict[str, list[np.ndarray]] = {name: [] for name in COLUMNS}
        self._writer: pq.ParquetWriter | None = None
        if fmt == "parquet":
            self._writer = pq.ParquetWriter(
                self._tmp, self.schema, compression="zstd", compression_level=compression_level,
                use_dictionary=["scenario_id"], write_statistics=["scenario_id", "track_id"],
            )

    def write(self, batch: dict[str, np.ndarray]) -> None:
        n = len(batch["track_id"])
        if n == 0:
            return
        self.rows += n
        if self.fmt == "npz":
            for name in COLUMNS:
                self._npz_parts[name].append(batch[name])
            return
        self._pending.append(to_arrow(batch, self.schema))
        self._pending_rows += n
        if self._pending_rows >= self._row_group_size:
            self._flush()

    def _flush(self) -> None:
        if self._pending and self._writer is not None:
            self._writer.write_table(pa.Table.from_batches(self._pending, self.schema),
                                     row_group_size=self._row_group_size)
        self._pending, self._pending_rows = [], 0

    def close(self) -> None:
        """Finish the file and rename it to its final name."""
        if self.fmt == "parquet":
            self._flush()
            assert self._writer is not None
            self._writer.close()
        else:
            self._write_npz()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - cleaning up after the real error
                pass
        if self._tmp.exists():
            self._tmp.unlink()

    def _write_npz(self) -> None:
        # np.savez stamps the current time into the zip; write the archive with a fixed date instead so the
        # same input always gives the same bytes.
        shapes = columns(self.config)
        with zipfile.ZipFile(self._tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            for name in COLUMNS:
                dtype, shape = shapes[name]
                parts = self._npz_parts[name]
                a = np.concatenate(parts) if parts else np.zeros((0, *shape), dtype)
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(a), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, buf.getvalue())

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
