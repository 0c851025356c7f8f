"""Per-scenario ground-truth tracks, stored beside each shard (`tracks-00003-of-00016.parquet`).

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

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from kemp_data._numba import njit
from kemp_data.scene import Scene
from kemp_data.shards.writer import ZSTD_LEVEL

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
        keep = tr.valid[:, scene.current_index].copy()
        keep[scene.tracks_to_predict] = True
        if scene.sdc_index >= 0:
            keep[scene.sdc_index] = True
        idx = np.flatnonzero(keep)
        new_index = np.full(tr.num_tracks, -1, np.int64)
        new_index[idx] = np.arange(len(idx))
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
    return pa.ListArray.from_arrays(pa.array(offsets, pa.int32()), pa.array(values, value_type))


# Min/max statistics are kept for the scalar columns only: nothing filters on the values inside the lists, and
# computing them for ~50,000 states per scenario costs more than encoding them.
_STATISTICS = ["dataset", "scenario_id", "current_index", "num_tracks", "num_steps", "sdc_index"]

SCHEMA = pa.schema([
    pa.field("dataset", pa.string(), nullable=False),
    pa.field("scenario_id", pa.string(), nullable=False),
    pa.field("current_index", pa.int32(), nullable=False),
    pa.field("num_tracks", pa.int32(), nullable=False),
    pa.field("num_steps", pa.int32(), nullable=False),
    pa.field("track_id", pa.list_(pa.int64()), nullable=False),
    pa.field("object_type", pa.list_(pa.int8()), nullable=False),
    pa.field("states", pa.list_(pa.float64()), nullable=False,
             metadata={"shape": '["num_tracks", "num_steps", 7]', "features": ",".join(STATE_FEATURES)}),
    pa.field("valid", pa.list_(pa.bool_()), nullable=False, metadata={"shape": '["num_tracks", "num_steps"]'}),
    pa.field("tracks_to_predict", pa.list_(pa.int32()), nullable=False),
    pa.field("difficulty", pa.list_(pa.int8()), nullable=False),
    pa.field("sdc_index", pa.int32(), nullable=False),
    # Added after the first release: files without it read back with empty names.
    pa.field("track_name", pa.list_(pa.string()), nullable=False),
], metadata={"kemp_table": "scenario-tracks"})


def tracks_name(shard_file: str) -> str:
    """`part-00003-of-00016.parquet` → `tracks-00003-of-00016.parquet` (always Parquet)."""
    stem = shard_file.split(".")[0]
    return "tracks-" + stem[len("part-"):] + ".parquet"


class TracksWriter:
    """Collects ScenarioTracks rows and writes them under a temporary name, renamed on close."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self._writer = pq.ParquetWriter(self._tmp, SCHEMA, compression="zstd", compression_level=ZSTD_LEVEL,
                                        use_dictionary=["dataset"], write_statistics=_STATISTICS)
        self._rows: list[ScenarioTracks] = []

    def write(self, st: ScenarioTracks) -> None:
        self._rows.append(st)
        if len(self._rows) >= 64:
            self._flush()

    def _flush(self) -> None:
        if not self._rows:
            return
        r = self._rows
        names = [list(x.track_name) for x in r]
        name_offsets = np.zeros(len(r) + 1, np.int32)
        np.cumsum([len(x) for x in names], out=name_offsets[1:])
        cols = [
            pa.array([x.dataset for x in r], pa.string()),
            pa.array([x.scenario_id for x in r], pa.string()),
            pa.array([x.current_index for x in r], pa.int32()),
            pa.array([len(x.track_id) for x in r], pa.int32()),
            pa.array([x.valid.shape[1] for x in r], pa.int32()),
            _list_array([x.track_id for x in r], np.int64, pa.int64()),
            _list_array([x.object_type for x in r], np.int8, pa.int8()),
            _list_array([x.states.reshape(-1) for x in r], np.float64, pa.float64()),
            _list_array([x.valid.reshape(-1) for x in r], np.bool_, pa.bool_()),
            _list_array([x.tracks_to_predict for x in r], np.int32, pa.int32()),
            _list_array([x.difficulty for x in r], np.int8, pa.int8()),
            pa.array([x.sdc_index for x in r], pa.int32()),
            pa.ListArray.from_arrays(pa.array(name_offsets, pa.int32()),
                                     pa.array([n for x in names for n in x], pa.string())),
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
    return col.values.to_numpy(zero_copy_only=False), col.offsets.to_numpy()


def read_tracks_file(path: str | os.PathLike[str]) -> Iterator[ScenarioTracks]:
    """Yield the ScenarioTracks rows of one tracks file."""
    pf = pq.ParquetFile(path)
    for batch in pf.iter_batches(batch_size=64):
        scalars = {k: batch.column(k).to_pylist() for k in ("dataset", "scenario_id", "current_index",
                                                             "num_tracks", "num_steps", "sdc_index")}
        lists = {k: _lists(batch.column(k)) for k in ("track_id", "object_type", "states", "valid",
                                                     "tracks_to_predict", "difficulty")}
        names = (batch.column("track_name").to_pylist() if "track_name" in batch.schema.names
                 else [[] for _ in range(batch.num_rows)])

        def row(name: str, i: int, lists: dict[str, tuple[np.ndarray, np.ndarray]] = lists) -> np.ndarray:
            values, offsets = lists[name]
            return values[offsets[i] : offsets[i + 1]]

        for i in range(batch.num_rows):
            a, t = scalars["num_tracks"][i], scalars["num_steps"][i]
            yield ScenarioTracks(
                dataset=scalars["dataset"][i], scenario_id=scalars["scenario_id"][i],
                current_index=scalars["current_index"][i],
                track_id=row("track_id", i).astype(np.int64),
                object_type=row("object_type", i).astype(np.int8),
                states=row("states", i).astype(np.float64).reshape(a, t, 7),
                valid=row("valid", i).astype(np.bool_).reshape(a, t),
                tracks_to_predict=row("tracks_to_predict", i).astype(np.int32),
                difficulty=row("difficulty", i).astype(np.int8),
                sdc_index=scalars["sdc_index"][i],
                track_name=tuple(names[i]),
            )


def iter_scenario_tracks(folder: str | os.PathLike[str]) -> Iterator[ScenarioTracks]:
    """Every scenario's ground-truth tracks of a shard folder, in shard order."""
    from kemp_data.shards.reader import ShardError, read_manifest

    manifest = read_manifest(folder)
    for shard in manifest["shards"]:
        path = Path(folder) / shard.get("tracks_file", tracks_name(shard["file"]))
        if not path.exists():
            raise ShardError(f"{path}: missing (the ground-truth tracks of shard {shard['file']})")
        yield from read_tracks_file(path)
