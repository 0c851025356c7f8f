"""Argoverse prediction files: the project's Parquet, the AV2 ChallengeSubmission, the AV1 h5 — round trips,
mode order and one clear message per kind of bad input."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kemp_metrics.errors import PredictionError
from kemp_metrics.io.argoverse.predictions import (
    predictions_from_arrays,
    read_argoverse_parquet,
    read_argoverse_predictions,
    read_challenge_submission,
    write_argoverse_parquet,
    write_av1_h5,
    write_challenge_submission,
)

from _support.strict import require_module

AGENT = "00000000-0000-0000-0000-000000012345"


def _av1_preds(rng: np.random.Generator, n_seq: int = 4, m: int = 6, probs: bool = True):
    traj = rng.normal(0, 30, (n_seq, m, 30, 2)) + 2000.123456789
    p = rng.random((n_seq, m)) + 0.01 if probs else None
    return predictions_from_arrays("av1", [str(100 + 7 * i) for i in range(n_seq)], [AGENT] * n_seq, traj, p)


def _av2_preds(rng: np.random.Generator, n_scen: int = 3, tracks: int = 2, m: int = 6):
    traj = rng.normal(0, 30, (n_scen * tracks, m, 60, 2))
    sids = [f"scen-{s}" for s in range(n_scen) for _ in range(tracks)]
    tids = [str(1000 + t) for _ in range(n_scen) for t in range(tracks)]
    p = np.repeat(rng.dirichlet(np.ones(m), size=n_scen), tracks, axis=0)
    return predictions_from_arrays("av2", sids, tids, traj, p)


def _same(a, b) -> None:
    assert a.scenario_ids == b.scenario_ids and a.track_ids == b.track_ids
    np.testing.assert_array_equal(a.agent_scenario, b.agent_scenario)
    np.testing.assert_array_equal(a.num_modes, b.num_modes)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    if a.probabilities is None:
        assert b.probabilities is None
    else:
        np.testing.assert_array_equal(a.probabilities, b.probabilities)


@pytest.mark.parametrize("dataset", ["av1", "av2"])
@pytest.mark.parametrize("with_probs", [True, False], ids=["scores", "no-scores"])
def test_parquet_round_trip(tmp_path: Path, dataset: str, with_probs: bool) -> None:
    rng = np.random.default_rng(1)
    preds = _av1_preds(rng, probs=with_probs) if dataset == "av1" else _av2_preds(rng)
    if dataset == "av2" and not with_probs:
        preds = predictions_from_arrays("av2", [preds.scenario_ids[s] for s in preds.agent_scenario],
                                        list(preds.track_ids), preds.trajectories)
    path = write_argoverse_parquet(tmp_path / "p.parquet", preds)
    _same(read_argoverse_parquet(path, dataset), preds)
    _same(read_argoverse_predictions(path, dataset), preds)


def test_parquet_mode_column_orders_modes(tmp_path: Path) -> None:
    """Rows in any order: the `mode` column gives the list order (DAC and no-probability K use it)."""
    rng = np.random.default_rng(2)
    preds = _av1_preds(rng)
    path = write_argoverse_parquet(tmp_path / "p.parquet", preds)
    table = pq.read_table(path)
    shuffled = table.take(pa.array(rng.permutation(table.num_rows)))
    pq.write_table(shuffled, tmp_path / "s.parquet")
    _same(read_argoverse_parquet(tmp_path / "s.parquet", "av1"), preds)
    # Without a mode column the file order is the list order.
    pq.write_table(table.drop_columns(["mode"]), tmp_path / "n.parquet")
    _same(read_argoverse_parquet(tmp_path / "n.parquet", "av1"), preds)


def test_challenge_submission_round_trip_and_order(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    preds = _av2_preds(rng)
    path = write_challenge_submission(tmp_path / "sub.parquet", preds)
    assert pq.read_schema(path).names == ["scenario_id", "track_id", "probability", "predicted_trajectory_x",
                                          "predicted_trajectory_y"]
    back = read_challenge_submission(path)
    # Modes come back sorted by descending probability (av2's from_parquet), the same permutation per track.
    order = np.argsort(-preds.probabilities, axis=1, kind="stable")
    np.testing.assert_array_equal(back.probabilities, np.take_along_axis(preds.probabilities, order, 1))
    np.testing.assert_array_equal(back.trajectories, np.take_along_axis(preds.trajectories, order[:, :, None, None], 1))
    _same(read_argoverse_predictions(path, "av2"), back)


def test_av1_h5_layout(tmp_path: Path) -> None:
    """argoverse-api generate_forecasting_h5 (spec §2.5): [seq_id, x, y, prob] rows, trajectory-major, x and y
    through float32, probability repeated on the 30 rows, gzip 9, one dataset."""
    h5py = require_module("h5py", "h5py (optional 'h5' extra) is not installed")
    rng = np.random.default_rng(4)
    preds = _av1_preds(rng, n_seq=3, m=2)
    path = write_av1_h5(tmp_path / "sub.h5", preds)
    with h5py.File(path, "r") as f:
        assert list(f.keys()) == ["argoverse_forecasting"]
        d = f["argoverse_forecasting"]
        assert d.dtype == np.float64 and d.compression == "gzip" and d.compression_opts == 9
        data = d[()]
    assert data.shape == (3 * 2 * 30, 4)
    for s, sid in enumerate(preds.scenario_ids):  # "100", "107", "114": numeric order = string order here
        block = data[s * 60 : (s + 1) * 60]
        assert (block[:, 0] == int(sid)).all()
        xy = preds.trajectories[s].reshape(-1, 2).astype(np.float32).astype(np.float64)
        np.testing.assert_array_equal(block[:, 1:3], xy)
        np.testing.assert_array_equal(block[:, 3], np.repeat(preds.probabilities[s], 30))
    path = write_av1_h5(tmp_path / "noprob.h5", preds, probabilities=False)
    with h5py.File(path, "r") as f:
        assert f["argoverse_forecasting"].shape == (180, 3)


def test_av1_h5_refuses_what_it_cannot_hold(tmp_path: Path) -> None:
    require_module("h5py", "h5py (optional 'h5' extra) is not installed")
    rng = np.random.default_rng(5)
    traj = rng.normal(0, 1, (2, 1, 30, 2))
    two = predictions_from_arrays("av1", ["7", "7"], [AGENT, "00000000-0000-0000-0000-000000000001"], traj)
    with pytest.raises(PredictionError, match="has 2 predicted tracks"):
        write_av1_h5(tmp_path / "x.h5", two)
    named = predictions_from_arrays("av1", ["seq-a"], [AGENT], traj[:1])
    with pytest.raises(PredictionError, match="not an AV1 sequence id"):
        write_av1_h5(tmp_path / "x.h5", named)
    with pytest.raises(PredictionError, match="holds AV1 predictions"):
        write_av1_h5(tmp_path / "x.h5", _av2_preds(rng))


# ------------------------------------------------------------------------------------------------
# Validation: one message each
# ------------------------------------------------------------------------------------------------
def _table(dataset: str = "av1", n: int = 3) -> dict[str, list]:
    t = 30 if dataset == "av1" else 60
    return {
        "scenario_id": ["1"] * n if dataset == "av1" else ["s"] * n,
        "track_id": [AGENT] * n,
        "score": [0.5, 0.3, 0.2][:n],
        "x": [list(np.arange(t, dtype=float) + i) for i in range(n)],
        "y": [list(np.zeros(t)) for _ in range(n)],
    }


def _set(col: str, row: int, value: object) -> Callable[[dict], dict]:
    def edit(d: dict) -> dict:
        d[col][row] = value
        return d
    return edit


def _drop(col: str) -> Callable[[dict], dict]:
    return lambda d: {k: v for k, v in d.items() if k != col}


def _replace(col: str, values: list) -> Callable[[dict], dict]:
    def edit(d: dict) -> dict:
        d[col] = values
        return d
    return edit


def _dup_mode(d: dict) -> dict:
    d["mode"] = [0, 1, 1]
    return d


def _dup_row(d: dict) -> dict:
    for k in d:
        d[k][2] = d[k][1]
    return d


BAD_PARQUET = {
    "missing-column": ("av1", _drop("x"), "missing column.*x"),
    "int-track-id": ("av1", _replace("track_id", [1, 2, 3]), "track_id is int64, expected a string"),
    "null-scenario": ("av1", _set("scenario_id", 1, None), "scenario_id is null in row 1"),
    "empty-track": ("av1", _set("track_id", 2, ""), "empty track_id in row 2"),
    "nan-point": ("av1", _set("x", 0, [np.nan] + list(range(29))), "x/y contain NaN or inf in row 0"),
    "wrong-length": ("av1", lambda d: _set("y", 1, [0.0] * 29)(_set("x", 1, list(range(29)))(d)),
                     "wrong trajectory length 29 in row 1.*30 points"),
    "xy-lengths": ("av2", _set("y", 0, list(range(59))), "x and y have different lengths in row 0"),
    "duplicate-mode": ("av1", _dup_mode, r"duplicate rows for the same \(scenario, track, mode\)"),
    "duplicate-row": ("av1", _dup_row, "duplicate rows .the same trajectory and score twice"),
    "negative-score": ("av1", _set("score", 1, -0.1), r"negative score \(-0.1\) in row 1"),
    "nan-score": ("av1", _set("score", 0, float("nan")), "score is NaN or inf in row 0"),
    "zero-scores": ("av1", _replace("score", [0.0, 0.0, 0.0]), "are all 0"),
    "av2-above-one": ("av2", _replace("score", [1.5, 0.3, 0.2]), "probability > 1 in row 0"),
    "av2-not-summing": ("av2", _replace("score", [0.5, 0.3, 0.1]), r"must sum to 1 per agent.*\(0.9\)"),
}


@pytest.mark.parametrize("case", list(BAD_PARQUET), ids=list(BAD_PARQUET))
def test_parquet_validation(tmp_path: Path, case: str) -> None:
    dataset, edit, message = BAD_PARQUET[case]
    path = tmp_path / "bad.parquet"
    pq.write_table(pa.table(edit(_table(dataset))), path)
    with pytest.raises(PredictionError, match=message) as info:
        read_argoverse_predictions(path, dataset)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_av1_probabilities_need_not_sum_to_one(tmp_path: Path) -> None:
    path = tmp_path / "p.parquet"
    pq.write_table(pa.table(_replace("score", [3.0, 2.0, 0.0])(_table("av1"))), path)
    preds = read_argoverse_predictions(path, "av1")
    np.testing.assert_array_equal(preds.probabilities[0], [3.0, 2.0, 0.0])


def test_av2_tracks_must_agree_on_world_probabilities(tmp_path: Path) -> None:
    d = _table("av2", 2)
    d = {k: v * 2 for k, v in d.items()}
    d["track_id"] = ["1", "1", "2", "2"]
    d["score"] = [0.6, 0.4, 0.7, 0.3]
    d["x"] = [list(np.arange(60.0) + i) for i in range(4)]
    pq.write_table(pa.table(d), tmp_path / "w.parquet")
    with pytest.raises(PredictionError, match="different world probabilities"):
        read_argoverse_predictions(tmp_path / "w.parquet", "av2")


def test_formats_told_apart(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    write_challenge_submission(tmp_path / "sub.parquet", _av2_preds(rng))
    with pytest.raises(PredictionError, match="ChallengeSubmission file, but dataset is 'av1'"):
        read_argoverse_predictions(tmp_path / "sub.parquet", "av1")
    (tmp_path / "x.h5").write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(100))
    with pytest.raises(PredictionError, match="an HDF5 file"):
        read_argoverse_predictions(tmp_path / "x.h5", "av1")
    (tmp_path / "x.txt").write_text("scenario_id,track_id\n")
    with pytest.raises(PredictionError, match="x.txt: a text file beginning 'scenario_id,track_id', not a Parquet "
                                              "predictions file"):
        read_argoverse_predictions(tmp_path / "x.txt", "av1")
    (tmp_path / "x.parquet").write_bytes(b"")
    with pytest.raises(PredictionError, match=r"x.parquet: named .parquet but empty \(0 bytes\), not a Parquet"):
        read_argoverse_predictions(tmp_path / "x.parquet", "av2")
    with pytest.raises(PredictionError, match="no such predictions file"):
        read_argoverse_predictions(tmp_path / "absent.parquet", "av1")


def test_challenge_submission_column_check(tmp_path: Path) -> None:
    d = {"scenario_id": ["s"], "track_id": ["1"], "probability": [1.0], "predicted_trajectory_x": [list(range(60))]}
    pq.write_table(pa.table(d), tmp_path / "sub.parquet")
    with pytest.raises(PredictionError, match="missing column.*predicted_trajectory_y"):
        read_challenge_submission(tmp_path / "sub.parquet")


@pytest.mark.parametrize(("probabilities", "match"), [
    (np.full((1, 5), 0.2), r"probabilities of shape \(1, 5\) for trajectories of 1 agents x 6 modes"),
    (np.array([[1.0, 0.0]]), r"probabilities of shape \(1, 2\) for trajectories of 1 agents x 1 modes"),
], ids=["5-probs-6-modes", "2-probs-1-mode"])
def test_predictions_from_arrays_refuses_mismatched_probabilities(probabilities: np.ndarray, match: str) -> None:
    """As av2's own API does (ValueError): an IndexError and a silent acceptance before."""
    from kemp_metrics.io.argoverse.predictions import predictions_from_arrays

    modes = probabilities.shape[1] + 1 if probabilities.shape[1] == 5 else 1
    traj = np.zeros((1, modes, 60, 2))
    with pytest.raises(PredictionError, match=match) as info:
        predictions_from_arrays("av2", ["s"], ["t"], traj, probabilities)
    assert isinstance(info.value, ValueError)
