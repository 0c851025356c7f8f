"""Reading and validating predictions, and matching them to the ground truth (WOMD spec §2, §9, §11).

Two input forms give the same `PredictionSet`:

- **Parquet**, one row per mode: ``scenario_id`` (string), ``track_id`` (int64), ``score`` (float32),
  ``x``, ``y`` (list<float32>, world frame) and an optional integer ``mode``. A trajectory has either
  16 points at 2 Hz (track steps 15, 20, …, 90) or 80 points at 10 Hz (track steps 11, …, 90), told
  apart by its length; an 80-point one keeps indices 4, 9, …, 79 (the official tutorial's ``[4::5]``).
  Modes of an agent are ordered by ``mode`` when the column exists, else by their order in the file.
  That order matters: minADE, minFDE and miss rate use the first K = 6 in list order (spec §2).
- The leaderboard's own format: serialized ``MotionChallengeSubmission`` files, or a ``.tar.gz`` of them
  (`kemp_metrics.io.womd.submission`), marginal or joint.

Every problem is a `PredictionError` with one line naming the file and a few offending rows or ids.
Row numbers are 0-based positions in the file (in file order across its row groups).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from kemp_data.io.arrow import to_numpy
from kemp_data.io.fs import folder_files
from kemp_data.io.parquet import open_parquet
from kemp_data.io.sniff import sniff
from kemp_metrics.errors import PredictionError, listed_rows
from kemp_metrics.io.womd.submission import read_submission
from kemp_metrics.io.womd.units import NUM_POINTS, NUM_POINTS_10HZ, SUBSAMPLE_10HZ, PredictionSet, plan_units

__all__ = ["PredictionSet", "read_predictions", "read_predictions_parquet"]

REQUIRED_COLUMNS = ("scenario_id", "track_id", "score", "x", "y")
BATCH_ROWS = 65_536


# ------------------------------------------------------------------------------------------------
# Parquet
# ------------------------------------------------------------------------------------------------
def _parquet_files(path: Path) -> list[Path]:
    if path.is_dir():
        files = folder_files(path, ["*.parquet"])
        if not files:
            raise PredictionError(f"{path}: folder holds no *.parquet files")
        return files
    return [path]


def _check_schema(path: Path, schema) -> bool:
    missing = [c for c in REQUIRED_COLUMNS if c not in schema.names]
    if missing:
        raise PredictionError(
            f"{path}: missing column(s) {', '.join(missing)}; predictions need "
            f"{', '.join(REQUIRED_COLUMNS)} and optionally mode"
        )

    def kind(name: str):
        return schema.field(name).type

    def is_string(t) -> bool:
        if pa.types.is_dictionary(t):
            t = t.value_type
        return pa.types.is_string(t) or pa.types.is_large_string(t)

    def is_number(t) -> bool:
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


def _null_rows(path: Path, name: str, col, base: int) -> None:
    if col.null_count:
        bad = np.flatnonzero(to_numpy(col.is_null())) + base
        raise PredictionError(f"{path}: column {name} is null in {listed_rows(bad.tolist())}")


def _points(path: Path, name: str, col, base: int) -> tuple[np.ndarray, np.ndarray]:
    """A list column → (lengths (n,), flat float32 values)."""
    _null_rows(path, name, col, base)
    lengths = to_numpy(pc.list_value_length(col)).astype(np.int64)
    flat = pc.list_flatten(col)
    if flat.null_count:
        owner = np.repeat(np.arange(len(lengths)), lengths)
        bad = np.unique(owner[to_numpy(flat.is_null())]) + base
        raise PredictionError(f"{path}: column {name} holds null values in {listed_rows(bad.tolist())}")
    return lengths, to_numpy(flat).astype(np.float32, copy=False)


def _batch_xy(path: Path, batch, base: int) -> np.ndarray:
    """x, y list columns → (n, 16, 2) float32 (80-point trajectories subsampled [4::5])."""
    lx, fx = _points(path, "x", batch.column("x"), base)
    ly, fy = _points(path, "y", batch.column("y"), base)
    differ = np.flatnonzero(lx != ly)
    if differ.size:
        i = differ[0]
        raise PredictionError(
            f"{path}: x and y have different lengths in {listed_rows((differ + base).tolist())} "
            f"(row {i + base}: {lx[i]} vs {ly[i]})"
        )
    bad = np.flatnonzero((lx != NUM_POINTS) & (lx != NUM_POINTS_10HZ))
    if bad.size:
        raise PredictionError(
            f"{path}: wrong trajectory length {lx[bad[0]]} in {listed_rows((bad + base).tolist())}; "
            f"expected {NUM_POINTS} points (2 Hz, track steps 15, 20, …, 90) or {NUM_POINTS_10HZ} "
            f"(10 Hz, track steps 11, …, 90)"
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
        raise PredictionError(f"{path}: x/y contain NaN or inf in {listed_rows(bad.tolist())}")
    return xy


def read_predictions_parquet(path: str | os.PathLike[str]) -> PredictionSet:
    """Read marginal predictions from a Parquet file (or a folder of them), one row per mode.

    Streams the file by record batches, so an 80-point file never sits in memory at 10 Hz.
    """
    path = Path(path)
    files = _parquet_files(path)
    opened = []
    for file in files:
        try:
            opened.append(open_parquet(file))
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

    def batches(columns: list[str]):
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

    known: tuple[pa.Array, np.ndarray, list[int]] | None = None  # a dictionary, its codes, its empty names
    for file, file_base, out, batch in batches(scalar_columns):
        for name in scalar_columns:
            _null_rows(file, name, batch.column(name), file_base)
        sid_col = batch.column("scenario_id")
        if not pa.types.is_dictionary(sid_col.type):
            sid_col = sid_col.dictionary_encode()
        # The batches of a row group (often of a whole file) share one dictionary of every scenario id: its
        # names are looked at once, not once per batch (with 44,100 scenarios that was half of the read).
        if known is None or not sid_col.dictionary.equals(known[0]):
            local_names = [str(s) for s in sid_col.dictionary.to_pylist()]
            for s in local_names:
                if s not in code_of:
                    code_of[s] = len(names)
                    names.append(s)
            known = (sid_col.dictionary, np.array([code_of[s] for s in local_names], dtype=np.int64),
                     [i for i, s in enumerate(local_names) if not s])
        _, remap, empty = known
        indices = to_numpy(sid_col.indices).astype(np.int64)
        if empty:
            bad = np.flatnonzero(np.isin(indices, empty)) + file_base
            raise PredictionError(f"{file}: empty scenario_id in {listed_rows(bad)}")
        code[out] = remap[indices]
        track[out] = to_numpy(batch.column("track_id"))
        sc = to_numpy(batch.column("score")).astype(np.float32)
        bad = np.flatnonzero(~np.isfinite(sc))
        if bad.size:
            raise PredictionError(f"{file}: score is NaN or inf in {listed_rows(bad + file_base)}")
        bad = np.flatnonzero(sc < 0)
        if bad.size:
            raise PredictionError(
                f"{file}: negative score ({sc[bad[0]]}) in {listed_rows(bad + file_base)}; scores must be "
                f">= 0 (they rank the modes and are normalised for the overlap rate)"
            )
        score[out] = sc
        mode[out] = to_numpy(batch.column("mode")) if has_mode else np.arange(out.start,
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
    # Arrow's allocator (mimalloc) keeps what the batches freed, which nothing in scoring reuses: give it back
    # (docs/benchmarks.md, "Memory of the main process").
    pa.default_memory_pool().release_unused()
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
    return read_submission(path)
