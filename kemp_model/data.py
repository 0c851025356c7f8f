"""A torch IterableDataset over shard folders, streaming through `kemp_data.shards.reader.iter_batches`.

- Nothing is loaded whole: each worker reads its own shards one record batch at a time and keeps at most
  `buffer_size` samples in a shuffle buffer.
- Data-loader workers split the shards (worker w of n reads shards w, w + n, ...); a shard is never read
  by two workers. With `shuffle`, the shard order is permuted every epoch and samples are mixed across
  shards by the buffer; everything is seeded by (seed, epoch, worker), so an epoch's order is a pure
  function of them (and of the number of workers).
- No per-sample Python: the buffer and the batches move whole columns of a record batch at a time
  (`ShuffleBuffer`), in the order of the classic per-sample shuffle buffer.
- Every shard file's size and CRC-32C are checked on its first read in the process (kemp_data's reader,
  verify="crc"); a later epoch checks the CRC again only if the file is not the one checked (its manifest
  entry, device, inode, size, modification or change time differ), else its size.
- The horizons (history H, future T) come from the shard manifests, so WOMD (11/80), Argoverse 1 (20/30)
  and Argoverse 2 (50/60) shards all work; all folders of one dataset must agree.

The dataset yields ready batches (dicts of tensors; string and id columns as numpy arrays), so use it with
``DataLoader(dataset, batch_size=None)`` (`make_loader`).
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from kemp_data.shards.reader import MANIFEST, iter_batches, read_manifest
from kemp_data.shards.schema import SCHEMA_VERSION
from kemp_model.model import INPUT_COLUMNS

__all__ = ["META_COLUMNS", "TARGET_COLUMNS", "ShardDataset", "ShardInfo", "ShuffleBuffer", "make_loader",
           "read_shard_info"]

TARGET_COLUMNS = ("fut_xy", "fut_valid")
# Carried through as numpy arrays for writing predictions (world frame, ids).
META_COLUMNS = ("scenario_id", "track_id", "object_type", "origin_x", "origin_y", "origin_heading")
READ_ROWS = 128  # rows per record batch read from a shard (the writer's row-group size)


@dataclass(frozen=True)
class ShardInfo:
    """What the model needs to know of a set of shard folders."""

    dataset: str  # womd, av1, av2
    num_history: int
    num_future: int
    schema_version: int
    num_samples: int
    shards: tuple[tuple[str, int], ...]  # (folder, shard index) of every shard


def read_shard_info(folders: Sequence[str | os.PathLike[str]]) -> ShardInfo:
    """Read the manifests of the folders; refuse folders of different datasets or horizons."""
    if not folders:
        raise ValueError("no shard folder given")
    first = None
    shards: list[tuple[str, int]] = []
    samples = 0
    for folder in folders:
        manifest = read_manifest(folder)  # refuses another schema name or version
        cfg = manifest["config"]
        this = (manifest["dataset"], int(cfg["num_history"]), int(cfg["num_future"]))
        if first is None:
            first = this
        elif this != first:
            raise ValueError(f"{folder}: {this[0]} shards with {this[1]} history / {this[2]} future steps, but "
                             f"{folders[0]} holds {first[0]} shards with {first[1]} / {first[2]}; one run reads "
                             f"one dataset")
        shards += [(str(folder), i) for i in range(len(manifest["shards"]))]
        samples += int(manifest["totals"]["samples"])
    assert first is not None
    return ShardInfo(dataset=first[0], num_history=first[1], num_future=first[2], schema_version=SCHEMA_VERSION,
                     num_samples=samples, shards=tuple(shards))


def _identity(batch: Any) -> Any:  # with batch_size=None, the loader passes each batch (a dict) as is
    return batch


class ShardDataset(IterableDataset):
    """Batches of samples from shard folders.

    batch_size: samples per batch (the last batch of each worker's epoch may be smaller).
    shuffle: permute shards per epoch and mix samples through a seeded buffer of `buffer_size` samples.
    max_neighbors, max_map_segments: keep only the nearest ones (the shards store them nearest first).
    meta: also yield META_COLUMNS (for writing predictions); targets: also yield fut_xy / fut_valid.
    min_travel_m: skip the samples whose target moves less than that from its first valid history point to
        its last valid future point (travel(chunk) below), e.g. the parked cars of Argoverse's other tracks.
    """

    def __init__(self, folders: Sequence[str | os.PathLike[str]], batch_size: int, *, shuffle: bool = False,
                 seed: int = 0, buffer_size: int = 1024, max_neighbors: int | None = None,
                 max_map_segments: int | None = None, meta: bool = False, targets: bool = True,
                 min_travel_m: float = 0.0) -> None:
        super().__init__()
        if batch_size < 1 or buffer_size < 1:
            raise ValueError("batch_size and buffer_size must be >= 1")
        self.folders = [str(Path(f)) for f in folders]
        self.info = read_shard_info(self.folders)
        self.batch_size, self.shuffle, self.seed, self.buffer_size = batch_size, shuffle, seed, buffer_size
        self.max_neighbors, self.max_map_segments = max_neighbors, max_map_segments
        if min_travel_m > 0 and not targets:
            raise ValueError("min_travel_m needs the targets (the future) of the samples")
        self.min_travel_m = float(min_travel_m)
        self.columns = [*INPUT_COLUMNS, *(TARGET_COLUMNS if targets else ()), *(META_COLUMNS if meta else ())]
        self._check_shapes()
        self.epoch = 0
        self._verified: dict[tuple[str, int], tuple] = {}  # shard -> its identity when its CRC was checked
        self._manifests: dict[str, tuple[tuple, list]] = {}  # folder -> (its manifest file's identity, shards)
        self._buffer_store: dict[str, np.ndarray] = {}
        # With persistent loader workers (make_loader(..., persistent=True)): the epoch in shared memory, so
        # that set_epoch in the main process reaches the workers' copies of the dataset.
        self._shared_epoch: Any = None

    def _check_shapes(self) -> None:
        """Every folder's columns have the same shape and dtype once cut to the neighbours and segments kept
        (folders converted with other --max-neighbors, --max-polylines or --points-per-polyline cannot be
        batched together): one line naming both folders otherwise."""
        first: dict[str, tuple] = {}
        for folder in self.folders:
            spec = read_manifest(folder)["columns"]
            for col in self.columns:
                if col not in spec:
                    continue
                shape = list(spec[col]["shape"])
                for prefix, limit in (("nbr_", self.max_neighbors), ("map_", self.max_map_segments)):
                    if col.startswith(prefix) and limit is not None and shape:
                        shape[0] = min(shape[0], limit)
                dtype = "str" if spec[col]["dtype"].startswith("<U") else spec[col]["dtype"]
                this = (tuple(shape), dtype, folder)
                seen = first.setdefault(col, this)
                if this[:2] != seen[:2]:
                    raise ValueError(f"{folder}: column {col} is {this[1]} {this[0]}, but {seen[2]} has {seen[1]} "
                                     f"{seen[0]}; one run batches shards of one shape (convert them with the same "
                                     f"options, or cut them with max_neighbors / max_map_segments)")

    def _identity(self, folder: str, index: int) -> tuple | None:
        """What says a shard's files (samples, and the map table where there is one) are the ones whose CRCs
        were checked: its manifest entry (file, bytes, CRCs) and each file's device, inode, size, modification
        and change times (a rewrite in place changes the change time even where it keeps the modification time).
        None where any cannot be read (the reader says why). The manifest is parsed again only when its own file
        changed."""
        try:
            mst = (Path(folder) / MANIFEST).stat()
            key = (mst.st_dev, mst.st_ino, mst.st_size, mst.st_mtime_ns, mst.st_ctime_ns)
            known = self._manifests.get(folder)
            if known is None or known[0] != key:
                known = (key, read_manifest(folder)["shards"])
                self._manifests[folder] = known
            entry = known[1][index]
            files = [entry["file"]] + ([entry["maps_file"]] if "maps_file" in entry else [])  # map layout "table"
            stats = [(Path(folder) / f).stat() for f in files]
        except (OSError, ValueError, KeyError, IndexError):
            return None
        return (key, entry["file"], entry["bytes"], entry["crc32c"], entry.get("maps_crc32c"),
                *((st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns) for st in stats))

    def __getstate__(self) -> dict[str, Any]:  # what a spawned loader worker gets: no buffer, nothing verified
        return {**self.__dict__, "_buffer_store": {}, "_verified": {}, "_manifests": {}}

    def set_epoch(self, epoch: int) -> None:
        """Select the epoch whose order the next iterator yields (call before creating the iterator)."""
        self.epoch = int(epoch)
        if self._shared_epoch is not None:
            self._shared_epoch.value = self.epoch

    def _current_epoch(self) -> int:
        return int(self._shared_epoch.value) if self._shared_epoch is not None else self.epoch

    def _my_shards(self) -> tuple[list[tuple[str, int]], int]:
        info = get_worker_info()
        worker, workers = (info.id, info.num_workers) if info is not None else (0, 1)
        shards = list(self.info.shards)
        if self.shuffle:
            order = np.random.default_rng([self.seed, self._current_epoch()]).permutation(len(shards))
            shards = [shards[i] for i in order]
        return shards[worker::workers], worker

    def _chunks(self, shards: list[tuple[str, int]]) -> Iterator[dict[str, np.ndarray]]:
        """The record batches of the shards in order, cut to the nearest neighbours / segments, and filtered
        by travel; the cut columns are views until the batch or the buffer copies them."""
        for folder, index in shards:
            # Each file's CRC-32C is checked on its first read in this process and again whenever it is another
            # file since (`_identity`); the later epochs check its size (iter_batches' verify="size").
            identity = self._identity(folder, index)
            verify = "size" if identity is not None and self._verified.get((folder, index)) == identity else "crc"
            for chunk in iter_batches(folder, READ_ROWS, self.columns, shards=[index], verify=verify,
                                      map_segments=self.max_map_segments):
                for name, limit in (("nbr_", self.max_neighbors), ("map_", self.max_map_segments)):
                    if limit is not None:
                        for col in chunk:
                            if col.startswith(name):
                                chunk[col] = chunk[col][:, :limit]
                if self.min_travel_m > 0:
                    keep = np.flatnonzero(travel(chunk) >= self.min_travel_m)
                    if len(keep) < len(chunk["hist_xy"]):
                        chunk = {col: values[keep] for col, values in chunk.items()}
                yield chunk
            if identity is not None:
                self._verified[(folder, index)] = identity

    def __iter__(self) -> Iterator[dict]:
        shards, worker = self._my_shards()
        batches = _Batcher(self.batch_size, self.columns)
        if not self.shuffle:
            for chunk in self._chunks(shards):
                yield from batches.add(chunk)
        else:
            rng = np.random.default_rng([self.seed, self._current_epoch(), worker, 1])
            # The buffer's memory is kept for the next epoch (allocating and first touching it anew costs as
            # much as moving the samples through it), taken while in use so that two iterators never share it.
            buffer = ShuffleBuffer(self.buffer_size, rng, self._buffer_store)
            self._buffer_store = {}
            for chunk in self._chunks(shards):
                yield from batches.add(buffer.exchange(chunk))
            rest = buffer.drain()  # copies: nothing handed out refers to the buffer's memory
            self._buffer_store = buffer.store
            yield from batches.add(rest)
        yield from batches.rest()


class ShuffleBuffer:
    """A seeded shuffle buffer of `capacity` samples that moves whole columns, never one sample at a time.

    The order is that of the classic per-sample buffer: the first `capacity` samples fill it; each later
    sample swaps with slot j = rng.integers(capacity) (the sample there leaves, the new one stays); at the end
    the buffer leaves in the order rng.permutation(filled). `exchange` plays a record batch's swaps at once:
    a sample leaving from a slot that an earlier row of the same batch filled is that row, otherwise the
    stored one; each slot then keeps the last row put in it. Tested against the per-sample loop.
    """

    def __init__(self, capacity: int, rng: np.random.Generator, store: dict[str, np.ndarray] | None = None) -> None:
        """store: the `store` of an earlier buffer of the same capacity, to reuse its memory (its contents are
        not looked at; it is replaced if its columns differ)."""
        self.capacity, self.rng = capacity, rng
        self.filled = 0
        self.store: dict[str, np.ndarray] = store or {}

    def exchange(self, chunk: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Put the chunk's samples in; return those that leave (in order, fresh contiguous arrays)."""
        n = len(next(iter(chunk.values()))) if chunk else 0
        if n and not self.filled and not self._fits(chunk):
            self.store = {col: np.empty((self.capacity, *v.shape[1:]), v.dtype) for col, v in chunk.items()}
        fill = min(n, self.capacity - self.filled)
        if fill:
            for col, values in chunk.items():
                self.store[col][self.filled : self.filled + fill] = values[:fill]
            self.filled += fill
        m = n - fill
        if m == 0:
            return {col: values[:0].copy() for col, values in chunk.items()}
        slots = self.rng.integers(self.capacity, size=m)  # the same draws as m calls of rng.integers(capacity)
        rows = np.arange(fill, n)
        order = np.argsort(slots, kind="stable")  # by slot, then by arrival (rows are in arrival order)
        s, r = slots[order], rows[order]
        first = np.ones(m, bool)
        first[1:] = s[1:] != s[:-1]
        last = np.ones(m, bool)
        last[:-1] = first[1:]
        # What leaves at the arrival of each row: the stored sample of its slot if no earlier row of this
        # chunk took that slot, else the row that did.
        from_store = np.empty(m, bool)
        source = np.empty(m, np.int64)
        from_store[order] = first
        source[order] = np.where(first, s, np.roll(r, 1))
        stored, fresh = np.flatnonzero(from_store), np.flatnonzero(~from_store)
        out: dict[str, np.ndarray] = {}
        for col, values in chunk.items():
            store = self.store[col]
            leaving = np.empty((m, *store.shape[1:]), store.dtype)
            leaving[stored] = store[source[stored]]
            leaving[fresh] = values[source[fresh]]
            store[s[last]] = values[r[last]]
            out[col] = leaving
        return out

    def _fits(self, chunk: dict[str, np.ndarray]) -> bool:
        return self.store.keys() == chunk.keys() and all(
            len(store) == self.capacity and store.shape[1:] == chunk[col].shape[1:] and store.dtype == chunk[col].dtype
            for col, store in self.store.items())

    def drain(self) -> dict[str, np.ndarray]:
        """The samples still held, in a seeded random order; the buffer is empty after."""
        order = self.rng.permutation(self.filled)
        out = {col: store[order] for col, store in self.store.items()}
        self.filled = 0
        return out


class _Batcher:
    """Cuts a stream of column chunks into batches of `size` rows (dicts of tensors; META_COLUMNS stay numpy
    arrays), copying rows only where a batch spans two chunks or a column is a strided or read-only view."""

    def __init__(self, size: int, columns: Sequence[str]) -> None:
        self.size, self.columns = size, list(columns)
        self.pending: list[dict[str, np.ndarray]] = []
        self.rows = 0

    def _batch(self, parts: list[dict[str, np.ndarray]]) -> dict:
        out: dict = {}
        for col in self.columns:
            if len(parts) > 1:
                values = np.concatenate([p[col] for p in parts])
            else:  # a batch of one chunk: its rows as they are, unless strided or read-only (Arrow's buffers)
                values = parts[0][col]
                if not (values.flags.c_contiguous and values.flags.writeable):
                    values = values.copy()
            out[col] = values if col in META_COLUMNS else torch.from_numpy(values)
        return out

    def add(self, chunk: dict[str, np.ndarray]) -> Iterator[dict]:
        n = len(chunk[self.columns[0]]) if chunk else 0
        start = 0
        if self.pending and n:
            take = min(n, self.size - self.rows)
            self.pending.append({col: chunk[col][:take] for col in self.columns})
            self.rows += take
            start = take
            if self.rows < self.size:
                return
            yield self._batch(self.pending)
            self.pending, self.rows = [], 0
        while n - start >= self.size:
            yield self._batch([{col: chunk[col][start : start + self.size] for col in self.columns}])
            start += self.size
        if start < n:
            self.pending, self.rows = [{col: chunk[col][start:] for col in self.columns}], n - start

    def rest(self) -> Iterator[dict]:
        if self.pending:
            yield self._batch(self.pending)
            self.pending, self.rows = [], 0


def travel(chunk: dict[str, np.ndarray]) -> np.ndarray:
    """(N,) metres from each sample's first valid history point to its last valid future point (0 where the
    target has no valid point in either)."""
    hv, fv = chunk["hist_valid"], chunk["fut_valid"]
    rows = np.arange(len(hv))
    first = np.argmax(hv, axis=1)
    last = fv.shape[1] - 1 - np.argmax(fv[:, ::-1], axis=1)
    start, end = chunk["hist_xy"][rows, first], chunk["fut_xy"][rows, last]
    dist = np.hypot(*(end - start).T)
    return np.where(hv.any(axis=1) & fv.any(axis=1), dist, 0.0)


def make_loader(dataset: ShardDataset, num_workers: int = 0, multiprocessing_context: str | None = None, *,
                persistent: bool = False) -> DataLoader:
    """A DataLoader over the dataset's batches (the dataset batches; the loader only adds workers).

    Workers take whole shards, so more workers than shards leaves some idle. With workers, the loader
    yields their batches in turn (worker 0, 1, ..., 0, 1, ...), a fixed order for a fixed worker count.
    `persistent`: the workers outlive an epoch (iterate the same loader again for the next one, after
    `dataset.set_epoch`): each epoch gives the batches a new loader would, without starting new processes.
    """
    ctx: Any = None
    if num_workers:
        ctx = multiprocessing.get_context(multiprocessing_context)
        if persistent:
            dataset._shared_epoch = ctx.RawValue("q", dataset.epoch)
    return DataLoader(dataset, batch_size=None, num_workers=num_workers, collate_fn=_identity,
                      persistent_workers=bool(num_workers and persistent), pin_memory=False,
                      multiprocessing_context=ctx)
