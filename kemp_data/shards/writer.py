"""Shard writers: Parquet (default: nested fixed-size list columns, zstd, page checksums), Arrow IPC files (the
same schema, lz4 buffer compression; memory-mappable) and NPZ, written under a temporary name and renamed only
when complete, so a crash never leaves a file that looks done."""

from __future__ import annotations

import io
import os
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from kemp_data.io.arrow import from_numpy
from kemp_data.shards.manifest import EXTENSION
from kemp_data.shards.schema import COLUMNS, MAP_LAYOUTS, arrow_schema, columns, maps_schema, shape_of
from kemp_data.vectorize.config import VectorizeConfig

FORMATS = tuple(EXTENSION)


# zstd level of the Parquet files (shards and tracks tables). -1, the first of zstd's fast levels, writes a
# conversion ~10% faster than level 1 for ~4% more bytes (shards + tracks / raw: 0.230 instead of 0.221 on
# bench/bench_womd_convert.py's data), far inside the 0.5 budget.
ZSTD_LEVEL = -1

# Buffer compression of the Arrow IPC shards (and their tracks tables): lz4, the fastest codec of the format, to
# write (samples shard 0.59 instead of 0.93 ms per realistic scenario with zstd) and to read; ~11% more bytes
# than zstd on the real WOMD scenario (bench/bench_womd_convert.py). Level -4 is LZ4's acceleration 4: 0.37
# instead of 0.52 ms to compress a realistic scenario's samples, for 6% more bytes (its tracks: 0.20 instead
# of 0.25 ms, 1% more). The format exists for speed; Parquet is the compact one.
ARROW_CODEC = "lz4"
ARROW_CODEC_LEVEL = -4


def arrow_codec() -> pa.Codec:
    return pa.Codec(ARROW_CODEC, compression_level=ARROW_CODEC_LEVEL)


# `--compression` per shard format; the first is the format's default. Parquet: zstd (level ZSTD_LEVEL), lz4
# (pyarrow's), snappy, none; Arrow IPC: lz4 (ARROW_CODEC_LEVEL), zstd, none (record batches are then read
# straight from the memory-mapped file, without a copy); NPZ: deflate, none (zip "stored"). The tracks tables
# follow: the same codec where their file format has it (beside NPZ shards they are Parquet: zstd, or none).
COMPRESSIONS: dict[str, tuple[str, ...]] = {"parquet": ("zstd", "lz4", "snappy", "none"),
                                             "arrow": ("lz4", "zstd", "none"), "npz": ("deflate", "none")}


def resolve_compression(fmt: str, compression: str | None) -> str:
    """The codec name `compression` means for `fmt` shards (None: the format's default); ValueError if the
    format has no such codec."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown shard format {fmt!r} (choose from {', '.join(FORMATS)})")
    choices = COMPRESSIONS[fmt]
    if compression is None:
        return choices[0]
    if compression not in choices:
        raise ValueError(f"compression {compression!r} is not available for {fmt} shards (choose from "
                         f"{', '.join(choices)})")
    return compression


def parquet_compression(compression: str) -> dict[str, object]:
    """ParquetWriter arguments for a codec name (anything not Parquet's, e.g. NPZ's deflate: zstd)."""
    if compression in ("lz4", "snappy", "none"):
        return {"compression": compression}
    return {"compression": "zstd", "compression_level": ZSTD_LEVEL}


def ipc_codec(compression: str) -> pa.Codec | None:
    """The Arrow IPC buffer codec for a codec name (None: uncompressed)."""
    if compression == "none":
        return None
    return pa.Codec("zstd") if compression == "zstd" else arrow_codec()


_FLAT, _FIXED_LIST, _STRING = 0, 1, 2

# Per field: (name, kind, leaf value type, the fixed-size list types from the innermost out).
_Plan = tuple[tuple[str, int, pa.DataType, tuple[pa.DataType, ...]], ...]
_PLANS: dict[int, tuple[pa.Schema, _Plan]] = {}


def _arrow_plan(schema: pa.Schema) -> _Plan:
    """Per field of `schema`: (name, kind, leaf type, list types), looked up once per schema object rather than
    per batch (the type accessors cost more than the conversions of a small batch; hashing a schema does too)."""
    hit = _PLANS.get(id(schema))
    if hit is not None and hit[0] is schema:
        return hit[1]
    plan = []
    for field in schema:
        t = field.type
        if pa.types.is_fixed_size_list(t):
            lists = []
            while pa.types.is_fixed_size_list(t):
                lists.append(t)
                t = t.value_type
            plan.append((field.name, _FIXED_LIST, t, tuple(reversed(lists))))
        elif pa.types.is_string(t):
            plan.append((field.name, _STRING, t, ()))
        else:
            plan.append((field.name, _FLAT, t, ()))
    if len(_PLANS) >= 8:
        _PLANS.clear()
    _PLANS[id(schema)] = (schema, tuple(plan))
    return _PLANS[id(schema)][1]


def to_arrow(batch: dict[str, np.ndarray | pa.Array], schema: pa.Schema) -> pa.RecordBatch:
    """Column arrays (leading sample axis) → a RecordBatch of `schema` (nested fixed-size lists over the flat
    values; numeric arrays are wrapped without a copy). A column already in Arrow is taken as it is."""
    arrays = []
    for name, kind, value_type, lists in _arrow_plan(schema):
        a = batch[name]
        if isinstance(a, pa.Array):
            arrays.append(a)
        elif kind == _FIXED_LIST:
            arr = from_numpy(a.reshape(-1), value_type)  # a view when C-contiguous, else a contiguous copy
            for t in lists:
                arr = pa.FixedSizeListArray.from_arrays(arr, type=t)
            arrays.append(arr)
        elif kind == _STRING:
            arrays.append(from_numpy(a, pa.string()))
        else:
            arrays.append(from_numpy(a, value_type))
    return pa.RecordBatch.from_arrays(arrays, schema=schema)


def _float_encodings(schema: pa.Schema) -> dict[str, str]:
    """BYTE_STREAM_SPLIT for every float column (leaf paths): the bytes of each significance are stored
    together, which zstd compresses better than whole floats, at the same speed. Dictionary encoding, the
    default, is off for them (it never pays for coordinates): `use_dictionary` names scenario_id only."""
    out = {}
    for field in schema:
        shape, t = shape_of(field.type)
        if pa.types.is_floating(t):
            out[field.name + ".list.element" * len(shape)] = "BYTE_STREAM_SPLIT"
    return out


def repeated_strings(parts: list[np.ndarray]) -> pa.Array:
    """A string column from parts that each repeat one value (the scenario id on each of a scene's map-table rows),
    as an Arrow take of the distinct values, where `pa.array` of a numpy unicode array converts every element
    (~700 per scene; `bench/bench_map_layout.py --rev`, docs/benchmarks.md: Arrow IPC shards with the map table
    ~5% faster to convert). A part that holds different values is converted element by element, as before."""
    if any(len(p) and not (p == p[0]).all() for p in parts):
        return from_numpy(np.concatenate(parts), pa.string())
    kept = [p for p in parts if len(p)]
    values = from_numpy([str(p[0]) for p in kept], pa.string())
    index = np.repeat(np.arange(len(kept), dtype=np.int32), [len(p) for p in kept])
    return values.take(from_numpy(index, pa.int32()))


class _TableFile:
    """One Parquet or Arrow IPC file of `schema`, written under a temporary name (`finish` renames it)."""

    def __init__(self, path: Path, schema: pa.Schema, fmt: str, compression: str) -> None:
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.schema = schema
        self._writer: pq.ParquetWriter | None = None
        self._ipc: ipc.RecordBatchFileWriter | None = None
        if fmt == "arrow":
            # IPC *file* format (Feather v2): a footer indexes the record batches, so readers can memory-map it
            # and read any batch alone. No threads: one shard is one worker's job.
            self._ipc = ipc.new_file(str(self.tmp), schema, options=ipc.IpcWriteOptions(
                compression=ipc_codec(compression), use_threads=False))
        else:
            stats = [n for n in ("scenario_id", "track_id") if n in schema.names]
            self._writer = pq.ParquetWriter(
                self.tmp, schema, **parquet_compression(compression), use_dictionary=["scenario_id"],
                write_statistics=stats, column_encoding=_float_encodings(schema), write_page_checksum=True,
            )

    def write(self, batch: pa.RecordBatch, group: int) -> None:
        """`batch` as row groups (record batches) of `group` rows, the last one shorter; an empty batch is one
        empty group (so that two files' groups can stay aligned)."""
        if self._writer is not None:
            self._writer.write_batch(batch, row_group_size=max(group, 1))
        elif self._ipc is not None:
            for start in range(0, max(batch.num_rows, 1), group):
                self._ipc.write_batch(batch.slice(start, group))

    def close(self) -> None:
        for writer in (self._writer, self._ipc):
            if writer is not None:
                writer.close()

    def abort(self) -> None:
        for writer in (self._writer, self._ipc):
            if writer is not None:
                try:
                    writer.close()
                except Exception:  # cleaning up after the real error
                    pass
        if self.tmp.exists():
            self.tmp.unlink()


class ShardWriter:
    """Writes one shard. Use as a context manager: the file appears under its final name only on success.

    With `map_layout="table"` (Parquet or Arrow IPC) it writes two files: the samples (`map_segment` instead of
    the map arrays) and, at `maps_path`, the shard's map table; each `write` then takes the scene's segments
    too. A row group (record batch) then holds whole scenes (at least `row_group_size` samples, the last one
    fewer), and row group g of the map table holds the segments of exactly the scenes of the samples' group
    g, so a reader takes one group of each."""

    def __init__(self, path: Path, config: VectorizeConfig, fmt: str = "parquet", *, row_group_size: int = 128,
                 compression: str | None = None, map_layout: str = "samples",
                 maps_path: Path | None = None) -> None:
        self.compression = resolve_compression(fmt, compression)
        self.path = Path(path)
        self.fmt = fmt
        self.config = config
        self.map_layout = map_layout
        self.schema = arrow_schema(config, map_layout)
        self.rows = 0
        self.maps_rows = 0  # rows of the map table (segments), map layout "table"
        self._last_scene: str | None = None  # the scenario id of the scene written last (map layout "table")
        self._tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self._row_group_size = row_group_size
        self._names = self.schema.names
        # Column arrays of the samples not written yet, one part per `write` (every format); turned into Arrow
        # once per row group: one concatenation per column instead of a record batch per scene plus a copy
        # to combine them.
        self._parts: dict[str, list[np.ndarray]] = {name: [] for name in self._names}
        self._pending_rows = 0
        self._file: _TableFile | None = None
        self._maps: _TableFile | None = None
        self._maps_parts: dict[str, list[np.ndarray]] = {}
        if map_layout == "table":
            if fmt == "npz":
                raise ValueError("npz shards hold the map in every sample (map layout 'samples'); the map table "
                                 "needs --format parquet or arrow")
            if maps_path is None:
                raise ValueError("map layout 'table' needs the map table's path")
            self.maps_schema = maps_schema(config)
            self._maps_parts = {name: [] for name in self.maps_schema.names}
        elif map_layout != "samples":
            raise ValueError(f"unknown map layout {map_layout!r} (choose from {', '.join(MAP_LAYOUTS)})")
        if fmt != "npz":
            self._file = _TableFile(self.path, self.schema, fmt, self.compression)
            self._tmp = self._file.tmp
            if maps_path is not None and map_layout == "table":
                self._maps = _TableFile(Path(maps_path), self.maps_schema, fmt, self.compression)

    def write(self, batch: dict[str, np.ndarray], segments: dict[str, np.ndarray] | None = None) -> None:
        """Add a scene's samples (and, with the table layout, its map table: `vectorize_scene_table`)."""
        n = len(batch["track_id"])
        if self._maps is not None:
            if segments is None:
                raise ValueError("map layout 'table': write() needs the scene's segments")
            if n == 0:
                return  # no sample uses them
            sid = str(batch["scenario_id"][0])
            if self._pending_rows and sid == self._last_scene:
                self._flush()  # no row group holds two scenes of one id side by side: readers tell scenes apart so
            self._last_scene = sid
            self.maps_rows += len(segments["segment"])
            for name in self._maps_parts:
                self._maps_parts[name].append(segments[name])
        if n == 0:
            return
        self.rows += n
        for name in self._names:
            self._parts[name].append(batch[name])
        self._pending_rows += n
        if self.fmt != "npz" and self._pending_rows >= self._row_group_size:
            self._flush()

    def _take(self) -> dict[str, np.ndarray]:
        parts, self._parts, self._pending_rows = self._parts, {name: [] for name in self._names}, 0
        return {name: p[0] if len(p) == 1 else np.concatenate(p) for name, p in parts.items()}

    def _flush(self) -> None:
        """Write what is pending: Parquet row groups or Arrow record batches of `row_group_size` rows (the last
        one shorter); with the map table, all of it as one group, and its scenes' segments as one group."""
        if not self._pending_rows:
            return
        assert self._file is not None
        rows = self._pending_rows
        batch = to_arrow(self._take(), self.schema)
        if self._maps is None:
            self._file.write(batch, self._row_group_size)
            return
        self._file.write(batch, rows)
        parts, self._maps_parts = self._maps_parts, {name: [] for name in self._maps_parts}
        seg: dict[str, np.ndarray | pa.Array] = {
            name: repeated_strings(p) if name == "scenario_id" else p[0] if len(p) == 1 else np.concatenate(p)
            for name, p in parts.items()}
        table = to_arrow(seg, self.maps_schema)
        self._maps.write(table, max(table.num_rows, 1))

    def close(self) -> None:
        """Finish the file(s) and rename them to their final names (the map table first)."""
        if self._file is not None:
            self._flush()
            self._file.close()
            if self._maps is not None:
                self._maps.close()
                os.replace(self._maps.tmp, self._maps.path)
        else:
            self._write_npz()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        for f in (self._file, self._maps):
            if f is not None:
                f.abort()
        if self._tmp.exists():
            self._tmp.unlink()

    def _write_npz(self) -> None:
        # np.savez stamps the current time into the zip; write the archive with a fixed date instead so the
        # same input always gives the same bytes.
        shapes = columns(self.config)
        data = self._take() if self.rows else {}
        method = zipfile.ZIP_STORED if self.compression == "none" else zipfile.ZIP_DEFLATED
        with zipfile.ZipFile(self._tmp, "w", compression=method) as zf:
            for name in COLUMNS:
                dtype, shape = shapes[name]
                a = data[name] if self.rows else np.zeros((0, *shape), dtype)
                if a.dtype == object:  # strings as read back from a shard (object arrays): store them as text
                    a = a.astype(str)
                buf = io.BytesIO()
                np.lib.format.write_array(buf, np.ascontiguousarray(a), allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
                info.compress_type = method
                zf.writestr(info, buf.getvalue())

    def __enter__(self) -> ShardWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
