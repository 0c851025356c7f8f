"""Reading shard folders back as batches of numpy arrays shaped as documented in the schema."""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION, shape_of

MANIFEST = "manifest.json"


class ShardError(ValueError):
    """A shard folder or file is missing, incomplete or of another schema version."""


def read_manifest(folder: str | os.PathLike[str]) -> dict[str, Any]:
    path = Path(folder) / MANIFEST
    if not path.exists():
        raise ShardError(f"{folder}: no {MANIFEST}; not a completed kemp shard folder")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ShardError(f"{path}: not valid JSON ({exc})") from exc
    if manifest.get("schema") != SCHEMA_NAME or manifest.get("schema_version") != SCHEMA_VERSION:
        raise ShardError(f"{path}: schema {manifest.get('schema')!r} version {manifest.get('schema_version')!r}, "
                         f"this kemp reads {SCHEMA_NAME!r} version {SCHEMA_VERSION}")
    return manifest


def shard_files(folder: str | os.PathLike[str]) -> list[Path]:
    """The shard files listed in the folder's manifest, in order."""
    manifest = read_manifest(folder)
    files = [Path(folder) / s["file"] for s in manifest["shards"]]
    missing = [f.name for f in files if not f.exists()]
    if missing:
        raise ShardError(f"{folder}: shard files listed in the manifest are missing: {', '.join(missing[:5])}")
    return files


def _arrow_to_numpy(batch: pa.RecordBatch | pa.Table, schema: pa.Schema) -> dict[str, np.ndarray]:
    out = {}
    for name in batch.schema.names:
        col = batch.column(name)
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        field = schema.field(name)
        if pa.types.is_fixed_size_list(col.type):
            shape = shape_of(field)
            flat = col.flatten().to_numpy(zero_copy_only=False)
            out[name] = flat.reshape(len(col), *shape)
        elif pa.types.is_string(col.type) or pa.types.is_dictionary(col.type):
            out[name] = np.asarray(col.to_pylist(), dtype=object)
        else:
            out[name] = col.to_numpy(zero_copy_only=False)
    return out


_ARROW_MAGIC = b"ARROW1"


def _arrow_error(path: Path, exc: BaseException) -> ShardError:
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return ShardError(f"{path}: not a readable Arrow IPC shard file (corrupt or truncated?): {first}")


def _check_schema_metadata(path: Path, schema: pa.Schema) -> None:
    """The file's own schema metadata names this kemp's schema and version (a file of another program or
    version is refused, as its manifest would be)."""
    meta = schema.metadata or {}
    name = meta.get(b"kemp_schema", b"").decode(errors="replace") or None
    version = meta.get(b"kemp_schema_version", b"").decode(errors="replace") or None
    if name != SCHEMA_NAME or version != str(SCHEMA_VERSION):
        raise ShardError(f"{path}: schema {name!r} version {version!r}, this kemp reads {SCHEMA_NAME!r} version "
                         f"{SCHEMA_VERSION}")


def _iter_arrow_file(path: Path, batch_size: int,
                     columns: Sequence[str] | None) -> Iterator[dict[str, np.ndarray]]:
    """Batches of exactly `batch_size` rows (the last one shorter) of an Arrow IPC shard, memory-mapped and read
    one record batch at a time; `columns` in the order given, names the file lacks skipped (as Parquet does)."""
    try:
        source = pa.memory_map(str(path))
    except (OSError, pa.ArrowException) as exc:
        raise _arrow_error(path, exc) from exc
    try:
        try:
            # pyarrow checks only the magic at the end of the file; check the one at the start too.
            if source.size() < len(_ARROW_MAGIC) or source.read_at(len(_ARROW_MAGIC), 0) != _ARROW_MAGIC:
                raise ShardError(f"{path}: not a readable Arrow IPC shard file (corrupt or truncated?): "
                                 f"no {_ARROW_MAGIC.decode()} magic at the start")
            schema = ipc.open_file(source).schema
        except (OSError, pa.ArrowException) as exc:
            raise _arrow_error(path, exc) from exc
        _check_schema_metadata(path, schema)
        names = None
        options = None
        if columns:
            names = [n for n in dict.fromkeys(columns) if schema.get_field_index(n) >= 0]
            # Only the wanted columns' buffers are read (and decompressed).
            options = ipc.IpcReadOptions(included_fields=sorted(schema.get_field_index(n) for n in names))
        try:
            reader = ipc.open_file(source, options=options)
        except (OSError, pa.ArrowException) as exc:
            raise _arrow_error(path, exc) from exc
        pending: list[pa.RecordBatch] = []
        rows = 0
        for i in range(reader.num_record_batches):
            try:
                batch = reader.get_batch(i)
                batch.validate()
            except (OSError, pa.ArrowException) as exc:
                raise _arrow_error(path, exc) from exc
            if names is not None:
                batch = batch.select(names)
            pending.append(batch)
            rows += batch.num_rows
            while rows >= batch_size:
                table = pa.Table.from_batches(pending)
                yield _arrow_to_numpy(table.slice(0, batch_size), schema)
                pending, rows = table.slice(batch_size).to_batches(), rows - batch_size
        if rows:
            yield _arrow_to_numpy(pa.Table.from_batches(pending), schema)
    finally:
        source.close()  # buffers still in use keep their part of the mapping alive


def iter_batches(
    folder: str | os.PathLike[str],
    batch_size: int = 256,
    columns: Sequence[str] | None = None,
    *,
    shards: Sequence[int] | None = None,
) -> Iterator[dict[str, np.ndarray]]:
    """Yield dicts of numpy arrays (leading axis: samples, at most `batch_size`) from a shard folder.

    Reads one row group at a time (Parquet), one record batch at a time from a memory-mapped file (Arrow IPC)
    or one shard at a time (NPZ), so memory stays bounded by the batch and row-group size. `columns` selects a
    subset. String columns come back as object arrays. `shards` reads only those shards (indices into the
    manifest's list, in the order given), so that several readers (data-loader workers) can split a folder
    between them.
    """
    if batch_size < 1:
        raise ValueError("batch_size must be >= 1")
    files = shard_files(folder)
    if shards is not None:
        bad = [i for i in shards if not 0 <= i < len(files)]
        if bad:
            raise ShardError(f"{folder}: no shard {bad[0]} (the folder has {len(files)})")
        files = [files[i] for i in shards]
    for path in files:
        if path.suffix == ".parquet":
            pf = pq.ParquetFile(path)
            schema = pf.schema_arrow
            for batch in pf.iter_batches(batch_size=batch_size, columns=list(columns) if columns else None):
                yield _arrow_to_numpy(batch, schema)
        elif path.suffix == ".arrow":
            yield from _iter_arrow_file(path, batch_size, columns)
        elif path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                names = list(columns) if columns else [n for n in z.files]
                data = {n: z[n] for n in names}
            n = len(next(iter(data.values()))) if data else 0
            for start in range(0, n, batch_size):
                yield {k: (v[start : start + batch_size].astype(object) if v.dtype.kind == "U"
                           else v[start : start + batch_size]) for k, v in data.items()}
        else:
            raise ShardError(f"{path}: unknown shard file type")


def read_all(folder: str | os.PathLike[str], columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Every sample of a shard folder in one dict (for small folders and tests)."""
    parts: dict[str, list[np.ndarray]] = {}
    for batch in iter_batches(folder, batch_size=4096, columns=columns):
        for k, v in batch.items():
            parts.setdefault(k, []).append(v)
    if not parts:  # no samples at all: empty arrays of the documented dtypes and shapes
        spec = read_manifest(folder)["columns"]
        return {k: np.zeros((0, *spec[k]["shape"]), object if spec[k]["dtype"].startswith("<U") else spec[k]["dtype"])
                for k in (columns or spec)}
    return {k: np.concatenate(v) for k, v in parts.items()}
