"""Argoverse predictions on disk: read, validate, write (Argoverse spec §2.5, §4.4).

Formats:

- **the project's Parquet**, one row per mode: ``scenario_id`` (string: the AV1 sequence id = CSV stem, or
  the AV2 scenario id), ``track_id`` (string: the dataset's own track id, the AV1 TRACK_ID UUID or the AV2
  ``track_id``), ``x``, ``y`` (lists of 30 (AV1) or 60 (AV2) floats, world = city frame), optional ``score``
  (the mode's probability; without it there are no p-/brier- metrics and the first K modes are used) and
  optional integer ``mode`` (the order of an agent's modes; else their order in the file).
- **the AV2 ChallengeSubmission parquet** (`read_challenge_submission`, `write_challenge_submission`):
  ``scenario_id``, ``track_id``, ``probability``, ``predicted_trajectory_x``, ``predicted_trajectory_y``
  (60 floats each). A track's modes are ordered by descending probability, as av2's ``from_parquet`` does
  (ties: file order here; av2's pandas quicksort may shuffle them, spec §4.4).
- **the AV1 competition h5** (`write_av1_h5`, needs h5py): one dataset ``argoverse_forecasting``, rows
  ``[seq_id, x, y(, prob)]``, trajectory-major (spec §2.5).

Validation (one `PredictionError` line naming the file and a few rows or agents): nulls, empty ids, a wrong
type, NaN/inf points, a wrong number of points, x/y of different lengths, duplicate (scenario, track, mode)
rows or identical duplicate modes, negative or NaN probabilities, an agent whose probabilities are all 0
(the official renormalisation divides by 0). AV2 probabilities follow av2: each in [0, 1] (compute_brier_*)
and summing to 1 per agent (``np.isclose``, ChallengeSubmission); the tracks of one AV2 scenario must agree
on their world probabilities when more than one track is predicted. AV1 probabilities need not sum to 1:
the official code renormalises the kept top-K.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from kemp_data.io.atomic import atomic_path
from kemp_data.io.parquet import open_parquet
from kemp_data.io.sniff import sniff
from kemp_metrics.argoverse.config import AV1_FUTURE_STEPS, AV2_FUTURE_STEPS, Dataset
from kemp_metrics.argoverse.metrics import Forecasts
from kemp_metrics.errors import MAX_LISTED, PredictionError, listed_rows
from kemp_metrics.errors import listed as _listed

__all__ = [
    "ArgoversePredictions",
    "CHALLENGE_COLUMNS",
    "PARQUET_COLUMNS",
    "predictions_from_arrays",
    "read_argoverse_parquet",
    "read_argoverse_predictions",
    "read_challenge_submission",
    "write_argoverse_parquet",
    "write_av1_h5",
    "write_challenge_submission",
]

PARQUET_COLUMNS = ("scenario_id", "track_id", "x", "y")  # + optional score, mode
CHALLENGE_COLUMNS = ("scenario_id", "track_id", "probability", "predicted_trajectory_x", "predicted_trajectory_y")
H5_DATASET = "argoverse_forecasting"


def _num_points(dataset: str) -> int:
    if dataset == "av1":
        return AV1_FUTURE_STEPS
    if dataset == "av2":
        return AV2_FUTURE_STEPS
    raise PredictionError(f"dataset must be 'av1' or 'av2', not {dataset!r}")


@dataclass(frozen=True, eq=False)
class ArgoversePredictions:
    """Validated predictions, one row per (scenario, track), sorted by scenario id then track id.

    source: the file (for messages). dataset: "av1" or "av2".
    scenario_ids: (S,) sorted; agent_scenario: (U,) int64 index into them, non-decreasing.
    track_ids: (U,) the dataset's own track ids (strings).
    trajectories: (U, M, T, 2) float64, world frame (T = 30 for AV1, 60 for AV2); slots past num_modes are 0.
    probabilities: (U, M) float64 or None (a file without scores); padding 0.
    num_modes: (U,) int64, modes in their order (``mode`` column, file order, or descending probability for a
        ChallengeSubmission).
    """

    source: str
    dataset: Dataset
    scenario_ids: tuple[str, ...]
    agent_scenario: np.ndarray
    track_ids: tuple[str, ...]
    trajectories: np.ndarray
    probabilities: np.ndarray | None
    num_modes: np.ndarray
    scenario_offsets: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        where = self.source
        u = len(self.track_ids)
        if u == 0:
            raise PredictionError(f"{where}: no predictions")
        t = _num_points(self.dataset)
        if self.trajectories.shape[0] != u or self.trajectories.shape[2:] != (t, 2):
            raise PredictionError(f"{where}: trajectories must have shape ({u}, M, {t}, 2), got "
                                  f"{self.trajectories.shape}")
        if list(self.scenario_ids) != sorted(set(self.scenario_ids)):
            raise PredictionError(f"{where}: scenario_ids must be sorted and unique")
        if self.agent_scenario.shape != (u,) or (np.diff(self.agent_scenario) < 0).any():
            raise PredictionError(f"{where}: agent_scenario must be ({u},) and sorted")
        offsets = np.searchsorted(self.agent_scenario, np.arange(len(self.scenario_ids) + 1)).astype(np.int64)
        object.__setattr__(self, "scenario_offsets", offsets)
        try:
            self.forecasts()  # shapes, NaN, negative or all-zero probabilities
        except PredictionError as exc:
            raise PredictionError(f"{where}: {self._name_agents(str(exc))}") from None

    def _name_agents(self, message: str) -> str:
        # "... of agent 12 ..." → name the scenario and track.

        m = re.search(r"agent (\d+)", message)
        if not m:
            return message
        i = int(m.group(1))
        return message.replace(m.group(0), f"scenario {self.scenario_ids[self.agent_scenario[i]]!r} track "
                                           f"{self.track_ids[i]!r}", 1)

    @property
    def num_agents(self) -> int:
        return len(self.track_ids)

    @property
    def has_probabilities(self) -> bool:
        return self.probabilities is not None

    def agents_of(self, scenario_index: int) -> slice:
        return slice(int(self.scenario_offsets[scenario_index]), int(self.scenario_offsets[scenario_index + 1]))

    def forecasts(self, rows: np.ndarray | None = None) -> Forecasts:
        """The metrics' input for all agents, or for the given rows in that order."""
        sel = slice(None) if rows is None else rows
        return Forecasts(self.trajectories[sel], None if self.probabilities is None else self.probabilities[sel],
                         self.num_modes[sel])


# ------------------------------------------------------------------------------------------------
# Grouping rows (one per mode) into agents
# ------------------------------------------------------------------------------------------------
def _group(source: str, dataset: Dataset, scenario: np.ndarray, track: np.ndarray, mode_key: np.ndarray,
           probs: np.ndarray | None, xy: np.ndarray, rows: np.ndarray, has_mode: bool) -> ArgoversePredictions:
    """Rows → agents. scenario, track: (R,) str (object) arrays; mode_key (R,) int64 (order of the modes);
    probs (R,) float64 or None; xy (R, T, 2) float64; rows: (R,) numbers for messages."""
    names, sid = np.unique(scenario, return_inverse=True)
    tnames, tid = np.unique(track, return_inverse=True)
    order = np.lexsort((mode_key, tid, sid))
    sid, tid, key = sid[order], tid[order], mode_key[order]
    same = (sid[1:] == sid[:-1]) & (tid[1:] == tid[:-1])
    if has_mode:
        dup = np.flatnonzero(same & (key[1:] == key[:-1]))
        if dup.size:
            ex = [f"rows {rows[order[i]]} and {rows[order[i + 1]]} (scenario {names[sid[i]]!r}, track "
                  f"{tnames[tid[i]]!r}, mode {key[i]})" for i in dup[:MAX_LISTED]]
            raise PredictionError(f"{source}: duplicate rows for the same (scenario, track, mode): "
                                  f"{_listed(ex, dup.size)}")
    start = np.flatnonzero(np.r_[True, ~same])
    counts = np.diff(np.r_[start, len(sid)])
    u, m = len(start), int(counts.max())
    agent = np.repeat(np.arange(u), counts)
    slot = np.arange(len(sid)) - start[agent]
    traj = np.zeros((u, m, xy.shape[1], 2))
    traj[agent, slot] = xy[order]
    p = None
    if probs is not None:
        p = np.zeros((u, m))
        p[agent, slot] = probs[order]
    row_of = np.full((u, m), -1, np.int64)
    row_of[agent, slot] = rows[order]
    # Two identical modes of one agent (same trajectory and probability): a duplicated row, not a prediction.
    for i in range(m):
        for j in range(i + 1, m):
            both = counts > j
            eq = both & (traj[:, i] == traj[:, j]).all(axis=(1, 2))
            if p is not None:
                eq &= p[:, i] == p[:, j]
            if eq.any():
                a = np.flatnonzero(eq)
                ex = [f"rows {row_of[x, i]} and {row_of[x, j]} (scenario {names[sid[start[x]]]!r}, track "
                      f"{tnames[tid[start[x]]]!r})" for x in a[:MAX_LISTED]]
                raise PredictionError(f"{source}: duplicate rows (the same trajectory and score twice for one "
                                      f"agent): {_listed(ex, a.size)}")
    preds = ArgoversePredictions(
        source=source, dataset=dataset, scenario_ids=tuple(str(s) for s in names), agent_scenario=sid[start],
        track_ids=tuple(str(tnames[i]) for i in tid[start]), trajectories=traj, probabilities=p,
        num_modes=counts.astype(np.int64),
    )
    if p is not None and dataset == "av2":
        _check_av2_probabilities(preds, row_of)
    return preds


def _check_av2_probabilities(preds: ArgoversePredictions, row_of: np.ndarray) -> None:
    """av2's rules: each probability in [0, 1] (compute_brier_*), and np.isclose(sum, 1) (ChallengeSubmission)."""
    p, n = preds.probabilities, preds.num_modes
    if p is None:
        raise PredictionError(f"{preds.source}: no probabilities to check")
    used = np.arange(p.shape[1])[None, :] < n[:, None]
    high = (p > 1.0) & used
    if high.any():
        raise PredictionError(f"{preds.source}: probability > 1 in {listed_rows(row_of[high].tolist())}; av2 requires "
                              f"probabilities in [0, 1]")
    sums = np.where(used, p, 0.0).sum(axis=1)
    bad = np.flatnonzero(~np.isclose(1.0, sums))
    if bad.size:
        ex = [f"scenario {preds.scenario_ids[preds.agent_scenario[a]]!r} track {preds.track_ids[a]!r} "
              f"({sums[a]:.6g})" for a in bad[:MAX_LISTED]]
        raise PredictionError(f"{preds.source}: probabilities must sum to 1 per agent (as av2's ChallengeSubmission "
                              f"checks, np.isclose): {_listed(ex, bad.size)}")
    for s in range(len(preds.scenario_ids)):
        rows = preds.agents_of(s)
        if rows.stop - rows.start < 2:
            continue
        k = n[rows]
        if (k != k[0]).any() or not (p[rows, : k[0]] == p[rows.start, : k[0]]).all():
            raise PredictionError(
                f"{preds.source}: scenario {preds.scenario_ids[s]!r}: its tracks have different world "
                f"probabilities (or numbers of worlds); in an AV2 multi-world prediction every track carries "
                f"the probabilities of the scenario's worlds")


# ------------------------------------------------------------------------------------------------
# Parquet readers
# ------------------------------------------------------------------------------------------------
def _table(path: Path, columns: Sequence[str], optional: Sequence[str] = ()):
    if not path.is_file():
        raise PredictionError(f"{path}: no such predictions file")
    try:
        pf = open_parquet(path)
        names = pf.schema_arrow.names
        missing = [c for c in columns if c not in names]
        if missing:
            raise PredictionError(f"{path}: missing column(s) {', '.join(missing)}; expected "
                                  f"{', '.join(columns)}{' and optionally ' + ', '.join(optional) if optional else ''}")
        return pf.read(columns=[*columns, *(c for c in optional if c in names)])
    except (pa.ArrowException, OSError) as exc:
        raise PredictionError(f"{path}: not a readable Parquet file ({' '.join(str(exc).split())})") from None


def _strings(path: Path, table, name: str) -> np.ndarray:
    col = table.column(name)
    t = col.type.value_type if pa.types.is_dictionary(col.type) else col.type
    if not (pa.types.is_string(t) or pa.types.is_large_string(t)):
        hint = " (the dataset's own track id as a string, e.g. '138951' or the AV1 TRACK_ID)" \
            if name == "track_id" else ""
        raise PredictionError(f"{path}: column {name} is {col.type}, expected a string{hint}")
    if col.null_count:
        bad = np.flatnonzero(col.is_null().to_numpy())
        raise PredictionError(f"{path}: column {name} is null in {listed_rows(bad.tolist())}")
    col = col.cast(pa.string()) if pa.types.is_dictionary(col.type) else col
    empty = np.flatnonzero(pc.equal(col, "").to_numpy(zero_copy_only=False))
    if empty.size:
        raise PredictionError(f"{path}: empty {name} in {listed_rows(empty.tolist())}")
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=object)


def _numbers(path: Path, table, name: str, integer: bool = False) -> np.ndarray:
    col = table.column(name)
    ok = pa.types.is_integer(col.type) if integer else (pa.types.is_integer(col.type) or
                                                        pa.types.is_floating(col.type))
    if not ok:
        want = "an integer" if integer else "a number"
        raise PredictionError(f"{path}: column {name} is {col.type}, expected {want}")
    if col.null_count:
        bad = np.flatnonzero(col.is_null().to_numpy())
        raise PredictionError(f"{path}: column {name} is null in {listed_rows(bad.tolist())}")
    return col.to_numpy().astype(np.int64 if integer else np.float64)


def _points(path: Path, table, xname: str, yname: str, num_points: int, dataset: str) -> np.ndarray:
    """Two list columns → (R, T, 2) float64."""
    out = []
    lengths = []
    for name in (xname, yname):
        col = table.column(name)
        t = col.type
        if not ((pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t))
                and (pa.types.is_floating(t.value_type) or pa.types.is_integer(t.value_type))):
            raise PredictionError(f"{path}: column {name} is {t}, expected a list of floats")
        if col.null_count:
            bad = np.flatnonzero(col.is_null().to_numpy())
            raise PredictionError(f"{path}: column {name} is null in {listed_rows(bad.tolist())}")
        n = pc.list_value_length(col).to_numpy(zero_copy_only=False).astype(np.int64)
        flat = pc.list_flatten(col)
        if flat.null_count:
            owner = np.repeat(np.arange(len(n)), n)
            raise PredictionError(f"{path}: column {name} holds null values in "
                                  f"{listed_rows(owner[flat.is_null().to_numpy(zero_copy_only=False)])}")
        lengths.append(n)
        out.append(flat.to_numpy(zero_copy_only=False).astype(np.float64))
    differ = np.flatnonzero(lengths[0] != lengths[1])
    if differ.size:
        raise PredictionError(f"{path}: {xname} and {yname} have different lengths in {listed_rows(differ.tolist())}")
    bad = np.flatnonzero(lengths[0] != num_points)
    if bad.size:
        raise PredictionError(f"{path}: wrong trajectory length {lengths[0][bad[0]]} in {listed_rows(bad.tolist())}; "
                              f"{dataset} trajectories have {num_points} points (the future steps, world frame)")
    xy = np.stack([out[0].reshape(-1, num_points), out[1].reshape(-1, num_points)], axis=-1)
    bad = np.flatnonzero(~np.isfinite(xy).all(axis=(1, 2)))
    if bad.size:
        raise PredictionError(f"{path}: {xname}/{yname} contain NaN or inf in {listed_rows(bad.tolist())}")
    return xy


def _check_scores(path: Path, name: str, score: np.ndarray) -> None:
    bad = np.flatnonzero(~np.isfinite(score))
    if bad.size:
        raise PredictionError(f"{path}: {name} is NaN or inf in {listed_rows(bad.tolist())}")
    bad = np.flatnonzero(score < 0)
    if bad.size:
        raise PredictionError(f"{path}: negative {name} ({float(score[bad[0]])!r}) in {listed_rows(bad.tolist())}; "
                              f"probabilities must be >= 0")


def read_argoverse_parquet(path: str | os.PathLike[str], dataset: Dataset) -> ArgoversePredictions:
    """The project's Parquet form (module doc): one row per mode."""
    path = Path(path)
    t = _num_points(dataset)
    table = _table(path, PARQUET_COLUMNS, ("score", "mode"))
    if table.num_rows == 0:
        raise PredictionError(f"{path}: no prediction rows")
    names = table.schema.names
    scenario = _strings(path, table, "scenario_id")
    track = _strings(path, table, "track_id")
    xy = _points(path, table, "x", "y", t, dataset)
    rows = np.arange(table.num_rows, dtype=np.int64)
    score = None
    if "score" in names:
        score = _numbers(path, table, "score")
        _check_scores(path, "score", score)
    has_mode = "mode" in names
    key = _numbers(path, table, "mode", integer=True) if has_mode else rows
    return _group(str(path), dataset, scenario, track, key, score, xy, rows, has_mode)


def read_challenge_submission(path: str | os.PathLike[str]) -> ArgoversePredictions:
    """An AV2 ChallengeSubmission parquet (spec §4.4), validated as av2's ChallengeSubmission (plus NaN,
    duplicate and track-agreement checks). Modes are ordered by descending probability, ties in file order."""
    path = Path(path)
    table = _table(path, CHALLENGE_COLUMNS)
    if table.num_rows == 0:
        raise PredictionError(f"{path}: no prediction rows")
    scenario = _strings(path, table, "scenario_id")
    track = _strings(path, table, "track_id")
    prob = _numbers(path, table, "probability")
    _check_scores(path, "probability", prob)
    xy = _points(path, table, "predicted_trajectory_x", "predicted_trajectory_y", AV2_FUTURE_STEPS, "av2")
    rows = np.arange(table.num_rows, dtype=np.int64)
    key = np.empty_like(rows)
    key[np.lexsort((rows, -prob))] = rows  # rank by descending probability, then file order
    return _group(str(path), "av2", scenario, track, key, prob, xy, rows, False)


def read_argoverse_predictions(path: str | os.PathLike[str], dataset: Dataset) -> ArgoversePredictions:
    """Either Parquet form, told apart by its columns (ChallengeSubmission: predicted_trajectory_x)."""
    path = Path(path)
    if not path.is_file():
        raise PredictionError(f"{path}: no such predictions file")
    found = sniff(path)
    if found.kind == "hdf5":
        raise PredictionError(f"{path}: an HDF5 file (the AV1 competition h5); scoring reads the project's Parquet "
                              f"form (kemp_metrics.io.argoverse.predictions)")
    if found.kind != "parquet":
        raise PredictionError(f"{path}: {found.what}, not a Parquet predictions file (docs/scoring.md)")
    try:
        names = open_parquet(path).schema_arrow.names
    except (pa.ArrowException, OSError) as exc:
        raise PredictionError(f"{path}: not a readable Parquet file ({' '.join(str(exc).split())})") from None
    if "predicted_trajectory_x" in names:
        if dataset != "av2":
            raise PredictionError(f"{path}: an AV2 ChallengeSubmission file, but dataset is {dataset!r}")
        return read_challenge_submission(path)
    return read_argoverse_parquet(path, dataset)


# ------------------------------------------------------------------------------------------------
# Writers
# ------------------------------------------------------------------------------------------------
def _atomic_write(path: Path, write) -> Path:
    with atomic_path(path, mkdir=True) as tmp:
        write(tmp)
    return Path(path)


def _mode_rows(preds: ArgoversePredictions) -> tuple[np.ndarray, np.ndarray]:
    """(agent, slot) of every real mode, agent-major."""
    agent = np.repeat(np.arange(preds.num_agents), preds.num_modes)
    start = np.r_[0, np.cumsum(preds.num_modes)[:-1]]
    slot = np.arange(len(agent)) - start[agent]
    return agent, slot


def write_argoverse_parquet(path: str | os.PathLike[str], preds: ArgoversePredictions) -> Path:
    """The project's Parquet form (with ``mode`` and, when present, ``score``); atomic."""
    agent, slot = _mode_rows(preds)
    t = preds.trajectories.shape[2]
    xy = preds.trajectories[agent, slot]
    offsets = pa.array(np.arange(len(agent) + 1, dtype=np.int32) * t)
    cols = {
        "scenario_id": pa.array([preds.scenario_ids[preds.agent_scenario[a]] for a in agent], pa.string()),
        "track_id": pa.array([preds.track_ids[a] for a in agent], pa.string()),
        "mode": pa.array(slot.astype(np.int32)),
        "x": pa.ListArray.from_arrays(offsets, pa.array(xy[..., 0].ravel())),
        "y": pa.ListArray.from_arrays(offsets, pa.array(xy[..., 1].ravel())),
    }
    if preds.probabilities is not None:
        cols["score"] = pa.array(preds.probabilities[agent, slot])
    table = pa.table(cols)
    return _atomic_write(Path(path), lambda tmp: pq.write_table(table, tmp, compression="zstd"))


def write_challenge_submission(path: str | os.PathLike[str], preds: ArgoversePredictions) -> Path:
    """The AV2 ChallengeSubmission parquet (columns as av2's ``to_parquet``: one row per (scenario, track,
    world), the world's probability on each track's row). Needs AV2 predictions with probabilities that pass
    av2's checks (validated when they were built). Atomic."""
    if preds.dataset != "av2":
        raise PredictionError(f"{preds.source}: a ChallengeSubmission holds AV2 predictions, not {preds.dataset}")
    if preds.probabilities is None:
        raise PredictionError(f"{preds.source}: a ChallengeSubmission needs probabilities (no score column)")
    agent, slot = _mode_rows(preds)
    xy = preds.trajectories[agent, slot]
    offsets = pa.array(np.arange(len(agent) + 1, dtype=np.int32) * AV2_FUTURE_STEPS)
    table = pa.table({
        "scenario_id": pa.array([preds.scenario_ids[preds.agent_scenario[a]] for a in agent], pa.string()),
        "track_id": pa.array([preds.track_ids[a] for a in agent], pa.string()),
        "probability": pa.array(preds.probabilities[agent, slot]),
        "predicted_trajectory_x": pa.ListArray.from_arrays(offsets, pa.array(xy[..., 0].ravel())),
        "predicted_trajectory_y": pa.ListArray.from_arrays(offsets, pa.array(xy[..., 1].ravel())),
    })
    return _atomic_write(Path(path), lambda tmp: pq.write_table(table, tmp))


def write_av1_h5(path: str | os.PathLike[str], preds: ArgoversePredictions, *, probabilities: bool = True) -> Path:
    """The AV1 competition h5 (argoverse-api generate_forecasting_h5, spec §2.5): dataset
    ``argoverse_forecasting`` (gzip 9), rows ``[seq_id, x, y]`` or ``[seq_id, x, y, prob]`` with x, y passed
    through float32, trajectory-major, sequences in increasing seq_id. Needs h5py (optional dependency)."""
    try:
        import h5py
    except ImportError:
        raise PredictionError("writing the AV1 h5 needs h5py, an optional dependency: pip install 'kemp[h5]'") \
            from None
    if preds.dataset != "av1":
        raise PredictionError(f"{preds.source}: the AV1 h5 holds AV1 predictions, not {preds.dataset}")
    counts = np.diff(preds.scenario_offsets)
    if (counts != 1).any():
        s = int(np.flatnonzero(counts != 1)[0])
        raise PredictionError(f"{preds.source}: sequence {preds.scenario_ids[s]!r} has {counts[s]} predicted tracks; "
                              f"the AV1 h5 holds one (the AGENT) per sequence")
    try:
        seq_ids = np.array([int(s) for s in preds.scenario_ids], np.int64)
    except ValueError:
        bad = next(s for s in preds.scenario_ids if not s.lstrip("-").isdigit())
        raise PredictionError(f"{preds.source}: scenario_id {bad!r} is not an AV1 sequence id (an integer, the CSV "
                              f"file stem)") from None
    written_p = preds.probabilities if probabilities else None  # None: no prob column
    blocks = []
    for s in np.argsort(seq_ids, kind="stable"):
        a = preds.agents_of(int(s)).start
        n = int(preds.num_modes[a])
        xy = preds.trajectories[a, :n].reshape(-1, 2).astype(np.float32).astype(np.float64)
        cols = [np.full(len(xy), float(seq_ids[s])), xy[:, 0], xy[:, 1]]
        if written_p is not None:
            cols.append(np.repeat(written_p[a, :n], AV1_FUTURE_STEPS))
        blocks.append(np.stack(cols, axis=1))
    data = np.concatenate(blocks)

    def write(tmp: Path) -> None:
        with h5py.File(tmp, "w") as f:
            f.create_dataset(H5_DATASET, data=data, compression="gzip", compression_opts=9)

    return _atomic_write(Path(path), write)


def predictions_from_arrays(dataset: Dataset, scenario_ids: Sequence[str], track_ids: Sequence[str],
                            trajectories: np.ndarray, probabilities: np.ndarray | None = None,
                            num_modes: np.ndarray | None = None, *, source: str = "<arrays>") -> ArgoversePredictions:
    """ArgoversePredictions from per-agent arrays (any order): trajectories (U, M, T, 2), probabilities (U, M),
    num_modes (U,). Validated like a file."""
    traj = np.asarray(trajectories, dtype=np.float64)
    if traj.ndim != 4 or traj.shape[-1] != 2:
        raise PredictionError(f"{source}: trajectories must be (agents, modes, steps, 2), not {traj.shape}")
    u, m = traj.shape[:2]
    if len(scenario_ids) != u or len(track_ids) != u:
        raise PredictionError(f"{source}: {u} agents' trajectories but {len(scenario_ids)} scenario ids and "
                              f"{len(track_ids)} track ids")
    if probabilities is not None and np.shape(probabilities) != (u, m):
        raise PredictionError(f"{source}: probabilities of shape {np.shape(probabilities)} for trajectories of "
                              f"{u} agents x {m} modes (expected ({u}, {m}))")
    n = np.full(u, m, np.int64) if num_modes is None else np.asarray(num_modes, np.int64)
    if n.shape != (u,) or (n < 1).any() or (n > m).any():
        raise PredictionError(f"{source}: num_modes must be {u} counts between 1 and {m}")
    agent = np.repeat(np.arange(u), n)
    start = np.r_[0, np.cumsum(n)[:-1]]
    slot = np.arange(len(agent)) - start[agent]
    sid = np.asarray([str(scenario_ids[a]) for a in agent.tolist()], dtype=np.object_)
    tid = np.asarray([str(track_ids[a]) for a in agent.tolist()], dtype=np.object_)
    probs = None if probabilities is None else np.asarray(probabilities, np.float64)[agent, slot]
    if probs is not None:
        _check_scores(Path(source), "probability", probs)
    return _group(source, dataset, sid, tid, slot.astype(np.int64), probs, traj[agent, slot],
                  np.arange(len(agent), dtype=np.int64), True)

