"""Every validation error: one clear message naming the file (library), one `error:` line and exit 1 (CLI)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from click.testing import CliRunner

from kemp_cli.score import main as score_main
from kemp_data.io.tfrecord import TFRecordError
from kemp_metrics.errors import GroundTruthError, PredictionError
from kemp_metrics.io.womd.predictions import read_predictions
from kemp_metrics.score.womd import check_predictions, score_womd

from _support.score_cases import (
    assert_dicts_close,
    make_predictions,
    oracle,
    replace_column,
    table,
    write_predictions,
    write_table,
)


@pytest.fixture(scope="module")
def base(synthetic_tracks, tmp_path_factory) -> tuple[dict, Path]:
    rows = make_predictions(synthetic_tracks, seed=7, k=3)
    return rows, write_predictions(tmp_path_factory.mktemp("valid") / "ok.parquet", rows)


def _list_column(values: list[list[float]]) -> pa.Array:
    return pa.array(values, pa.list_(pa.float32()))


def _edit(base, tmp_path: Path, name: str, edit) -> Path:
    _, path = base
    return write_table(tmp_path / f"{name}.parquet", edit(table(path)))


def _set_x(row: int, values: list[float]):
    def edit(t: pa.Table) -> pa.Table:
        xs = t.column("x").to_pylist()
        xs[row] = values
        return replace_column(t, "x", _list_column(xs))

    return edit


def _set_xy(row: int, xs: list[float], ys: list[float]):
    def edit(t: pa.Table) -> pa.Table:
        cols = {name: t.column(name).to_pylist() for name in ("x", "y")}
        cols["x"][row], cols["y"][row] = xs, ys
        for name, values in cols.items():
            t = replace_column(t, name, _list_column(values))
        return t

    return edit


def _set_scalar(name: str, row: int, value, type_):
    def edit(t: pa.Table) -> pa.Table:
        vals = t.column(name).to_pylist()
        vals[row] = value
        return replace_column(t, name, pa.array(vals, type_))

    return edit


def _cli_error(args: list) -> str:
    result = CliRunner().invoke(score_main, [str(a) for a in args], catch_exceptions=False)
    assert result.exit_code == 1, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert result.stdout == ""
    return lines[0]


# (case id, table edit, message pattern)
PARQUET_CASES = [
    ("nan_x", _set_x(4, [float("nan")] * 16), r"x/y contain NaN or inf in row 4\b"),
    ("inf_y_10hz", _set_xy(2, [0.0] * 80, [0.0] * 79 + [float("-inf")]), r"x/y contain NaN or inf in row 2\b"),
    ("wrong_length", _set_xy(3, [0.0] * 20, [0.0] * 20), r"wrong trajectory length 20 in row 3;.*16 points.*80"),
    ("xy_lengths_differ", _set_x(1, [0.0] * 80), r"x and y have different lengths in row 1 \(row 1: 80 vs 16\)"),
    ("nan_score", _set_scalar("score", 5, float("nan"), pa.float32()), r"score is NaN or inf in row 5\b"),
    ("negative_score", _set_scalar("score", 6, -0.5, pa.float32()), r"negative score \(-0.5\) in row 6;"),
    ("null_track", _set_scalar("track_id", 0, None, pa.int64()), r"column track_id is null in row 0\b"),
    ("empty_scenario_id", _set_scalar("scenario_id", 9, "", pa.string()), r"empty scenario_id in row 9\b"),
    ("duplicate_mode", _set_scalar("mode", 1, 0, pa.int32()),
     r"duplicate rows for the same \(scenario, track, mode\): rows 0 and 1 \(scenario 'synth00000000010', "
     r"track \d+, mode 0\)"),
    ("missing_column", lambda t: t.drop_columns(["score"]), r"missing column\(s\) score;"),
    ("wrong_type", lambda t: replace_column(t, "track_id", pa.array(list(map(str, t.column("track_id").to_pylist())))),
     r"column track_id is string, expected an integer"),
    ("empty_file", lambda t: t.slice(0, 0), r"no prediction rows"),
]


@pytest.mark.parametrize(("edit", "pattern"), [c[1:] for c in PARQUET_CASES], ids=[c[0] for c in PARQUET_CASES])
def test_parquet_validation(base, synthetic_raw, tmp_path, edit, pattern):
    path = _edit(base, tmp_path, "bad", edit)
    with pytest.raises(PredictionError, match=pattern) as exc:
        read_predictions(path)
    assert str(path) in str(exc.value) and "\n" not in str(exc.value)
    line = _cli_error([path, "--ground-truth", synthetic_raw[0]])
    assert str(path) in line


def _drop(rows: dict, keep: np.ndarray) -> dict:
    return {k: v[keep] for k, v in rows.items()}


def test_agent_not_in_tracks_to_predict(base, synthetic_tracks, synthetic_raw, tmp_path):
    rows, _ = base
    rows = {k: v.copy() for k, v in rows.items()}
    st = synthetic_tracks[0]
    other = [int(t) for i, t in enumerate(st.track_id) if i not in set(st.tracks_to_predict.tolist())][0]
    first = rows["track_id"] == rows["track_id"][0]
    rows["track_id"][first & (rows["scenario_id"] == st.scenario_id)] = other
    rows["track_id"][np.flatnonzero(rows["scenario_id"] == synthetic_tracks[1].scenario_id)[:3]] = 999_999
    path = write_predictions(tmp_path / "unknown.parquet", rows)
    pattern = (rf"predictions for 2 agent\(s\) not in tracks_to_predict \('{st.scenario_id}' track {other}, "
               rf"'{synthetic_tracks[1].scenario_id}' track 999999\)")
    for allow in (False, True):  # never excused by allow_missing
        with pytest.raises(PredictionError, match=pattern):
            score_womd(path, synthetic_raw, allow_missing=allow)
    assert "not in tracks_to_predict" in _cli_error([path, "-g", synthetic_raw[0], synthetic_raw[1]])


def test_missing_agents_and_scenarios(base, synthetic_tracks, synthetic_raw, tmp_path):
    rows, _ = base
    gone_scenario = synthetic_tracks[3].scenario_id
    st5 = synthetic_tracks[5]
    gone_agent = (st5.scenario_id, int(st5.track_id[st5.tracks_to_predict[2]]))
    keep = (rows["scenario_id"] != gone_scenario) & ~(
        (rows["scenario_id"] == gone_agent[0]) & (rows["track_id"] == gone_agent[1]))
    path = write_predictions(tmp_path / "partial.parquet", _drop(rows, keep))
    pattern = (rf"predictions are missing for 1 scenario\(s\) \('{gone_scenario}'\) and 1 agent\(s\) "
               rf"\('{gone_agent[0]}' track {gone_agent[1]}\); allow_missing \(--allow-missing\)")
    with pytest.raises(PredictionError, match=pattern):
        score_womd(path, synthetic_raw)
    with pytest.raises(PredictionError, match=pattern):
        check_predictions(path, synthetic_raw)
    assert "--allow-missing" in _cli_error([path, "-g", synthetic_raw[0], "-g", synthetic_raw[1]])

    result = score_womd(path, synthetic_raw, allow_missing=True)
    assert result.missing.scenarios == (gone_scenario,)
    assert result.missing.agents == (gone_agent,)
    assert result.evaluation.num_units == 32 - 4 - 1
    assert result.to_dict()["missing"] == {
        "num_scenarios": 1, "num_agents": 1, "scenarios": [gone_scenario],
        "agents": [{"scenario_id": gone_agent[0], "track_id": gone_agent[1]}],
    }
    # What is present is scored exactly as the pooled oracle scores those rows.
    assert_dicts_close(result.metrics.to_dict(), oracle(synthetic_tracks, _drop(rows, keep)).to_dict())

    out = tmp_path / "m.json"
    cli = CliRunner().invoke(score_main, [str(path), "-g", str(synthetic_raw[0]), str(synthetic_raw[1]),
                                          "--allow-missing", "--json", str(out)], catch_exceptions=False)
    assert cli.exit_code == 0, cli.output
    assert f"missing (not scored): 1 scenario(s) ('{gone_scenario}') and 1 agent(s)" in cli.stderr
    assert json.loads(out.read_text())["missing"]["num_agents"] == 1


def test_predicted_scenario_not_in_ground_truth(base, synthetic_raw):
    _, path = base
    with pytest.raises(PredictionError, match=r"4 predicted scenario\(s\) are not in the ground truth \('synth"):
        score_womd(path, synthetic_raw[:1])
    assert "not in the ground truth" in _cli_error([path, "-g", synthetic_raw[0]])


def test_scenario_twice_in_the_ground_truth(base, synthetic_raw, synthetic_shards):
    _, path = base
    with pytest.raises(GroundTruthError, match=r"scenario 'synth00000000010' appears twice in the ground truth"):
        score_womd(path, [*synthetic_raw, synthetic_shards])


def test_scenario_twice_in_one_file_read_in_spans_by_workers(base, synthetic_raw, tmp_path):
    """With worker processes a file is read in spans (one record each here): a scenario repeated in another span
    of the same file is still found, in the words of the file read whole."""
    from kemp_data.womd.synthetic import write_synthetic_file

    _, path = base
    twice = tmp_path / "twice.tfrecord"
    write_synthetic_file(twice, [10, 11, 12, 13, 10], num_tracks=30, num_map_points=400)
    for workers in (1, 2):
        with pytest.raises(GroundTruthError) as err:
            score_womd(path, [twice, synthetic_raw[1]], workers=workers)
        assert str(err.value) == f"{twice}: scenario 'synth00000000010' appears twice in the ground truth"


def test_bad_ground_truth_paths(base, tmp_path):
    _, path = base
    with pytest.raises(GroundTruthError, match=r"no such ground-truth file or folder"):
        score_womd(path, [tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(GroundTruthError, match=r"neither a shard folder \(no manifest.json\) nor a folder of WOMD"):
        score_womd(path, [tmp_path / "empty"])
    (tmp_path / "junk.tfrecord").write_bytes(b"\x01\x02\x03")
    with pytest.raises(TFRecordError, match=r"junk.tfrecord"):
        score_womd(path, [tmp_path / "junk.tfrecord"])
    assert "junk.tfrecord" in _cli_error([path, "-g", tmp_path / "junk.tfrecord"])


@pytest.mark.parametrize(("name", "data", "what"), [
    ("preds.parquet", b"", "named .parquet but empty (0 bytes)"),
    ("preds.parquet", b"scenario_id,track_id,x,y\nabc,1,2,3\n",
     "named .parquet but a text file beginning 'scenario_id,track_id,x,y'"),
    ("preds.tar.gz", b"", "named .tar.gz but empty (0 bytes)"),
    ("preds.csv", b"scenario_id,track_id\n", "a text file beginning 'scenario_id,track_id'"),
    ("preds.parquet", b"\x1f\x8b\x08\x00", "named .parquet but a gzip file"),
])
def test_wrong_kind_of_file_says_what_it_is(synthetic_raw, tmp_path, name, data, what):
    path = tmp_path / name
    path.write_bytes(data)
    expected = (f"{path}: {what}; kemp-score reads a Parquet file or folder, a .tar.gz submission archive or a "
                "serialized MotionChallengeSubmission (docs/scoring.md)")
    with pytest.raises(PredictionError) as err:
        read_predictions(path)
    assert str(err.value) == expected
    assert _cli_error([path, "-g", synthetic_raw[0]]) == f"error: {expected}"


def test_empty_member_of_an_archive(synthetic_raw, tmp_path):
    import tarfile

    (tmp_path / "shard.bin").write_bytes(b"")
    with tarfile.open(tmp_path / "sub.tar.gz", "w:gz") as tar:
        tar.add(tmp_path / "shard.bin", arcname="shard.bin")
    with pytest.raises(PredictionError, match=r"sub.tar.gz:shard.bin: empty \(0 bytes\), not a serialized "
                                              r"MotionChallengeSubmission$"):
        read_predictions(tmp_path / "sub.tar.gz")


def test_not_a_predictions_file(synthetic_raw, tmp_path):
    junk = tmp_path / "preds.bin"
    junk.write_bytes(b"\xff\xff\xff\xff not protobuf")
    with pytest.raises(PredictionError, match=r"preds.bin: not a serialized MotionChallengeSubmission"):
        read_predictions(junk)
    assert "preds.bin" in _cli_error([junk, "-g", synthetic_raw[0]])
    with pytest.raises(PredictionError, match=r"no such predictions file"):
        read_predictions(tmp_path / "absent.parquet")


def test_ground_truth_without_future(base, tmp_path):
    """Test-split scenarios (11 steps) can be checked against but not scored."""
    from kemp_data.io.tfrecord import write_tfrecord
    from kemp_data.womd.synthetic import make_scenario

    sc = make_scenario(10, num_tracks=30, num_map_points=400)
    for tr in sc.tracks:
        del tr.states[11:]
    del sc.timestamps_seconds[11:]
    del sc.dynamic_map_states[11:]
    test_file = tmp_path / "test.tfrecord"
    write_tfrecord(test_file, [sc.SerializeToString()], overwrite=True)
    rows, _ = base
    path = write_predictions(tmp_path / "one.parquet", _drop(rows, rows["scenario_id"] == sc.scenario_id))
    assert not check_predictions(path, [test_file])
    with pytest.raises(GroundTruthError, match=r"tracks have 11 steps, scoring needs 91"):
        score_womd(path, [test_file])


def test_cli_usage_errors(base):
    _, path = base
    result = CliRunner().invoke(score_main, [str(path)])
    assert result.exit_code == 2 and "--ground-truth" in result.output
    result = CliRunner().invoke(score_main, [str(path), "-g", "x", "--dataset", "argoverse2"])
    assert result.exit_code == 2
