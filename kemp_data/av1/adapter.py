"""Argoverse 1 adapter: one forecasting CSV (one sequence) → `Scene` (spec §1.2-1.4).

- Steps are the sorted unique TIMESTAMPs (real files jitter 0.08-0.15 s between frames); `timestamps_s`
  keeps the real values. 50 timestamps (train/val: 20 observed + 30 future) or 20 (test: observed only);
  the current step is index 19.
- Tracks are the unique TRACK_IDs in lexicographic order (the official loader's `np.unique`); a track's
  int64 id is its index in that order, and `Scene.track_names` keeps the UUID strings.
- OBJECT_TYPE: AGENT and AV → VEHICLE, OTHERS → UNSET (the dataset gives them no class: cars,
  pedestrians and cyclists alike); the strings are kept in `Scene.track_source_types`. Track category:
  AGENT → FOCAL_TRACK, the others UNSCORED_TRACK. The AV is the sdc.
- Targets: the AGENT ("agent"), or the AGENT then every other track observed at all 20 history steps
  ("all-observed").
- Velocity and heading are derived from the positions (`kinematics.py`); z and box sizes are 0 (not in
  the data).
- Map: lanes of the city's vector map near the targets (`vector_map.py`), or no map.
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import google_crc32c
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.csv as pacsv

from kemp_data.av1.kinematics import DEFAULT_MIN_SPEED_MPS, DEFAULT_WINDOW_STEPS, derive_velocity_heading
from kemp_data.av1.vector_map import VectorMap
from kemp_data.scene import MapFeatures, ObjectType, Scene, SceneError, TrackCategory, Tracks

COLUMNS = ("TIMESTAMP", "TRACK_ID", "OBJECT_TYPE", "X", "Y", "CITY_NAME")
_TYPES = {"TIMESTAMP": pa.float64(), "TRACK_ID": pa.string(), "OBJECT_TYPE": pa.string(), "X": pa.float64(),
          "Y": pa.float64(), "CITY_NAME": pa.string()}
OBJECT_TYPES = ("AGENT", "AV", "OTHERS")
OBJECT_TYPE_MAP = {"AGENT": ObjectType.VEHICLE, "AV": ObjectType.VEHICLE, "OTHERS": ObjectType.UNSET}
CATEGORY_MAP = {"AGENT": TrackCategory.FOCAL_TRACK, "AV": TrackCategory.UNSCORED_TRACK,
                "OTHERS": TrackCategory.UNSCORED_TRACK}
NUM_HISTORY = 20
NUM_FUTURE = 30
CURRENT_INDEX = NUM_HISTORY - 1
TargetMode = Literal["agent", "all-observed"]
TARGET_MODES = ("agent", "all-observed")

_TYPE_CODE = np.array([int(OBJECT_TYPE_MAP[t]) for t in OBJECT_TYPES], np.int8)
_CAT_CODE = np.array([int(CATEGORY_MAP[t]) for t in OBJECT_TYPES], np.int8)


class Av1FormatError(ValueError):
    """A file is not a valid Argoverse 1 forecasting CSV; the message names the file."""


@dataclass(frozen=True, eq=False)
class Av1Sequence:
    """One CSV's content, validated and arranged per track and step. A tracks, T steps, city frame."""

    path: Path
    sequence_id: str  # the file stem
    city: str
    timestamps_s: np.ndarray  # (T,) float64, sorted unique TIMESTAMPs
    track_names: tuple[str, ...]  # (A,) TRACK_IDs, lexicographic
    track_types: tuple[str, ...]  # (A,) OBJECT_TYPE of each track
    xy: np.ndarray  # (A, T, 2) float64, 0 where invalid
    valid: np.ndarray  # (A, T) bool
    agent_index: int
    av_index: int  # -1 if the file has no AV track
    crc32c: str  # of the file's bytes
    num_bytes: int


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def parse_sequence_csv(path: str | os.PathLike[str], data: bytes | None = None) -> Av1Sequence:
    """Read and validate one AV1 forecasting CSV. Raises Av1FormatError naming the file."""
    path = Path(path)
    if data is None:
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise Av1FormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    crc = f"{google_crc32c.value(data):08x}"
    if not data.strip():
        raise Av1FormatError(f"{path}: empty file (expected the header {','.join(COLUMNS)} and rows)")
    header = data.split(b"\n", 1)[0].decode("utf-8", "replace").strip().lstrip("\ufeff")
    names = [h.strip().strip('"') for h in header.split(",")]
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise Av1FormatError(f"{path}: missing column(s) {', '.join(missing)} (header: {header[:200]!r}; "
                             f"expected {','.join(COLUMNS)})")
    dup = sorted({c for c in COLUMNS if names.count(c) > 1})
    if dup:
        raise Av1FormatError(f"{path}: column(s) {', '.join(dup)} appear twice in the header")
    try:
        table = pacsv.read_csv(
            io.BytesIO(data),
            read_options=pacsv.ReadOptions(use_threads=False),
            # only an empty cell is missing: "NaN", "nan", "inf" parse as numbers and are refused below as such
            convert_options=pacsv.ConvertOptions(column_types=_TYPES, include_columns=list(COLUMNS),
                                                 null_values=[""], strings_can_be_null=False),
        )
    except (pa.ArrowInvalid, pa.ArrowTypeError, UnicodeDecodeError) as exc:
        raise Av1FormatError(f"{path}: not a valid AV1 forecasting CSV: {_one_line(exc)}") from None
    n = table.num_rows
    if n == 0:
        raise Av1FormatError(f"{path}: no rows after the header")
    for name in COLUMNS:
        col = table.column(name)
        if col.null_count:
            row = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
            raise Av1FormatError(f"{path}: column {name} is empty in data row {row + 1}")
    ts = table.column("TIMESTAMP").to_numpy()
    x = table.column("X").to_numpy()
    y = table.column("Y").to_numpy()
    for name, arr in (("TIMESTAMP", ts), ("X", x), ("Y", y)):
        bad = ~np.isfinite(arr)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise Av1FormatError(f"{path}: column {name} is {arr[row]} (not finite) in data row {row + 1}")

    city_col = table.column("CITY_NAME").combine_chunks()
    cities = pc.unique(city_col).to_pylist()
    if len(cities) != 1:
        raise Av1FormatError(f"{path}: CITY_NAME is not constant ({', '.join(sorted(cities)[:4])})")
    city = cities[0]

    type_col = table.column("OBJECT_TYPE").combine_chunks()
    type_idx = pc.index_in(type_col, value_set=pa.array(OBJECT_TYPES))
    if type_idx.null_count:
        row = int(np.flatnonzero(type_idx.is_null().to_numpy(zero_copy_only=False))[0])
        raise Av1FormatError(f"{path}: OBJECT_TYPE {type_col[row].as_py()!r} in data row {row + 1} is not one of "
                             f"{', '.join(OBJECT_TYPES)}")
    type_idx = type_idx.to_numpy().astype(np.int64)

    track_col = table.column("TRACK_ID").combine_chunks()
    uniq = pc.unique(track_col)
    uniq = pc.take(uniq, pc.array_sort_indices(uniq))
    track_idx = pc.index_in(track_col, value_set=uniq).to_numpy().astype(np.int64)
    track_names = tuple(uniq.to_pylist())
    if "" in track_names:
        row = int(np.flatnonzero(track_idx == track_names.index(""))[0])
        raise Av1FormatError(f"{path}: TRACK_ID is empty in data row {row + 1}")
    a = len(track_names)

    times, step_idx = np.unique(ts, return_inverse=True)
    t = len(times)
    if t not in (NUM_HISTORY + NUM_FUTURE, NUM_HISTORY):
        raise Av1FormatError(f"{path}: {t} distinct timestamps; expected {NUM_HISTORY + NUM_FUTURE} (train/val: "
                             f"{NUM_HISTORY} observed + {NUM_FUTURE} future) or {NUM_HISTORY} (test: observed only)")

    key = track_idx * t + step_idx
    counts = np.bincount(key, minlength=a * t)
    if counts.max() > 1:
        k = int(np.argmax(counts > 1))
        raise Av1FormatError(f"{path}: track {track_names[k // t]} has {counts[k]} rows at TIMESTAMP "
                             f"{float(times[k % t])!r} (one row per track and timestamp expected)")

    ttype = np.full(a, -1, np.int64)
    ttype[track_idx] = type_idx
    mixed = ttype[track_idx] != type_idx
    if mixed.any():
        k = int(track_idx[np.argmax(mixed)])
        raise Av1FormatError(f"{path}: track {track_names[k]} changes OBJECT_TYPE between rows")
    agents = np.flatnonzero(ttype == 0)
    if len(agents) != 1:
        raise Av1FormatError(f"{path}: {len(agents)} AGENT tracks; exactly one expected")
    avs = np.flatnonzero(ttype == 1)
    if len(avs) > 1:
        raise Av1FormatError(f"{path}: {len(avs)} AV tracks; at most one expected")

    xy = np.zeros((a, t, 2))
    xy[track_idx, step_idx, 0] = x
    xy[track_idx, step_idx, 1] = y
    valid = (counts == 1).reshape(a, t)
    return Av1Sequence(
        path=path, sequence_id=path.stem, city=city, timestamps_s=times, track_names=track_names,
        track_types=tuple(OBJECT_TYPES[i] for i in ttype), xy=xy, valid=valid, agent_index=int(agents[0]),
        av_index=int(avs[0]) if len(avs) else -1, crc32c=crc, num_bytes=len(data),
    )


def select_targets(seq: Av1Sequence, targets: TargetMode) -> np.ndarray:
    """Track indices to predict: the AGENT, then (all-observed) every other track seen at all 20 history steps."""
    if targets not in TARGET_MODES:
        raise ValueError(f"targets must be one of {', '.join(TARGET_MODES)}, not {targets!r}")
    out = [seq.agent_index]
    if targets == "all-observed":
        full = np.flatnonzero(seq.valid[:, :NUM_HISTORY].all(axis=1))
        out += [int(i) for i in full if i != seq.agent_index]
    return np.array(out, np.int32)


def map_query_box(seq: Av1Sequence, targets: np.ndarray, radius_m: float) -> tuple[float, float, float, float]:
    """The box around the targets' observed positions (steps <= current), grown by radius_m.

    Only the history is used, so a test-split sequence and its train/val twin select the same lanes.
    """
    obs = seq.valid[targets, : CURRENT_INDEX + 1]
    pts = seq.xy[targets, : CURRENT_INDEX + 1][obs]
    if len(pts) == 0:
        return (0.0, 0.0, -1.0, -1.0)  # empty box
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return (float(lo[0] - radius_m), float(lo[1] - radius_m), float(hi[0] + radius_m), float(hi[1] + radius_m))


def scene_from_sequence(seq: Av1Sequence, *, targets: TargetMode = "agent", vector_map: VectorMap | None = None,
                        map_radius_m: float = 100.0, min_speed_mps: float = DEFAULT_MIN_SPEED_MPS,
                        window_steps: int = DEFAULT_WINDOW_STEPS, map_around_all: bool = False) -> Scene:
    """Build the Scene of one sequence (optionally with the lanes of its city's vector map).

    The map holds the lanes near the targets' observed positions, or with `map_around_all` near every track
    observed at the current step (for conversions that make a sample for each of them).
    """
    a, t = seq.valid.shape
    vel, heading = derive_velocity_heading(seq.xy, seq.valid, seq.timestamps_s, CURRENT_INDEX, min_speed_mps,
                                           window_steps)
    position = np.zeros((a, t, 3))
    position[..., :2] = seq.xy
    type_idx = np.array([OBJECT_TYPES.index(s) for s in seq.track_types], np.int64)
    tracks = Tracks(
        ids=np.arange(a, dtype=np.int64),
        object_type=_TYPE_CODE[type_idx],
        position=position,
        size=np.zeros((a, t, 3), np.float32),
        heading=heading,
        velocity=vel,
        valid=seq.valid,
    )
    ttp = select_targets(seq, targets)
    if vector_map is not None:
        around = np.flatnonzero(seq.valid[:, CURRENT_INDEX]) if map_around_all else ttp
        mf = vector_map.select_box(*map_query_box(seq, around, map_radius_m))
    else:
        mf = MapFeatures.empty()
    return Scene(
        dataset="av1", scenario_id=seq.sequence_id, timestamps_s=seq.timestamps_s, current_index=CURRENT_INDEX,
        tracks=tracks, tracks_to_predict=ttp, predict_difficulty=np.zeros(len(ttp), np.int8),
        sdc_index=seq.av_index, objects_of_interest=np.zeros(0, np.int64), map=mf, city=seq.city,
        track_names=seq.track_names, track_source_types=seq.track_types, track_category=_CAT_CODE[type_idx],
    )


MapLookup = Callable[[str, Path], "VectorMap | None"]


def read_av1_file(path: str | os.PathLike[str], *, targets: TargetMode = "agent", maps: MapLookup | None = None,
                  map_radius_m: float = 100.0, min_speed_mps: float = DEFAULT_MIN_SPEED_MPS,
                  window_steps: int = DEFAULT_WINDOW_STEPS) -> Scene:
    """One CSV → Scene. `maps(city, csv_path)` gives the city's VectorMap (or None for no map)."""
    seq = parse_sequence_csv(path)
    vm = maps(seq.city, seq.path) if maps is not None else None
    try:
        return scene_from_sequence(seq, targets=targets, vector_map=vm, map_radius_m=map_radius_m,
                                   min_speed_mps=min_speed_mps, window_steps=window_steps)
    except SceneError as exc:
        raise Av1FormatError(f"{path}: {exc}") from None
