"""Reading shard folders back as batches of numpy arrays shaped as documented in the schema."""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc

from kemp_data.io.arrow import to_numpy
from kemp_data.io.parquet import ParquetFile, open_parquet
from kemp_data.shards.manifest import MANIFEST, ShardError, check_size, map_layout, read_manifest, verify_file
from kemp_data.shards.schema import (
    COLUMNS,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    SCHEMA_VERSIONS,
    TABLE_SCHEMA_VERSION,
    shape_of,
)
from kemp_data.vectorize.columns import PER_SAMPLE_MAP
from kemp_data.vectorize.sample import expand_map

__all__ = ["MANIFEST", "ShardError", "iter_batches", "read_all", "read_manifest", "shard_files"]

# What a reader checks of each file before reading it: "crc" its size and CRC-32C against the manifest
# (the default: one extra pass over the file, 0-4% of a Parquet read and 10-15% of a far cheaper Arrow IPC one,
# docs/benchmarks.md#shard-schema-version-2), "size" only its
# size (Parquet page checksums are still verified as pages are read), "none" nothing.
VERIFY = ("crc", "size", "none")


def shard_files(folder: str | os.PathLike[str], verify: str = "size") -> list[Path]:
    """The samples files listed in the folder's manifest, in order, checked as `verify` says."""
    manifest = read_manifest(folder)
    return [_checked(folder, shard["file"], shard["bytes"], shard["crc32c"], verify) for shard in manifest["shards"]]


def _checked(folder: str | os.PathLike[str], rel: str, size: int, crc: str, verify: str) -> Path:
    if verify == "crc":
        return verify_file(folder, rel, size, crc)
    if verify == "size":
        return check_size(folder, rel, size)
    if verify == "none":
        return Path(folder) / rel
    raise ValueError(f"verify must be one of {', '.join(VERIFY)}, not {verify!r}")


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def _arrow_to_numpy(batch: pa.RecordBatch | pa.Table) -> dict[str, np.ndarray]:
    out = {}
    for name in batch.schema.names:
        col = batch.column(name)
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            shape, _ = shape_of(col.type)
            flat = col
            for _ in shape:
                flat = flat.flatten()  # honours slice offsets at every level
            out[name] = to_numpy(flat).reshape(len(col), *shape)
        elif pa.types.is_string(col.type) or pa.types.is_dictionary(col.type):
            out[name] = np.asarray(col.to_pylist(), dtype=object)
        else:
            out[name] = to_numpy(col)
    return out


_ARROW_MAGIC = b"ARROW1"


def _arrow_error(path: Path, exc: BaseException) -> ShardError:
    return ShardError(f"{path}: not a readable Arrow IPC shard file (corrupt or truncated?): {_first_line(exc)}")


def _parquet_error(path: Path, exc: BaseException) -> ShardError:
    return ShardError(f"{path}: not a readable Parquet shard file (damaged or truncated?): {_first_line(exc)}")


def _check_arrow_magic(path: Path, source: pa.MemoryMappedFile) -> None:
    """pyarrow checks only the magic at the end of an Arrow IPC file; check the one at the start too."""
    if source.size() < len(_ARROW_MAGIC) or source.read_at(len(_ARROW_MAGIC), 0) != _ARROW_MAGIC:
        raise ShardError(f"{path}: not a readable Arrow IPC shard file (corrupt or truncated?): "
                         f"no {_ARROW_MAGIC.decode()} magic at the start")


def _check_schema_metadata(path: Path, schema: pa.Schema, version_wanted: int | None = None) -> None:
    """The file's own schema metadata names this kemp's schema and a version it reads (`version_wanted`, the
    folder's, when given): a file of another program or version is refused, as its manifest would be."""
    meta = schema.metadata or {}
    name = meta.get(b"kemp_schema", b"").decode(errors="replace") or None
    version = meta.get(b"kemp_schema_version", b"").decode(errors="replace") or None
    wanted = (version_wanted,) if version_wanted is not None else SCHEMA_VERSIONS
    if name != SCHEMA_NAME or version not in {str(v) for v in wanted}:
        raise ShardError(f"{path}: schema {name!r} version {version!r}, this kemp reads {SCHEMA_NAME!r} version "
                         f"{' or '.join(map(str, wanted))}")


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
            _check_arrow_magic(path, source)
            schema = ipc.open_file(source).schema
        except (OSError, pa.ArrowException) as exc:
            raise _arrow_error(path, exc) from exc
        _check_schema_metadata(path, schema, SCHEMA_VERSION)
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
                yield _arrow_to_numpy(table.slice(0, batch_size))
                pending, rows = table.slice(batch_size).to_batches(), rows - batch_size
        if rows:
            yield _arrow_to_numpy(pa.Table.from_batches(pending))
    finally:
        source.close()  # buffers still in use keep their part of the mapping alive


def _iter_parquet_file(path: Path, batch_size: int,
                       columns: Sequence[str] | None) -> Iterator[dict[str, np.ndarray]]:
    """Batches of a Parquet shard, one row group at a time, every page's CRC checked as it is read."""
    try:
        pf = open_parquet(path, page_checksum_verification=True)
        _check_schema_metadata(path, pf.schema_arrow, SCHEMA_VERSION)
        names = [n for n in dict.fromkeys(columns) if n in pf.schema_arrow.names] if columns else None
        for batch in pf.iter_batches(batch_size=batch_size, columns=names):
            yield _arrow_to_numpy(batch)
    except (OSError, pa.ArrowException) as exc:
        raise _parquet_error(path, exc) from exc


def _read_npz(path: Path, columns: Sequence[str] | None) -> dict[str, np.ndarray]:
    """The arrays of an NPZ shard (every member's zip CRC-32 is checked as it is read)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            names = [n for n in dict.fromkeys(columns) if n in z.files] if columns else list(z.files)
            return {n: z[n] for n in names}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ShardError(f"{path}: not a readable NPZ shard file (damaged or truncated?): {_first_line(exc)}") \
            from exc


class _Groups:
    """The row groups (Parquet) or record batches (Arrow IPC) of one table file, read one at a time."""

    def __init__(self, path: Path, version: int, table: str | None = None) -> None:
        """`table`: "maps" for a map table, "samples" for a samples file of map layout "table", None for any."""
        self.path = path
        self._source: pa.MemoryMappedFile | None = None
        self._pf: ParquetFile | None = None
        self._ipc: ipc.RecordBatchFileReader | None = None
        self._names: list[str] | None = None
        try:
            if path.suffix == ".arrow":
                self._source = pa.memory_map(str(path))
                _check_arrow_magic(path, self._source)
                self.schema = ipc.open_file(self._source).schema
            else:
                self._pf = open_parquet(path, page_checksum_verification=True)
                self.schema = self._pf.schema_arrow
        except (OSError, pa.ArrowException) as exc:
            self.close()
            raise self._error(exc) from exc
        try:
            _check_schema_metadata(path, self.schema, version)
            if table is not None:
                meta = self.schema.metadata or {}
                kind = meta.get(b"kemp_table", b"samples").decode(errors="replace")
                need = _SEGMENT_READ if table == "maps" else ("scenario_id", "map_segment", *_FRAME)
                missing = [n for n in need if self.schema.get_field_index(n) < 0]
                if kind != table or missing:
                    raise ShardError(f"{path}: not a {'map table' if table == 'maps' else 'samples file'} of map "
                                     f"layout 'table' (it holds a {kind!r} table"
                                     + (f" without {', '.join(missing)})" if missing else ")"))
        except ShardError:
            self.close()
            raise

    def _error(self, exc: BaseException) -> ShardError:
        return (_arrow_error if self.path.suffix == ".arrow" else _parquet_error)(self.path, exc)

    def select(self, names: Sequence[str]) -> None:
        """Read only these columns (those the file has), in this order."""
        self._names = [n for n in dict.fromkeys(names) if self.schema.get_field_index(n) >= 0]
        if self._source is not None:
            fields = sorted(self.schema.get_field_index(n) for n in self._names)
            try:
                self._ipc = ipc.open_file(self._source, options=ipc.IpcReadOptions(included_fields=fields))
            except (OSError, pa.ArrowException) as exc:
                raise self._error(exc) from exc

    def __len__(self) -> int:
        if self._pf is not None:
            return int(self._pf.num_row_groups)
        assert self._ipc is not None
        return int(self._ipc.num_record_batches)

    def read(self, i: int, arrow: Sequence[str] = ()) -> dict[str, Any]:
        """Row group i as numpy arrays (the columns named in `arrow` as Arrow arrays, not converted)."""
        assert self._names is not None
        try:
            if self._pf is not None:
                table: pa.Table | pa.RecordBatch = self._pf.read_row_group(i, columns=self._names)
            else:
                assert self._ipc is not None
                table = self._ipc.get_batch(i)
                table.validate()
                table = table.select(self._names)
        except (OSError, pa.ArrowException) as exc:
            raise self._error(exc) from exc
        raw = {n: table.column(n) for n in arrow}
        rest = table.select([n for n in table.schema.names if n not in raw]) if raw else table  # (pyarrow 15)
        return {**_arrow_to_numpy(rest), **raw}

    def close(self) -> None:
        if self._source is not None:
            self._source.close()


_FRAME = ("origin_x", "origin_y", "origin_heading")
_SEGMENT_READ = ("scenario_id", "segment", "xy", "valid", "prev_xy", "has_prev", "type", "feature_id")


Scenes = list[tuple[int, int, int, int]]  # per scene: first sample, end, first map row, end (`scene_rows`)


def scene_rows(samples: dict[str, np.ndarray], segments: dict[str, Any],
               where: str) -> tuple[Scenes, np.ndarray]:
    """The scenes of one row group of a table-layout shard, matched to their rows of the map table's row group
    of the same index: [(first sample, end, first map row, end)] in order, and each sample's first map row
    (K,). A scene is a run of its samples' scenario_id (the writer never puts two scenes of one id next to
    each other in a group); its map rows start at its segment 0 and come in the order of its samples; a scene
    without a map has none, and only -1 in its map_segment. Every map_segment is checked to name a row of its
    own scene (or -1): a damaged file is a ShardError naming `where`, never a read out of bounds."""
    starts = np.flatnonzero(np.asarray(segments["segment"]) == 0)
    ids, local = samples["scenario_id"], samples["map_segment"]
    n = len(segments["segment"])
    runs = list(_runs(ids))
    has_map = [b > a and local.shape[1] > 0 and local[a, 0] >= 0 for a, b in runs]
    if sum(has_map) != len(starts):
        raise ShardError(f"{where}: {len(starts)} scenes in the map table, {sum(has_map)} with map rows in its "
                         "samples")
    ends = np.r_[starts[1:], n].astype(np.int64) if len(starts) else starts
    seg_ids = segments["scenario_id"]
    first_ids = (seg_ids.take(pa.array(starts)).to_pylist() if isinstance(seg_ids, (pa.Array, pa.ChunkedArray))
                 else np.asarray(seg_ids)[starts].tolist())
    scenes, base, limit = [], np.zeros(len(ids), np.int64), np.zeros(len(ids), np.int64)
    found = iter(zip(starts.tolist(), ends.tolist(), first_ids, strict=True))
    for (a, b), mapped in zip(runs, has_map, strict=True):
        s0 = s1 = 0
        if mapped:
            s0, s1, sid = next(found)
            if sid != ids[a]:
                raise ShardError(f"{where}: map table rows of scenario {sid!r} where its samples have {ids[a]!r}")
        base[a:b], limit[a:b] = s0, s1
        scenes.append((a, b, s0, s1))
    if local.size and ((local < -1).any() or (local >= (limit - base)[:, None]).any()):
        raise ShardError(f"{where}: a sample's map_segment names no row of its scenario's map table")
    return scenes, base


def expand_group(samples: dict[str, np.ndarray], segments: dict[str, Any], where: str,
                 map_segments: int | None = None) -> dict[str, np.ndarray]:
    """The per-sample map columns of one row group of a table-layout shard: its samples (scenario_id,
    map_segment, origin_*) and the segments of the same scenes (their map table's row group; its scenario_id
    may be an Arrow array), matched by `scene_rows`. `map_segments`: only each sample's nearest that many."""
    _, base = scene_rows(samples, segments, where)
    local = samples["map_segment"]
    rows = np.where(local >= 0, local + base[:, None], -1)[:, :map_segments]
    return expand_map(rows, samples["origin_x"], samples["origin_y"], samples["origin_heading"], segments)


def _iter_table_shard(path: Path, maps_path: Path | None, batch_size: int, columns: Sequence[str] | None,
                      map_segments: int | None = None) -> Iterator[dict[str, np.ndarray]]:
    """Batches of a shard of map layout "table": each row group of its samples with the map table's row
    group of the same scenes, the per-sample map columns computed from them (`expand_group`; `maps_path` None:
    no map column is wanted). `columns` may also name the stored `map_segment`."""
    wanted = list(dict.fromkeys(columns)) if columns else list(COLUMNS)
    wanted = [n for n in wanted if n in COLUMNS or n == "map_segment"]
    need_map = maps_path is not None and any(n in PER_SAMPLE_MAP for n in wanted)
    stored = [n for n in wanted if n not in PER_SAMPLE_MAP]
    extra = ["scenario_id", "map_segment", *_FRAME] if need_map else []
    samples = _Groups(path, TABLE_SCHEMA_VERSION, "samples")
    maps = None
    try:
        if need_map and maps_path is not None:
            maps = _Groups(maps_path, TABLE_SCHEMA_VERSION, "maps")
        samples.select(stored + extra or ["track_id"])  # (no column wanted: batches of no column, counted)
        if maps is not None:
            maps.select(_SEGMENT_READ)
            if len(maps) != len(samples):
                raise ShardError(f"{maps_path}: {len(maps)} row groups, its samples file {path} has {len(samples)}")
        pending: list[dict[str, np.ndarray]] = []
        rows = 0
        for g in range(len(samples)):
            part = samples.read(g)
            if maps is not None:
                part.update(expand_group(part, maps.read(g, arrow=("scenario_id",)), f"{maps_path} (row group {g})",
                                         map_segments))
            if map_segments is not None and "map_segment" in part:
                part["map_segment"] = part["map_segment"][:, :map_segments]
            out = {n: part[n] for n in wanted if n in part}
            pending.append(out)
            rows += len(next(iter(part.values())))
            while rows >= batch_size:
                joined = _concat(pending)
                yield {k: v[:batch_size] for k, v in joined.items()}
                rest = {k: v[batch_size:] for k, v in joined.items()}
                rows -= batch_size
                pending = [rest] if rows else []
        if rows:
            yield _concat(pending)
    finally:
        samples.close()
        if maps is not None:
            maps.close()


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def iter_groups_stored(folder: str | os.PathLike[str], index: int, *, verify: str = "crc",
                       ) -> Iterator[tuple[dict[str, np.ndarray], dict[str, np.ndarray], Scenes]]:
    """Per row group of shard `index` of a folder of map layout "table", in order: its samples as stored (every
    column, `map_segment` instead of the map arrays), the map table's row group of the same scenes, and the
    scenes (`scene_rows`: first sample, end, first map row, end). For tools that rewrite such a folder
    (kemp-shards split and filter)."""
    manifest = read_manifest(folder)
    if map_layout(manifest) != "table":
        raise ShardError(f"{folder}: map layout {map_layout(manifest)!r}, not 'table'")
    entry = manifest["shards"][index]
    path = _checked(folder, entry["file"], entry["bytes"], entry["crc32c"], verify)
    maps_path = _checked(folder, entry["maps_file"], entry["maps_bytes"], entry["maps_crc32c"], verify)
    samples = _Groups(path, TABLE_SCHEMA_VERSION, "samples")
    maps = None
    try:
        maps = _Groups(maps_path, TABLE_SCHEMA_VERSION, "maps")
        samples.select(samples.schema.names)
        maps.select(maps.schema.names)
        if len(maps) != len(samples):
            raise ShardError(f"{maps_path}: {len(maps)} row groups, its samples file {path} has {len(samples)}")
        for g in range(len(samples)):
            part, seg = samples.read(g), maps.read(g)
            scenes, _ = scene_rows(part, seg, f"{maps_path} (row group {g})")
            yield part, seg, scenes
    finally:
        samples.close()
        if maps is not None:
            maps.close()


def iter_scenes_stored(folder: str | os.PathLike[str], index: int, *,
                       verify: str = "crc") -> Iterator[tuple[dict[str, np.ndarray], dict[str, np.ndarray]]]:
    """Per scene of shard `index` of a folder of map layout "table", in order: its samples as stored and its
    rows of the map table (what `ShardWriter.write` takes)."""
    for part, seg, scenes in iter_groups_stored(folder, index, verify=verify):
        for a, b, s0, s1 in scenes:
            yield {k: v[a:b] for k, v in part.items()}, {k: v[s0:s1] for k, v in seg.items()}


def _runs(ids: np.ndarray) -> Iterator[tuple[int, int]]:
    """(start, end) of each run of equal values."""
    if not len(ids):
        return
    edges = np.flatnonzero(ids[1:] != ids[:-1]) + 1
    bounds = [0, *edges.tolist(), len(ids)]
    yield from zip(bounds[:-1], bounds[1:], strict=True)


def file_rows(path: Path) -> int:
    """The number of rows of a Parquet, Arrow IPC or NPZ shard file, from its own metadata."""
    if path.suffix == ".parquet":
        return int(open_parquet(path).metadata.num_rows)
    if path.suffix == ".arrow":
        with pa.memory_map(str(path)) as source:
            reader = ipc.open_file(source)
            return sum(reader.get_batch(i).num_rows for i in range(reader.num_record_batches))
    with np.load(path, allow_pickle=False) as z:
        return len(z["track_id"])


def iter_batches(
    folder: str | os.PathLike[str],
    batch_size: int = 256,
    columns: Sequence[str] | None = None,
    *,
    shards: Sequence[int] | None = None,
    verify: str = "crc",
    map_segments: int | None = None,
) -> Iterator[dict[str, np.ndarray]]:
    """Yield dicts of numpy arrays (leading axis: samples, at most `batch_size`) from a shard folder.

    Reads one row group at a time (Parquet), one record batch at a time from a memory-mapped file (Arrow IPC)
    or one shard at a time (NPZ), so memory stays bounded by the batch and row-group size. `columns` selects a
    subset. String columns come back as object arrays. `shards` reads only those shards (indices into the
    manifest's list, in the order given), so that several readers (data-loader workers) can split a folder
    between them. `verify` (one of VERIFY): what is checked of each file against the manifest before it is
    read; the default, its size and CRC-32C, means a damaged file is an error naming it, never other numbers.
    `map_segments` keeps only each sample's nearest that many map segments (the map columns cut to that many
    rows, 0: none; a folder of map layout "table" then computes only those).
    """
    if batch_size < 1:
        raise ValueError("batch_size must be >= 1")
    if verify not in VERIFY:
        raise ValueError(f"verify must be one of {', '.join(VERIFY)}, not {verify!r}")
    if map_segments is not None and map_segments < 0:
        raise ValueError("map_segments must be >= 0")
    manifest = read_manifest(folder)
    entries = manifest["shards"]
    if shards is not None:
        bad = [i for i in shards if not 0 <= i < len(entries)]
        if bad:
            raise ShardError(f"{folder}: no shard {bad[0]} (the folder has {len(entries)})")
        entries = [entries[i] for i in shards]
    table = map_layout(manifest) == "table"
    for entry in entries:  # each file is checked just before it is read
        path = _checked(folder, entry["file"], entry["bytes"], entry["crc32c"], verify)
        if table:
            maps = (_checked(folder, entry["maps_file"], entry["maps_bytes"], entry["maps_crc32c"], verify)
                    if not columns or any(n in PER_SAMPLE_MAP for n in columns) else None)
            yield from _iter_table_shard(path, maps, batch_size, columns, map_segments)
            continue
        if path.suffix == ".parquet":
            batches = _iter_parquet_file(path, batch_size, columns)
        elif path.suffix == ".arrow":
            batches = _iter_arrow_file(path, batch_size, columns)
        elif path.suffix == ".npz":
            batches = _npz_batches(_read_npz(path, columns), batch_size)
        else:
            raise ShardError(f"{path}: unknown shard file type")
        for batch in batches:
            if map_segments is not None:
                for name in (*PER_SAMPLE_MAP, "map_segment"):
                    if name in batch:
                        batch[name] = batch[name][:, :map_segments]
            yield batch


def _npz_batches(data: dict[str, np.ndarray], batch_size: int) -> Iterator[dict[str, np.ndarray]]:
    n = len(next(iter(data.values()))) if data else 0
    for start in range(0, n, batch_size):
        yield {k: (v[start : start + batch_size].astype(object) if v.dtype.kind == "U"
                   else v[start : start + batch_size]) for k, v in data.items()}


def read_all(folder: str | os.PathLike[str], columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Every sample of a shard folder in one dict (for small folders and tests)."""
    parts: dict[str, list[np.ndarray]] = {}
    for batch in iter_batches(folder, batch_size=4096, columns=columns):
        for k, v in batch.items():
            parts.setdefault(k, []).append(v)
    if not parts:  # no samples at all: empty arrays of the documented dtypes and shapes
        manifest = read_manifest(folder)
        spec = dict(manifest["columns"])
        if map_layout(manifest) == "table":
            spec["map_segment"] = {"dtype": "int32", "shape": [manifest["config"]["max_polylines"]]}
        return {k: np.zeros((0, *spec[k]["shape"]), object if spec[k]["dtype"].startswith("<U") else spec[k]["dtype"])
                for k in (columns or manifest["columns"]) if k in spec}
    return {k: np.concatenate(v) for k, v in parts.items()}
