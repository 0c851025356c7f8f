"""Per-scenario ground-truth tracks, stored beside each shard (`tracks/part-00003-of-00016.parquet` beside
`samples/part-00003-of-00016.*`; `.arrow`, an Arrow IPC file, beside `--format arrow` shards).

Scoring needs more than the target's own future: the WOMD overlap rate checks every object valid at the
current step, and the trajectory type and miss thresholds need world-frame states. So every shard has a
companion table with one row per scenario holding the world-frame states of all tracks valid at the
current step plus every prediction target, at every step. `kemp-score --ground-truth SHARDS` reads it and
gets exactly what it would get from the raw files.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from kemp_data.io.arrow import from_numpy, to_numpy
from kemp_data.io.parquet import open_parquet
from kemp_data.jit import njit
from kemp_data.scene import Scene
from kemp_data.shards.manifest import ShardError, read_manifest, verify_file
from kemp_data.shards.writer import ipc_codec, parquet_compression

# Feature order of `states`, the one the official WOMD metrics op takes.
STATE_FEATURES = ("x", "y", "length", "width", "heading", "velocity_x", "velocity_y")


@dataclass(frozen=True, eq=False)
class ScenarioTracks:
    """What scoring needs of one scenario. A tracks kept, T steps, world frame."""

    dataset: str
    scenario_id: str
    current_index: int
    track_id: np.ndarray  # (A,) int64
    object_type: np.ndarray  # (A,) int8, ObjectType
    states: np.ndarray  # (A, T, 7) float64, STATE_FEATURES (float64: city-scale positions keep mm precision)
    valid: np.ndarray  # (A, T) bool
    tracks_to_predict: np.ndarray  # (N,) int32, indices into these A tracks
    difficulty: np.ndarray  # (N,) int8
    sdc_index: int  # index into these A tracks, -1 if absent
    track_name: tuple[str, ...] = ()  # (A,) the dataset's own track ids (Argoverse strings), or empty

    @staticmethod
    def from_scene(scene: Scene) -> ScenarioTracks:
        """Keep the tracks valid at the current step, the prediction targets and the SDC."""
        tr = scene.tracks
        idx, new_index = _kept(scene)
        states = np.empty((len(idx), tr.num_steps, len(STATE_FEATURES)))
        _gather_states(idx, tr.position, tr.size, tr.heading, tr.velocity, states)
        return ScenarioTracks(
            dataset=scene.dataset, scenario_id=scene.scenario_id, current_index=scene.current_index,
            track_id=tr.ids[idx], object_type=tr.object_type[idx], states=states,
            valid=tr.valid[idx], tracks_to_predict=new_index[scene.tracks_to_predict].astype(np.int32),
            difficulty=scene.predict_difficulty.copy(),
            sdc_index=int(new_index[scene.sdc_index]) if scene.sdc_index >= 0 else -1,
            track_name=tuple(scene.track_names[i] for i in idx) if scene.track_names else (),
        )


def _kept(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the tracks a tracks table keeps (valid now, targets, the SDC), and each track's new index
    (-1: dropped)."""
    tr = scene.tracks
    keep = tr.valid[:, scene.current_index].copy()
    keep[scene.tracks_to_predict] = True
    if scene.sdc_index >= 0:
        keep[scene.sdc_index] = True
    idx = np.flatnonzero(keep)
    new_index = np.full(tr.num_tracks, -1, np.int64)
    new_index[idx] = np.arange(len(idx))
    return idx, new_index


@njit
def _gather_states(idx, position, size, heading, velocity, out):
    """out (A, T, 7) float64 ← STATE_FEATURES of tracks idx (A,): x, y (position, float64), length, width,
    heading, velocity x, y (float32, widened exactly)."""
    for a in range(len(idx)):
        j = idx[a]
        for t in range(out.shape[1]):
            out[a, t, 0] = position[j, t, 0]
            out[a, t, 1] = position[j, t, 1]
            out[a, t, 2] = size[j, t, 0]
            out[a, t, 3] = size[j, t, 1]
            out[a, t, 4] = heading[j, t]
            out[a, t, 5] = velocity[j, t, 0]
            out[a, t, 6] = velocity[j, t, 1]


def _list_array(parts: list[np.ndarray], dtype: np.dtype | type, value_type: pa.DataType) -> pa.ListArray:
    """A list column from one numpy array per row, built from the concatenated values and their offsets (a
    sequence of arrays would go through Python objects, element by element)."""
    offsets = np.zeros(len(parts) + 1, np.int32)
    np.cumsum([len(x) for x in parts], out=offsets[1:])
    values = np.concatenate(parts).astype(dtype, copy=False) if parts else np.zeros(0, dtype)
    return _list_of(offsets, values, value_type)


def _list_of(offsets: np.ndarray, values: np.ndarray, value_type: pa.DataType) -> pa.ListArray:
    return pa.ListArray.from_arrays(from_numpy(offsets, pa.int32()), from_numpy(values, value_type))


@njit
def _split_states(states, xy, rest):
    """states (n, 7) float64 → xy (n, 2) float64 and rest (n, 5) float32 (length, width, heading, velocity:
    float32 in every Scene, so the narrowing is exact)."""
    for i in range(states.shape[0]):
        xy[i, 0] = states[i, 0]
        xy[i, 1] = states[i, 1]
        for k in range(5):
            rest[i, k] = states[i, 2 + k]


@njit
def _gather_split(idx, position, size, heading, velocity, xy, rest):
    """What `_gather_states` then `_split_states` give, in one pass: xy (A * T, 2) float64, rest (A * T, 5)
    float32 of tracks idx (A,)."""
    t_n = position.shape[1]
    for a in range(len(idx)):
        j = idx[a]
        for t in range(t_n):
            r = a * t_n + t
            xy[r, 0] = position[j, t, 0]
            xy[r, 1] = position[j, t, 1]
            rest[r, 0] = size[j, t, 0]
            rest[r, 1] = size[j, t, 1]
            rest[r, 2] = heading[j, t]
            rest[r, 3] = velocity[j, t, 0]
            rest[r, 4] = velocity[j, t, 1]


@njit
def _join_states(xy, rest, states):
    for i in range(states.shape[0]):
        states[i, 0] = xy[i, 0]
        states[i, 1] = xy[i, 1]
        for k in range(5):
            states[i, 2 + k] = rest[i, k]


# Min/max statistics are kept for the scalar columns only: nothing filters on the values inside the lists, and
# computing them for ~50,000 states per scenario costs more than encoding them.
_STATISTICS = ["dataset", "scenario_id", "current_index", "num_tracks", "num_steps", "sdc_index"]

# Layout 2 (2026-12-14): the states in two columns with the dtypes they have in a Scene, x, y float64 and the rest
# float32: 36 instead of 56 bytes per state, ~30% less to compress (bench/bench_shard_writers.py). Layout 1, one
# float64 `states` column, still reads.
TRACKS_LAYOUT = 2
_REST_FEATURES = STATE_FEATURES[2:]

SCHEMA = pa.schema([
    pa.field("dataset", pa.string(), nullable=False),
    pa.field("scenario_id", pa.string(), nullable=False),
    pa.field("current_index", pa.int32(), nullable=False),
    pa.field("num_tracks", pa.int32(), nullable=False),
    pa.field("num_steps", pa.int32(), nullable=False),
    pa.field("track_id", pa.list_(pa.int64()), nullable=False),
    pa.field("object_type", pa.list_(pa.int8()), nullable=False),
    pa.field("states_xy", pa.list_(pa.float64()), nullable=False,
             metadata={"shape": '["num_tracks", "num_steps", 2]', "features": "x,y"}),
    pa.field("states_f32", pa.list_(pa.float32()), nullable=False,
             metadata={"shape": '["num_tracks", "num_steps", 5]', "features": ",".join(_REST_FEATURES)}),
    pa.field("valid", pa.list_(pa.bool_()), nullable=False, metadata={"shape": '["num_tracks", "num_steps"]'}),
    pa.field("tracks_to_predict", pa.list_(pa.int32()), nullable=False),
    pa.field("difficulty", pa.list_(pa.int8()), nullable=False),
    pa.field("sdc_index", pa.int32(), nullable=False),
    pa.field("track_name", pa.list_(pa.string()), nullable=False),
], metadata={"kemp_table": "scenario-tracks", "kemp_tracks_layout": str(TRACKS_LAYOUT)})


class _Row(NamedTuple):
    """One scenario's row as the writer holds it until the next flush (states split by dtype, flat)."""

    dataset: str
    scenario_id: str
    current_index: int
    num_steps: int
    track_id: np.ndarray
    object_type: np.ndarray
    xy: np.ndarray  # (A * T, 2) float64
    rest: np.ndarray  # (A * T, 5) float32
    valid: np.ndarray  # (A * T,) bool
    tracks_to_predict: np.ndarray
    difficulty: np.ndarray
    sdc_index: int
    track_name: tuple[str, ...]


def _scene_row(scene: Scene) -> _Row:
    tr = scene.tracks
    idx, new_index = _kept(scene)
    n = len(idx) * tr.num_steps
    xy, rest = np.empty((n, 2)), np.empty((n, 5), np.float32)
    _gather_split(idx, tr.position, tr.size, tr.heading, tr.velocity, xy, rest)
    return _Row(scene.dataset, scene.scenario_id, scene.current_index, tr.num_steps, tr.ids[idx],
                tr.object_type[idx], xy, rest, tr.valid[idx].reshape(-1),
                new_index[scene.tracks_to_predict].astype(np.int32), scene.predict_difficulty,
                int(new_index[scene.sdc_index]) if scene.sdc_index >= 0 else -1,
                tuple(scene.track_names[i] for i in idx) if scene.track_names else ())


class TracksWriter:
    """Collects scenario rows and writes them under a temporary name, renamed on close. A path ending in
    `.arrow` gets an Arrow IPC file (lz4 by default), any other a Parquet file (zstd by default); `compression`
    is a codec name of kemp_data.shards.writer.COMPRESSIONS ("none", or one of the file format's)."""

    def __init__(self, path: Path, compression: str | None = None) -> None:
        self.path = Path(path)
        self._tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self._writer: pq.ParquetWriter | ipc.RecordBatchFileWriter
        if self.path.suffix == ".arrow":
            self._writer = ipc.new_file(str(self._tmp), SCHEMA, options=ipc.IpcWriteOptions(
                compression=ipc_codec(compression or "lz4"), use_threads=False))
        else:
            self._writer = pq.ParquetWriter(self._tmp, SCHEMA, **parquet_compression(compression or "zstd"),
                                            use_dictionary=["dataset"], write_statistics=_STATISTICS,
                                            write_page_checksum=True)
        self._rows: list[_Row] = []

    def write(self, st: ScenarioTracks) -> None:
        a, t = st.valid.shape
        xy, rest = np.empty((a * t, 2)), np.empty((a * t, 5), np.float32)
        _split_states(np.ascontiguousarray(st.states, np.float64).reshape(a * t, 7), xy, rest)
        self._add(_Row(st.dataset, st.scenario_id, st.current_index, t, st.track_id, st.object_type, xy, rest,
                       st.valid.reshape(-1), st.tracks_to_predict, st.difficulty, st.sdc_index, st.track_name))

    def write_scene(self, scene: Scene) -> None:
        """`write(ScenarioTracks.from_scene(scene))` without building the float64 states in between."""
        self._add(_scene_row(scene))

    def _add(self, row: _Row) -> None:
        self._rows.append(row)
        if len(self._rows) >= 64:
            self._flush()

    def _flush(self) -> None:
        if not self._rows:
            return
        r = self._rows
        names = [list(x.track_name) for x in r]
        name_offsets = np.zeros(len(r) + 1, np.int32)
        np.cumsum([len(x) for x in names], out=name_offsets[1:])
        step_offsets = np.zeros(len(r) + 1, np.int32)
        np.cumsum([len(x.valid) for x in r], out=step_offsets[1:])
        cols = [
            from_numpy([x.dataset for x in r], pa.string()),
            from_numpy([x.scenario_id for x in r], pa.string()),
            from_numpy([x.current_index for x in r], pa.int32()),
            from_numpy([len(x.track_id) for x in r], pa.int32()),
            from_numpy([x.num_steps for x in r], pa.int32()),
            _list_array([x.track_id for x in r], np.int64, pa.int64()),
            _list_array([x.object_type for x in r], np.int8, pa.int8()),
            _list_of(step_offsets * 2, np.concatenate([x.xy for x in r]).reshape(-1), pa.float64()),
            _list_of(step_offsets * 5, np.concatenate([x.rest for x in r]).reshape(-1), pa.float32()),
            _list_of(step_offsets, np.concatenate([x.valid for x in r]), pa.bool_()),
            _list_array([x.tracks_to_predict for x in r], np.int32, pa.int32()),
            _list_array([x.difficulty for x in r], np.int8, pa.int8()),
            from_numpy([x.sdc_index for x in r], pa.int32()),
            pa.ListArray.from_arrays(from_numpy(name_offsets, pa.int32()),
                                     from_numpy([n for x in names for n in x], pa.string())),
        ]
        self._writer.write_table(pa.Table.from_arrays(cols, schema=SCHEMA))
        self._rows = []

    def close(self) -> None:
        self._flush()
        self._writer.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        try:
            self._writer.close()
        finally:
            if self._tmp.exists():
                self._tmp.unlink()

    def __enter__(self) -> TracksWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


def _lists(col: pa.Array) -> tuple[np.ndarray, np.ndarray]:
    """A list column as (flat values, offsets) numpy arrays, without going through Python objects."""
    return to_numpy(col.values), to_numpy(col.offsets)


def _batches(path: str | os.PathLike[str]) -> Iterator[pa.RecordBatch]:
    """The record batches of a tracks file; any read error (a damaged or truncated file) names the file."""
    try:
        if str(path).endswith(".arrow"):
            with pa.memory_map(str(path)) as source:
                reader = ipc.open_file(source)
                for i in range(reader.num_record_batches):
                    batch = reader.get_batch(i)
                    batch.validate(full=True)
                    yield batch
        else:
            yield from open_parquet(path, page_checksum_verification=True).iter_batches(batch_size=64)
    except (OSError, pa.ArrowException) as exc:
        text = str(exc).strip()
        raise ShardError(f"{path}: not a readable ground-truth tracks table (damaged or truncated?): "
                         f"{text.splitlines()[0] if text else type(exc).__name__}") from exc


def read_tracks_file(path: str | os.PathLike[str]) -> Iterator[ScenarioTracks]:
    """Yield the ScenarioTracks rows of one tracks file (Parquet or Arrow IPC, by its name; either layout).
    Nothing checks the whole file here: `iter_scenario_tracks` checks it against its folder's manifest."""
    for batch in _batches(path):
        names_in = batch.schema.names
        scalars = {k: batch.column(k).to_pylist() for k in ("dataset", "scenario_id", "current_index",
                                                             "num_tracks", "num_steps", "sdc_index")}
        state_cols = ("states",) if "states" in names_in else ("states_xy", "states_f32")  # layout 1 or 2
        lists = {k: _lists(batch.column(k)) for k in ("track_id", "object_type", *state_cols, "valid",
                                                     "tracks_to_predict", "difficulty")}
        names = (batch.column("track_name").to_pylist() if "track_name" in names_in
                 else [[] for _ in range(batch.num_rows)])

        def row(name: str, i: int, lists: dict[str, tuple[np.ndarray, np.ndarray]] = lists) -> np.ndarray:
            values, offsets = lists[name]
            return values[offsets[i] : offsets[i + 1]]

        for i in range(batch.num_rows):
            a, t = scalars["num_tracks"][i], scalars["num_steps"][i]
            if len(state_cols) == 1:
                states = row("states", i).astype(np.float64).reshape(a, t, 7)
            else:
                states = np.empty((a, t, 7))
                _join_states(row("states_xy", i).astype(np.float64).reshape(a * t, 2),
                             row("states_f32", i).astype(np.float32).reshape(a * t, 5), states.reshape(a * t, 7))
            yield ScenarioTracks(
                dataset=scalars["dataset"][i], scenario_id=scalars["scenario_id"][i],
                current_index=scalars["current_index"][i],
                track_id=row("track_id", i).astype(np.int64),
                object_type=row("object_type", i).astype(np.int8),
                states=states,
                valid=row("valid", i).astype(np.bool_).reshape(a, t),
                tracks_to_predict=row("tracks_to_predict", i).astype(np.int32),
                difficulty=row("difficulty", i).astype(np.int8),
                sdc_index=scalars["sdc_index"][i],
                track_name=tuple(names[i]),
            )


def tracks_files(folder: str | os.PathLike[str], *, verify: bool = True) -> list[Path]:
    """The ground-truth tracks files of a shard folder, in shard order. `verify`: every one is checked in full
    (size and CRC-32C against the manifest) first, so that a damaged table is an error naming it before anything
    is read from any of them."""
    manifest = read_manifest(folder)
    if not verify:
        return [Path(folder) / shard["tracks_file"] for shard in manifest["shards"]]
    return [verify_file(folder, shard["tracks_file"], shard["tracks_bytes"], shard["tracks_crc32c"])
            for shard in manifest["shards"]]


def iter_scenario_tracks(folder: str | os.PathLike[str], *, verify: bool = True) -> Iterator[ScenarioTracks]:
    """Every scenario's ground-truth tracks of a shard folder, in shard order; with `verify` (the default)
    every tracks file is checked against the manifest before the first row is yielded (scoring relies on
    this: a damaged table can never change a metric)."""
    for path in tracks_files(folder, verify=verify):
        yield from read_tracks_file(path)
