"""Helpers for the kemp-score tests: synthetic WOMD inputs and predictions written as Parquet."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kemp_data.shards.tracks import ScenarioTracks
from kemp_metrics.io.womd.units import PredictionSet
from kemp_metrics.womd import MotionMetricsConfig, ScenarioInput, compute_motion_metrics, pool_scenarios

REPO_ROOT = Path(__file__).resolve().parents[2]
REAL_SCENARIO = "womd/motion_data_one_scenario.tfrecord"
CURRENT = 10


def shared_data_dir() -> Path:
    env = os.environ.get("KEMP_SHARED_DATA")
    return Path(env) if env else REPO_ROOT.parent / "shared" / "data"


def real_scenario_path() -> Path | None:
    path = shared_data_dir() / REAL_SCENARIO
    return path if path.is_file() else None


PRED_SCHEMA = pa.schema([
    ("scenario_id", pa.string()),
    ("track_id", pa.int64()),
    ("score", pa.float32()),
    ("x", pa.list_(pa.float32())),
    ("y", pa.list_(pa.float32())),
])


def future_10hz(st: ScenarioTracks, i: int) -> np.ndarray:
    """(80, 2) float32 GT centres at track steps 11..90 of track i (0 where invalid)."""
    return st.states[i, CURRENT + 1 : CURRENT + 81, :2].astype(np.float32)


def make_predictions(
    tracks: list[ScenarioTracks],
    seed: int = 0,
    *,
    k: int = 6,
    noise_m: float = 1.5,
    exact_first: bool = False,
    skip: set[tuple[str, int]] | None = None,
) -> dict[str, np.ndarray]:
    """One row per mode for every tracks_to_predict agent, at 10 Hz: (R,) columns and xy80 (R, 80, 2).

    Modes are the GT future plus a random-walk error growing with time, or (exact_first) the GT itself
    as mode 0; scores decrease with the mode index (with a few ties).
    """
    rng = np.random.default_rng(seed)
    out: dict[str, list] = {"scenario_id": [], "track_id": [], "score": [], "mode": [], "xy80": []}
    for st in tracks:
        for i in st.tracks_to_predict:
            tid = int(st.track_id[i])
            if skip and (st.scenario_id, tid) in skip:
                continue
            fut = future_10hz(st, int(i))
            # Fill invalid GT steps by holding the last valid position, like a model would predict through them.
            valid = st.valid[i, CURRENT + 1 : CURRENT + 81]
            last = st.states[i, CURRENT, :2]
            filled = np.empty_like(fut)
            for t in range(80):
                if valid[t]:
                    last = fut[t]
                filled[t] = last
            scores = np.sort(rng.choice([0.1, 0.2, 0.3, 0.5, 0.7, 0.9], size=k))[::-1].astype(np.float32)
            for m in range(k):
                if exact_first and m == 0:
                    xy = filled
                else:
                    steps = rng.normal(0, noise_m / 9, size=(80, 2)).cumsum(axis=0)
                    xy = filled + steps.astype(np.float32)
                out["scenario_id"].append(st.scenario_id)
                out["track_id"].append(tid)
                out["score"].append(scores[m])
                out["mode"].append(m)
                out["xy80"].append(xy.astype(np.float32))
    return {
        "scenario_id": np.array(out["scenario_id"], dtype=object),
        "track_id": np.array(out["track_id"], dtype=np.int64),
        "score": np.array(out["score"], dtype=np.float32),
        "mode": np.array(out["mode"], dtype=np.int64),
        "xy80": np.stack(out["xy80"]) if out["xy80"] else np.zeros((0, 80, 2), np.float32),
    }


def write_predictions(
    path: Path,
    rows: dict[str, np.ndarray],
    *,
    hz: int = 2,
    with_mode: bool = True,
    order: np.ndarray | None = None,
    row_group_size: int | None = None,
) -> Path:
    """Write make_predictions rows as a predictions Parquet file (16 points at 2 Hz or 80 at 10 Hz)."""
    idx = np.arange(len(rows["track_id"])) if order is None else np.asarray(order)
    xy = rows["xy80"][idx]
    if hz == 2:
        xy = xy[:, 4::5]
    cols = {
        "scenario_id": pa.array(rows["scenario_id"][idx].tolist(), pa.string()),
        "track_id": pa.array(rows["track_id"][idx], pa.int64()),
        "score": pa.array(rows["score"][idx], pa.float32()),
        "x": pa.array(list(xy[:, :, 0]), pa.list_(pa.float32())),
        "y": pa.array(list(xy[:, :, 1]), pa.list_(pa.float32())),
    }
    if with_mode:
        cols["mode"] = pa.array(rows["mode"][idx], pa.int32())
    pq.write_table(pa.table(cols), path, row_group_size=row_group_size)
    return path


def table(path: Path) -> pa.Table:
    return pq.read_table(path)


def write_table(path: Path, t: pa.Table) -> Path:
    pq.write_table(t, path)
    return path


def replace_column(t: pa.Table, name: str, values: pa.Array) -> pa.Table:
    return t.set_column(t.schema.get_field_index(name), name, values)


def oracle(tracks: list, rows: dict, config: MotionMetricsConfig | None = None):
    """compute_motion_metrics on arrays pooled directly from ScenarioTracks (independent of kemp_metrics.score.womd)."""
    by_scenario = {st.scenario_id: st for st in tracks}
    order = np.lexsort((rows["mode"], rows["track_id"], rows["scenario_id"].astype(str)))
    inputs = []
    for sid in sorted(set(rows["scenario_id"].tolist())):
        st = by_scenario[sid]
        sel = order[rows["scenario_id"][order] == sid]
        tids = sorted(set(rows["track_id"][sel].tolist()))
        k = max(int((rows["track_id"][sel] == t).sum()) for t in tids)
        traj = np.zeros((len(tids), k, 1, 16, 2), np.float32)
        scores = np.zeros((len(tids), k), np.float32)
        num_modes = np.zeros(len(tids), np.int64)
        for u, t in enumerate(tids):
            mine = sel[rows["track_id"][sel] == t]
            traj[u, : len(mine), 0] = rows["xy80"][mine][:, 4::5]
            scores[u, : len(mine)] = rows["score"][mine]
            num_modes[u] = len(mine)
        inputs.append(ScenarioInput(
            scenario_id=sid, states=st.states.astype(np.float32),  # float32 GT, as the official op takes
            valid=st.valid, object_id=st.track_id, object_type=st.object_type,
            trajectories=traj, scores=scores,
            track_index=np.array([[int(np.flatnonzero(st.track_id == t)[0])] for t in tids]),
            num_modes=num_modes,
        ))
    return compute_motion_metrics(*pool_scenarios(inputs), config or MotionMetricsConfig())


def assert_dicts_close(a: dict, b: dict, tol: float = 1e-12) -> None:
    assert [(m["object_type"], m["measurement_step"]) for m in a["metrics"]] == \
        [(m["object_type"], m["measurement_step"]) for m in b["metrics"]]
    for ma, mb in zip(a["metrics"], b["metrics"], strict=True):
        for key, va in ma.items():
            assert va == pytest.approx(mb[key], abs=tol), (ma["object_type"], ma["measurement_step"], key)
    for key, va in a["summary"].items():
        assert va == pytest.approx(b["summary"][key], abs=tol), key


def joint_predictions(tracks: list, seed: int, k: int = 6) -> PredictionSet:
    """Noisy joint (pair) predictions of the two tracks_to_predict of each scenario."""
    rng = np.random.default_rng(seed)
    tracks = sorted(tracks, key=lambda st: st.scenario_id)
    u = len(tracks)
    traj = np.zeros((u, k, 2, 16, 2), np.float32)
    ids = np.zeros((u, 2), np.int64)
    for s, st in enumerate(tracks):
        rows = np.sort(st.tracks_to_predict)
        order = np.argsort(st.track_id[rows])
        rows = rows[order]
        ids[s] = st.track_id[rows]
        fut = st.states[rows][:, CURRENT + 5 :: 5, :2]  # (2, 16, 2)
        traj[s] = fut[None] + rng.normal(0, 1.2, (k, 2, 16, 2)).cumsum(axis=2).astype(np.float32) / 3
    scores = rng.choice([0.2, 0.4, 0.6], size=(u, k)).astype(np.float32)
    return PredictionSet(source="joint-test", kind="joint", scenario_ids=tuple(st.scenario_id for st in tracks),
                         unit_scenario=np.arange(u), track_id=ids, trajectories=traj, scores=scores,
                         num_modes=np.full(u, k, np.int64))
