"""Reading and validating predictions, and matching them to the ground truth (WOMD spec §2, §9, §11).

Two input forms give the same `PredictionSet`:

- **Parquet**, one row per mode: ``scenario_id`` (string), ``track_id`` (int64), ``score`` (float32),
  ``x``, ``y`` (list<float32>, world frame) and an optional integer ``mode``. A trajectory has either
  16 points at 2 Hz (track steps 15, 20, …, 90) or 80 points at 10 Hz (track steps 11, …, 90), told
  apart by its length; an 80-point one keeps indices 4, 9, …, 79 (the official tutorial's ``[4::5]``).
  Modes of an agent are ordered by ``mode`` when the column exists, else by their order in the file.
  That order matters: minADE, minFDE and miss rate use the first K = 6 in list order (spec §2).
- The leaderboard's own format: serialized ``MotionChallengeSubmission`` files, or a ``.tar.gz`` of them
  (`kemp_metrics.submission`), marginal or joint.

Every problem is a `PredictionError` with one line naming the file and a few offending rows or ids.
Row numbers are 0-based positions in the file (in file order across its row groups).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from kemp_data.io.sniff import sniff
from kemp_metrics.errors import GroundTruthError, PredictionError

__all__ = [
    "NUM_POINTS",
    "NUM_POINTS_10HZ",
    "PredictionSet",
    "ScenarioMatch",
    "UnitPlan",
    "match_scenario",
    "plan_units",
    "read_predictions",
    "read_predictions_parquet",
    "to_metric_inputs",
]

NUM_POINTS = 16  # 2 Hz points of a WOMD trajectory: track steps 15, 20, ..., 90 (spec §2)
NUM_POINTS_10HZ = 80  # 10 Hz points: track steps 11, ..., 90
# Indices of the 2 Hz points inside an 80-point trajectory (the tutorial's [..., 4::5, :]).
SUBSAMPLE_10HZ = np.arange(4, NUM_POINTS_10HZ, 5)
REQUIRED_COLUMNS = ("scenario_id", "track_id", "score", "x", "y")
MAX_LISTED = 5  # offending rows/ids named in one message
BATCH_ROWS = 65_536

PredictionKind = Literal["marginal", "joint"]


def listed(items: Sequence, total: int | None = None, limit: int = MAX_LISTED) -> str:
    """'a, b, c' or 'a, b, c, … (12 in all)' for messages."""
    total = len(items) if total is None else total
    shown = ", ".join(str(x) for x in list(items)[:limit])
    return shown if total <= limit else f"{shown}, … ({total} in all)"


def _rows(rows: np.ndarray) -> str:
    rows = np.asarray(rows)
    word = "row" if rows.size == 1 else "rows"
    return f"{word} {listed(rows.tolist())}"


@dataclass(frozen=True, eq=False)
class PredictionSet:
    """Validated predictions of one source, one unit (MultimodalPrediction) per row.

    Units are sorted by scenario id, then by their first track id, so the same predictions give the same
    unit order (and the same numbers, to the last bit) whatever the file order or format.

    source: the file the predictions came from (for messages).
    kind: "marginal" (one agent per unit, N = 1) or "joint" (an interacting pair, N = 2).
    scenario_ids: (S,) the predicted scenarios, sorted.
    unit_scenario: (U,) int64 index into scenario_ids, non-decreasing.
    track_id: (U, N) int64, the agents' Track.id (the same agents for every mode of a unit).
    trajectories: (U, K, N, 16, 2) float32, world-frame x, y at track steps 15, 20, ..., 90; K = the most
        modes of any unit, slots past a unit's num_modes are zero padding.
    scores: (U, K) float32 >= 0, the raw confidence of each mode (padding 0).
    num_modes: (U,) int64 in 1..K, the unit's modes in list order.
    metadata: the submission's metadata fields when read from a MotionChallengeSubmission.
    """

    source: str
    kind: PredictionKind
    scenario_ids: tuple[str, ...]
    unit_scenario: np.ndarray
    track_id: np.ndarray
    trajectories: np.ndarray
    scores: np.ndarray
    num_modes: np.ndarray
    metadata: dict | None = None
    scenario_offsets: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        err = PredictionError
        where = self.source
        traj = self.trajectories
        if traj.dtype != np.float32 or traj.ndim != 5 or traj.shape[3:] != (NUM_POINTS, 2):
            raise err(f"{where}: trajectories must be float32 (U, K, N, {NUM_POINTS}, 2), got {traj.dtype} "
                      f"{traj.shape}")
        u, k, n = traj.shape[:3]
        if self.kind not in ("marginal", "joint") or n != (1 if self.kind == "marginal" else 2):
            raise err(f"{where}: kind {self.kind!r} with {n} agents per unit")
        if self.scores.shape != (u, k) or self.track_id.shape != (u, n) or self.num_modes.shape != (u,):
            raise err(f"{where}: inconsistent shapes scores {self.scores.shape}, track_id {self.track_id.shape}")
        if self.unit_scenario.shape != (u,):
            raise err(f"{where}: unit_scenario must have shape ({u},)")
        if u and (np.diff(self.unit_scenario) < 0).any():
            raise err(f"{where}: units must be sorted by scenario")
        if list(self.scenario_ids) != sorted(set(self.scenario_ids)):
            raise err(f"{where}: scenario_ids must be sorted and unique")
        s = len(self.scenario_ids)
        if u and (self.unit_scenario.min() < 0 or self.unit_scenario.max() >= s):
            raise err(f"{where}: unit_scenario out of range")
        offsets = np.searchsorted(self.unit_scenario, np.arange(s + 1), side="left").astype(np.int64)
        object.__setattr__(self, "scenario_offsets", offsets)
        if u == 0:
            raise err(f"{where}: no predictions")

    @property
    def num_units(self) -> int:
        return int(self.track_id.shape[0])

    @property
    def num_scenarios(self) -> int:
        return len(self.scenario_ids)

    @property
    def num_agents(self) -> int:
        return int(self.track_id.shape[1])

    def units_of(self, scenario_index: int) -> slice:
        """The units of one scenario (contiguous)."""
        return slice(int(self.scenario_offsets[scenario_index]), int(self.scenario_offsets[scenario_index + 1]))


# ------------------------------------------------------------------------------------------------
# Grouping rows (one per mode) into units
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class UnitPlan:
    """Where every mode row goes: units sorted by (scenario id, track id), modes by their order key.

    dest_unit, dest_slot: (R,) the unit and the mode slot of each input row.
    """

    scenario_ids: tuple[str, ...]
    unit_scenario: np.ndarray  # (U,)
    track_id: np.ndarray  # (U,)
    num_modes: np.ndarray  # (U,)
    dest_unit: np.ndarray  # (R,)
    dest_slot: np.ndarray  # (R,)

    @property
    def shape(self) -> tuple[int, int]:
        """(U, K)."""
        return int(self.num_modes.size), int(self.num_modes.max()) if self.num_modes.size else 0

    def build(self, source: str, scores: np.ndarray, trajectories: np.ndarray,
              metadata: dict | None = None) -> PredictionSet:
        return PredictionSet(
            source=source,
            kind="marginal",
            scenario_ids=self.scenario_ids,
            unit_scenario=self.unit_scenario,
            track_id=self.track_id[:, None].astype(np.int64),
            trajectories=trajectories,
            scores=scores,
            num_modes=self.num_modes.astype(np.int64),
            metadata=metadata,
        )


def plan_units(
    source: str,
    names: Sequence[str],
    scenario_code: np.ndarray,
    track_id: np.ndarray,
    mode_key: np.ndarray,
    *,
    row_label: np.ndarray | None = None,
    has_mode_column: bool = False,
) -> UnitPlan:
    """Group marginal mode rows into units (raises on duplicate (scenario, track, mode) rows).

    names: the distinct scenario ids (any order); scenario_code: (R,) index into names; track_id: (R,);
    mode_key: (R,) int64, the order of modes within an agent (the `mode` column, or the row number).
    row_label: (R,) numbers used in messages (default: 0..R-1).
    """
    rows = row_label if row_label is not None else np.arange(len(track_id))
    order_names = np.argsort(np.array(names, dtype=object), kind="stable")
    rank = np.empty(len(names), dtype=np.int64)
    rank[order_names] = np.arange(len(names))
    sid = rank[scenario_code]
    order = np.lexsort((mode_key, track_id, sid))
    sid, tid, key = sid[order], track_id[order], mode_key[order]
    same_agent = (sid[1:] == sid[:-1]) & (tid[1:] == tid[:-1])
    if has_mode_column:
        dup = np.flatnonzero(same_agent & (key[1:] == key[:-1]))
        if dup.size:
            sorted_names = [names[i] for i in order_names]
            examples = [
                f"rows {rows[order[i]]} and {rows[order[i + 1]]} (scenario {sorted_names[sid[i]]!r}, "
                f"track {tid[i]}, mode {key[i]})"
                for i in dup[:MAX_LISTED]
            ]
            raise PredictionError(
                f"{source}: duplicate rows for the same (scenario, track, mode): {listed(examples, dup.size)}"
            )
    del key
    start = np.flatnonzero(np.r_[True, ~same_agent])
    counts = np.diff(np.r_[start, len(sid)])
    unit_of_sorted = np.repeat(np.arange(len(start)), counts)
    # Destinations of the input rows, so the points are scattered without a sorted copy of them.
    dest_unit = np.empty(len(sid), np.int64)
    dest_unit[order] = unit_of_sorted
    dest_slot = np.empty(len(sid), np.int64)
    dest_slot[order] = np.arange(len(sid)) - start[unit_of_sorted]
    return UnitPlan(
        scenario_ids=tuple(names[i] for i in order_names),
        unit_scenario=sid[start],
        track_id=tid[start],
        num_modes=counts,
        dest_unit=dest_unit,
        dest_slot=dest_slot,
    )


def group_modes(
    source: str,
    names: Sequence[str],
    scenario_code: np.ndarray,
    track_id: np.ndarray,
    mode_key: np.ndarray,
    scores: np.ndarray,
    xy: np.ndarray,
    *,
    row_label: np.ndarray | None = None,
    has_mode_column: bool = False,
    metadata: dict | None = None,
) -> PredictionSet:
    """Marginal rows (one per mode) → a `PredictionSet` (see `plan_units`); scores: (R,) float32,
    xy: (R, 16, 2) float32."""
    plan = plan_units(source, names, scenario_code, track_id, mode_key, row_label=row_label,
                      has_mode_column=has_mode_column)
    u, k = plan.shape
    trajectories = np.zeros((u, k, 1, NUM_POINTS, 2), np.float32)
    trajectories[plan.dest_unit, plan.dest_slot, 0] = xy
    unit_scores = np.zeros((u, k), np.float32)
    unit_scores[plan.dest_unit, plan.dest_slot] = scores
    return plan.build(source, unit_scores, trajectories, metadata)


# ------------------------------------------------------------------------------------------------
# Parquet
# ------------------------------------------------------------------------------------------------
def _parquet_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = sorted(p for p in path.glob("*.parquet") if p.is_file() and not p.name.startswith("."))
        if not files:
            raise PredictionError(f"{path}: folder holds no *.parquet files")
        return files
    return [path]


def _check_schema(path: Path, schema) -> bool:  # noqa: ANN001 - pyarrow.Schema
    import pyarrow as pa

    missing = [c for c in REQUIRED_COLUMNS if c not in schema.names]
    if missing:
        raise PredictionError(
            f"{path}: missing column(s) {', '.join(missing)}; predictions need "
            f"{', '.join(REQUIRED_COLUMNS)} and optionally mode"
        )

    def kind(name: str):  # noqa: ANN202 - a pyarrow.DataType
        return schema.field(name).type

    def is_string(t) -> bool:  # noqa: ANN001
        if pa.types.is_dictionary(t):
            t = t.value_type
        return pa.types.is_string(t) or pa.types.is_large_string(t)

    def is_number(t) -> bool:  # noqa: ANN001
        return pa.types.is_floating(t) or pa.types.is_integer(t)

    checks = {
        "scenario_id": (is_string, "a string"),
        "track_id": (pa.types.is_integer, "an integer (int64)"),
        "score": (is_number, "a number (float32)"),
        "x": (lambda t: (pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t))
              and is_number(t.value_type), "a list of floats (list<float32>)"),
    }
    checks["y"] = checks["x"]
    for name, (ok, want) in checks.items():
        if not ok(kind(name)):
            raise PredictionError(f"{path}: column {name} is {kind(name)}, expected {want}")
    has_mode = "mode" in schema.names
    if has_mode and not pa.types.is_integer(kind("mode")):
        raise PredictionError(f"{path}: column mode is {kind('mode')}, expected an integer")
    return has_mode


def _null_rows(path: Path, name: str, col, base: int) -> None:  # noqa: ANN001 - pyarrow.Array
    if col.null_count:
        bad = np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False)) + base
        raise PredictionError(f"{path}: column {name} is null in {_rows(bad)}")


def _points(path: Path, name: str, col, base: int) -> tuple[np.ndarray, np.ndarray]:  # noqa: ANN001
    """A list column → (lengths (n,), flat float32 values)."""
    import pyarrow.compute as pc

    _null_rows(path, name, col, base)
    lengths = pc.list_value_length(col).to_numpy(zero_copy_only=False).astype(np.int64)
    flat = pc.list_flatten(col)
    if flat.null_count:
        owner = np.repeat(np.arange(len(lengths)), lengths)
        bad = np.unique(owner[flat.is_null().to_numpy(zero_copy_only=False)]) + base
        raise PredictionError(f"{path}: column {name} holds null values in {_rows(bad)}")
    return lengths, flat.to_numpy(zero_copy_only=False).astype(np.float32, copy=False)


def _batch_xy(path: Path, batch, base: int) -> np.ndarray:  # noqa: ANN001 - pyarrow.RecordBatch
    """x, y list columns → (n, 16, 2) float32 (80-point trajectories subsampled [4::5])."""
    lx, fx = _points(path, "x", batch.column("x"), base)
    ly, fy = _points(path, "y", batch.column("y"), base)
    differ = np.flatnonzero(lx != ly)
    if differ.size:
        i = differ[0]
        raise PredictionError(
            f"{path}: x and y have different lengths in {_rows(differ + base)} (row {i + base}: {lx[i]} vs {ly[i]})"
        )
    bad = np.flatnonzero((lx != NUM_POINTS) & (lx != NUM_POINTS_10HZ))
    if bad.size:
        raise PredictionError(
            f"{path}: wrong trajectory length {lx[bad[0]]} in {_rows(bad + base)}; expected {NUM_POINTS} points "
            f"(2 Hz, track steps 15, 20, …, 90) or {NUM_POINTS_10HZ} (10 Hz, track steps 11, …, 90)"
        )
    starts = np.r_[0, np.cumsum(lx)[:-1]]
    pick = np.where((lx == NUM_POINTS_10HZ)[:, None], SUBSAMPLE_10HZ[None, :], np.arange(NUM_POINTS)[None, :])
    index = starts[:, None] + pick  # (n, 16)
    xy = np.stack([fx[index], fy[index]], axis=-1)
    # Only the kept points are scored, but a NaN anywhere means a broken prediction: report it.
    fin_x, fin_y = np.isfinite(fx), np.isfinite(fy)
    if not (fin_x.all() and fin_y.all()):
        owner = np.repeat(np.arange(len(lx)), lx)
        bad = np.unique(np.r_[owner[~fin_x], owner[~fin_y]]) + base
        raise PredictionError(f"{path}: x/y contain NaN or inf in {_rows(bad)}")
    return xy


def read_predictions_parquet(path: str | os.PathLike[str]) -> PredictionSet:
    """Read marginal predictions from a Parquet file (or a folder of them), one row per mode.

    Streams the file by record batches, so an 80-point file never sits in memory at 10 Hz.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    files = _parquet_files(path)
    opened = []
    for file in files:
        try:
            opened.append(pq.ParquetFile(file))
        except (pa.ArrowInvalid, OSError) as exc:
            raise PredictionError(f"{file}: not a readable Parquet file ({exc})") from exc
    # Two passes: the scalar columns first (grouping the rows into units and modes), then the points,
    # scattered straight into the (U, K, 1, 16, 2) array: the points are never held twice.
    total = sum(pf.metadata.num_rows for pf in opened)
    code = np.empty(total, np.int64)
    track = np.empty(total, np.int64)
    score = np.empty(total, np.float32)
    mode = np.empty(total, np.int64)
    names: list[str] = []
    code_of: dict[str, int] = {}
    has_mode = None
    for file, pf in zip(files, opened, strict=True):
        file_has_mode = _check_schema(file, pf.schema_arrow)
        if has_mode is not None and file_has_mode != has_mode:
            raise PredictionError(f"{file}: some files of {path} have a mode column and some do not")
        has_mode = file_has_mode
    scalar_columns = ["scenario_id", "track_id", "score", *(["mode"] if has_mode else [])]

    def batches(columns: list[str]):  # noqa: ANN202 - (file, first row in file, slice of all rows, batch)
        base = 0
        for file, pf in zip(files, opened, strict=True):
            file_base = 0
            try:
                for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=columns):
                    yield file, file_base, slice(base + file_base, base + file_base + batch.num_rows), batch
                    file_base += batch.num_rows
            except (pa.ArrowInvalid, OSError) as exc:
                raise PredictionError(f"{file}: cannot read ({exc})") from exc
            if file_base != pf.metadata.num_rows:
                raise PredictionError(f"{file}: read {file_base} rows, its metadata says {pf.metadata.num_rows}")
            base += file_base

    for file, file_base, out, batch in batches(scalar_columns):
        for name in scalar_columns:
            _null_rows(file, name, batch.column(name), file_base)
        sid_col = batch.column("scenario_id")
        if not pa.types.is_dictionary(sid_col.type):
            sid_col = sid_col.dictionary_encode()
        local_names = [str(s) for s in sid_col.dictionary.to_pylist()]
        indices = sid_col.indices.to_numpy(zero_copy_only=False).astype(np.int64)
        empty = [i for i, s in enumerate(local_names) if not s]
        if empty:
            bad = np.flatnonzero(np.isin(indices, empty)) + file_base
            raise PredictionError(f"{file}: empty scenario_id in {_rows(bad)}")
        for s in local_names:
            if s not in code_of:
                code_of[s] = len(names)
                names.append(s)
        remap = np.array([code_of[s] for s in local_names], dtype=np.int64)
        code[out] = remap[indices]
        track[out] = batch.column("track_id").to_numpy(zero_copy_only=False)
        sc = batch.column("score").to_numpy(zero_copy_only=False).astype(np.float32)
        bad = np.flatnonzero(~np.isfinite(sc))
        if bad.size:
            raise PredictionError(f"{file}: score is NaN or inf in {_rows(bad + file_base)}")
        bad = np.flatnonzero(sc < 0)
        if bad.size:
            raise PredictionError(
                f"{file}: negative score ({sc[bad[0]]}) in {_rows(bad + file_base)}; scores must be "
                f">= 0 (they rank the modes and are normalised for the overlap rate)"
            )
        score[out] = sc
        mode[out] = batch.column("mode").to_numpy(zero_copy_only=False) if has_mode else np.arange(out.start,
                                                                                                   out.stop)
    if total == 0:
        raise PredictionError(f"{path}: no prediction rows")
    # Row numbers in messages: positions in the file (in the files' concatenation, for a folder).
    plan = plan_units(str(path), names, code, track, mode, has_mode_column=bool(has_mode))
    del code, track, mode
    u, k = plan.shape
    unit_scores = np.zeros((u, k), np.float32)
    unit_scores[plan.dest_unit, plan.dest_slot] = score
    trajectories = np.zeros((u, k, 1, NUM_POINTS, 2), np.float32)
    for file, file_base, out, batch in batches(["x", "y"]):
        trajectories[plan.dest_unit[out], plan.dest_slot[out], 0] = _batch_xy(file, batch, file_base)
    return plan.build(str(path), unit_scores, trajectories)


def read_predictions(path: str | os.PathLike[str]) -> PredictionSet:
    """Predictions from a Parquet file or folder, a ``.tar.gz`` of submissions, or a serialized submission.

    The format is told by the file's first bytes (Parquet ``PAR1``, gzip, tar), not by its name.
    """
    path = Path(path)
    if path.is_dir():
        return read_predictions_parquet(path)
    if not path.is_file():
        raise PredictionError(f"{path}: no such predictions file")
    found = sniff(path)
    if found.kind == "parquet":
        return read_predictions_parquet(path)
    if found.kind not in ("gzip", "tar", "binary") or path.suffix == ".parquet":  # binary: a serialized message
        raise PredictionError(f"{path}: {found.what}; kemp-score reads a Parquet file or folder, a .tar.gz "
                              f"submission archive or a serialized MotionChallengeSubmission (docs/scoring.md)")
    from kemp_metrics.submission import read_submission

    return read_submission(path)


# ------------------------------------------------------------------------------------------------
# Matching to the ground truth (spec §9.3)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ScenarioMatch:
    """The predicted units of one scenario matched to its ScenarioTracks.

    scenario_index: into PredictionSet.scenario_ids. units: the scenario's units (a slice).
    track_index: (n_units, N) int64 rows of each agent in ``tracks``.
    missing: Track.ids in tracks_to_predict that no unit predicts (marginal), or the scenario's
        tracks_to_predict when its joint prediction is missing.
    """

    scenario_index: int
    tracks: object  # kemp_data.shards.tracks.ScenarioTracks
    units: slice
    track_index: np.ndarray
    missing: tuple[int, ...]


def match_scenario(preds: PredictionSet, scenario_index: int, tracks) -> tuple[ScenarioMatch, list[int]]:  # noqa: ANN001
    """Match one scenario's units to its tracks. Returns the match and the predicted ids that are not in
    tracks_to_predict (the caller reports them: an error whatever ``allow_missing`` says)."""
    units = preds.units_of(scenario_index)
    ids = preds.track_id[units]  # (n, N)
    ttp_ids = tracks.track_id[tracks.tracks_to_predict].astype(np.int64)
    order = np.argsort(tracks.track_id, kind="stable")
    sorted_ids = tracks.track_id[order]
    pos = np.clip(np.searchsorted(sorted_ids, ids), 0, max(len(sorted_ids) - 1, 0))
    found = (sorted_ids[pos] == ids) if len(sorted_ids) else np.zeros(ids.shape, bool)
    in_ttp = np.isin(ids, ttp_ids) & found
    unknown = sorted(set(ids[~in_ttp].tolist()))
    track_index = order[pos] if len(sorted_ids) else np.zeros(ids.shape, np.int64)
    # §9.3: the predicted ids must equal the ids in tracks_to_predict (a joint unit holds all of them).
    missing = tuple(sorted(set(ttp_ids.tolist()) - set(ids.ravel().tolist())))
    return ScenarioMatch(scenario_index, tracks, units, track_index.astype(np.int64), missing), unknown


def _finite_states(tracks) -> np.ndarray:  # noqa: ANN001
    """(A, T, 7) states (as stored: float64 or float32) with non-finite values at invalid steps replaced by 0.

    Invalid steps are never scored except as box sizes for overlap, where a NaN size (no intersection in the
    official code) and a zero size (no intersection here) agree.
    """
    # The official op takes its ground truth as a float32 tensor; the tables keep float64 (Argoverse scores in
    # float64, as av2 does), so WOMD rounds here, to the op's own precision.
    states = tracks.states.astype(np.float32)
    if np.isfinite(states).all():
        return states
    bad = ~np.isfinite(states)
    if (bad & tracks.valid[:, :, None]).any():
        raise GroundTruthError(f"scenario {tracks.scenario_id}: non-finite state at a valid step")
    return np.where(bad, np.float32(0), states)


def to_metric_inputs(preds: PredictionSet, matches: Sequence[ScenarioMatch], num_track_steps: int = 91):
    """Pool matched scenarios into the metrics' `GroundTruth` and `Predictions`.

    Returns (gt, predictions, unit_index): unit_index (U',) are the PredictionSet units, in the pooled order.
    Every track of every scenario is kept (the overlap rate checks all objects valid at the current step).
    """
    from kemp_metrics.womd import GroundTruth, Predictions

    if not matches:
        raise PredictionError("to_metric_inputs needs at least one matched scenario")
    for m in matches:
        t = m.tracks.states.shape[1]
        if t != num_track_steps:
            raise GroundTruthError(
                f"scenario {m.tracks.scenario_id}: tracks have {t} steps, scoring needs {num_track_steps} "
                f"(the test split has no future to score against)"
            )
    counts = np.array([len(m.tracks.track_id) for m in matches], dtype=np.int64)
    offsets = np.r_[0, np.cumsum(counts)].astype(np.int64)
    gt = GroundTruth(
        states=np.concatenate([_finite_states(m.tracks) for m in matches]),
        valid=np.concatenate([m.tracks.valid for m in matches]),
        object_id=np.concatenate([m.tracks.track_id for m in matches]).astype(np.int64),
        object_type=np.concatenate([m.tracks.object_type for m in matches]).astype(np.int64),
        scenario_offsets=offsets,
        scenario_id=tuple(m.tracks.scenario_id for m in matches),
    )
    unit_index = np.concatenate([np.arange(m.units.start, m.units.stop) for m in matches]).astype(np.int64)
    track_index = np.concatenate([m.track_index + off for m, off in zip(matches, offsets[:-1], strict=True)])
    predictions = Predictions(
        trajectories=preds.trajectories[unit_index],
        scores=preds.scores[unit_index],
        track_index=track_index,
        num_modes=preds.num_modes[unit_index],
    )
    return gt, predictions, unit_index
