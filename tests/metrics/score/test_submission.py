"""kemp-export-womd and reading the leaderboard format: round trips, metadata checks, submission errors."""

from __future__ import annotations

import gzip
import io
import tarfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from kemp_cli.export_womd import main as export_main
from kemp_cli.score import main as score_main
from kemp_data.womd.proto import message_class
from kemp_metrics.errors import PredictionError, SubmissionError
from kemp_metrics.io.womd.ground_truth import load_scenario_tracks
from kemp_metrics.io.womd.predictions import read_predictions
from kemp_metrics.io.womd.submission import SubmissionMetadata, read_submission, write_submission
from kemp_metrics.io.womd.units import PredictionSet
from kemp_metrics.score.export import export_womd
from kemp_metrics.score.womd import score_womd
from kemp_metrics.womd import ScenarioInput, compute_motion_metrics, pool_scenarios

from _support.score_cases import assert_dicts_close, joint_predictions, make_predictions, write_predictions

META = dict(account_name="me@example.org", unique_method_name="KEMP-test", authors=("A. Author", "B. Author"),
            affiliation="Example Lab", uses_lidar_data=False, uses_camera_data=False,
            uses_public_model_pretraining=False, num_model_parameters="65M")
CLI_META = ["--account-name", "me@example.org", "--method-name", "KEMP-test", "--author", "A. Author",
            "--author", "B. Author", "--affiliation", "Example Lab", "--uses-lidar-data", "no",
            "--uses-camera-data", "no", "--uses-public-model-pretraining", "no", "--num-model-parameters", "65M"]


@pytest.fixture(scope="module")
def parquet(synthetic_tracks, tmp_path_factory) -> Path:
    rows = make_predictions(synthetic_tracks, seed=11)
    return write_predictions(tmp_path_factory.mktemp("sub") / "p.parquet", rows, hz=10)


def test_export_round_trip_scores_the_same(parquet, synthetic_raw, tmp_path):
    out = tmp_path / "submission.tar.gz"
    result = export_womd(parquet, out, SubmissionMetadata(**META), scenarios_per_shard=3)
    assert result.shards == ("submission.binproto-00000-of-00003", "submission.binproto-00001-of-00003",
                             "submission.binproto-00002-of-00003")
    assert (result.num_scenarios, result.num_units, result.num_trajectories) == (8, 32, 192)
    assert not list(tmp_path.glob(".*tmp*"))
    # Read back the members as the leaderboard would: each a serialized MotionChallengeSubmission.
    sub_class = message_class("MotionChallengeSubmission")
    with tarfile.open(out, "r:gz") as tar:
        msgs = [sub_class.FromString(tar.extractfile(m).read()) for m in tar.getmembers()]
    assert [len(m.scenario_predictions) for m in msgs] == [3, 3, 2]
    m = msgs[0]
    assert (m.submission_type, m.account_name, m.unique_method_name, list(m.authors), m.affiliation) == (
        1, "me@example.org", "KEMP-test", ["A. Author", "B. Author"], "Example Lab")
    assert (m.num_model_parameters, m.HasField("uses_camera_data"), m.uses_camera_data) == ("65M", True, False)
    traj = m.scenario_predictions[0].single_predictions.predictions[0].trajectories[0].trajectory
    assert len(traj.center_x) == len(traj.center_y) == 16

    a, b = score_womd(parquet, synthetic_raw), score_womd(out, synthetic_raw)
    assert a.to_dict() == b.to_dict()
    back = read_predictions(out)
    orig = read_predictions(parquet)
    np.testing.assert_array_equal(back.trajectories, orig.trajectories)
    np.testing.assert_array_equal(back.scores, orig.scores)
    assert back.metadata["unique_method_name"] == "KEMP-test"


def test_export_cli_and_score_cli_round_trip(parquet, synthetic_raw, tmp_path):
    out = tmp_path / "cli.tar.gz"
    res = CliRunner().invoke(export_main, [str(parquet), "--out", str(out), *CLI_META], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith(f"wrote {out}: 8 scenarios, 32 objects, 192 trajectories in 1 shard(s)")
    printed = []
    for preds in (parquet, out):
        r = CliRunner().invoke(score_main, [str(preds), "-g", *map(str, synthetic_raw)], catch_exceptions=False)
        assert r.exit_code == 0, r.output
        printed.append(r.stdout)
    assert printed[0] == printed[1]
    assert "summary" in printed[0] and "VEHICLE" in printed[0]
    # Refuses to overwrite, then replaces with --overwrite.
    res = CliRunner().invoke(export_main, [str(parquet), "--out", str(out), *CLI_META])
    assert res.exit_code == 1 and res.stderr.strip() == f"error: {out}: exists (pass --overwrite to replace it)"
    res = CliRunner().invoke(export_main, [str(parquet), "--out", str(out), *CLI_META, "--overwrite"])
    assert res.exit_code == 0, res.output


def test_export_checks_against_the_ground_truth(parquet, synthetic_raw, tmp_path):
    res = CliRunner().invoke(export_main, [str(parquet), "--out", str(tmp_path / "a.tar.gz"), *CLI_META,
                                           "-g", str(synthetic_raw[0])])
    assert res.exit_code == 1
    assert "predicted scenario(s) are not in the ground truth" in res.stderr
    assert not (tmp_path / "a.tar.gz").exists()
    res = CliRunner().invoke(export_main, [str(parquet), "--out", str(tmp_path / "b.tar.gz"), *CLI_META,
                                           "-g", str(synthetic_raw[0]), "-g", str(synthetic_raw[1])])
    assert res.exit_code == 0, res.output


@pytest.mark.parametrize(
    ("change", "pattern"),
    [
        (dict(account_name=" "), r"required field\(s\) missing: account_name"),
        (dict(authors=()), r"required field\(s\) missing: authors"),
        (dict(num_model_parameters=""), r"missing: num_model_parameters"),
        (dict(num_model_parameters="big"), r"num_model_parameters 'big' is not a count"),
        (dict(uses_camera_data=None), r"uses_camera_data must be true or false"),
        (dict(uses_public_model_pretraining=True), r"name the public models"),
        (dict(method_link="example.org"), r"method_link 'example.org' must be an http\(s\) URL"),
    ],
    ids=["account", "authors", "parameters_missing", "parameters_format", "camera", "pretraining", "link"],
)
def test_metadata_validation(change, pattern):
    with pytest.raises(SubmissionError, match=pattern):
        SubmissionMetadata(**{**META, **change})


def test_metadata_cli_errors(parquet, tmp_path):
    out = str(tmp_path / "x.tar.gz")
    no_params = [a for a in CLI_META if a not in ("--num-model-parameters", "65M")]
    res = CliRunner().invoke(export_main, [str(parquet), "--out", out, *no_params])
    assert res.exit_code == 2 and "--num-model-parameters" in res.output  # click: a required option
    res = CliRunner().invoke(export_main, [str(parquet), "--out", out, *CLI_META, "--method-link", "ftp://x"])
    assert res.exit_code == 1
    assert res.stderr.strip() == "error: submission metadata: method_link 'ftp://x' must be an http(s) URL"
    res = CliRunner().invoke(export_main, [str(parquet), "--out", str(tmp_path / "x.zip"), *CLI_META])
    assert res.exit_code == 1 and "name the output *.tar.gz" in res.stderr
    assert not list(tmp_path.iterdir())


def test_single_serialized_and_gzipped_submissions(parquet, synthetic_raw, tmp_path):
    out = tmp_path / "s.tar.gz"
    export_womd(parquet, out, SubmissionMetadata(**META))
    with tarfile.open(out) as tar:
        data = tar.extractfile(tar.getmembers()[0]).read()
    (tmp_path / "one.binproto").write_bytes(data)
    (tmp_path / "one.binproto.gz").write_bytes(gzip.compress(data))
    ref = score_womd(parquet, synthetic_raw).to_dict()
    assert score_womd(tmp_path / "one.binproto", synthetic_raw).to_dict() == ref
    assert score_womd(tmp_path / "one.binproto.gz", synthetic_raw).to_dict() == ref


# ------------------------------------------------------------------------------------------------
# Joint (interaction) predictions
# ------------------------------------------------------------------------------------------------
def test_joint_submission_round_trip_and_oracle(joint_raw, tmp_path):
    tracks = load_scenario_tracks([joint_raw])
    preds = joint_predictions(tracks, seed=3)
    out = tmp_path / "joint.tar.gz"
    write_submission(preds, out, SubmissionMetadata(**META))
    back = read_submission(out)
    assert back.kind == "joint" and back.metadata["submission_type"] == 2
    np.testing.assert_array_equal(back.trajectories, preds.trajectories)
    np.testing.assert_array_equal(back.track_id, preds.track_id)
    result = score_womd(out, [joint_raw])
    inputs = []
    for s, st in enumerate(sorted(tracks, key=lambda t: t.scenario_id)):
        local = np.array([[int(np.flatnonzero(st.track_id == t)[0]) for t in preds.track_id[s]]])
        inputs.append(ScenarioInput(st.scenario_id, st.states.astype(np.float32), st.valid, st.track_id, st.object_type,
                                    preds.trajectories[s : s + 1], preds.scores[s : s + 1], local))
    assert_dicts_close(result.to_dict(), compute_motion_metrics(*pool_scenarios(inputs)).to_dict())
    assert result.kind == "joint" and result.evaluation.num_units == 5
    # A joint prediction of a scenario must hold exactly its tracks_to_predict pair.
    st = tracks[0]
    other = int(next(t for i, t in enumerate(st.track_id) if i not in st.tracks_to_predict))
    bad_ids = preds.track_id.copy()
    bad_ids[0, 1] = other
    bad = PredictionSet(**{**_fields(preds), "track_id": bad_ids})
    with pytest.raises(PredictionError, match=rf"not in tracks_to_predict \('{st.scenario_id}' track {other}\)"):
        score_womd(bad, [joint_raw])


def _fields(p: PredictionSet) -> dict:
    return {k: getattr(p, k) for k in ("source", "kind", "scenario_ids", "unit_scenario", "track_id",
                                       "trajectories", "scores", "num_modes", "metadata")}


# ------------------------------------------------------------------------------------------------
# Submission errors
# ------------------------------------------------------------------------------------------------
def _submission(kind: int = 1, scenarios: tuple[str, ...] = ("s1",), points: int = 16, confidence: float = 0.5,
                modes: int = 2, joint_agents: int = 2):
    msg = message_class("MotionChallengeSubmission")()
    msg.submission_type = kind
    for sid in scenarios:
        sp = msg.scenario_predictions.add()
        sp.scenario_id = sid
        if kind in (0, 1):
            p = sp.single_predictions.predictions.add()
            p.object_id = 7
            for _ in range(modes):
                st = p.trajectories.add()
                st.confidence = confidence
                st.trajectory.center_x.extend([1.0] * points)
                st.trajectory.center_y.extend([2.0] * points)
        else:
            for _ in range(modes):
                jt = sp.joint_prediction.joint_trajectories.add()
                jt.confidence = confidence
                for a in range(joint_agents):
                    ot = jt.trajectories.add()
                    ot.object_id = 7 + a
                    ot.trajectory.center_x.extend([1.0] * points)
                    ot.trajectory.center_y.extend([2.0] * points)
    return msg


def _tar(path: Path, messages: list) -> Path:
    with tarfile.open(path, "w:gz") as tar:
        for i, m in enumerate(messages):
            data = m.SerializeToString()
            info = tarfile.TarInfo(f"part{i}.binproto")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return path


def _no_trajectories():
    msg = _submission()
    del msg.scenario_predictions[0].single_predictions.predictions[0].trajectories[:]
    return [msg]


def _different_objects():
    msg = _submission(kind=2)
    msg.scenario_predictions[0].joint_prediction.joint_trajectories[1].trajectories[1].object_id = 99
    return [msg]


def _duplicate_object():
    msg = _submission()
    msg.scenario_predictions[0].single_predictions.predictions.add().CopyFrom(
        msg.scenario_predictions[0].single_predictions.predictions[0])
    return [msg]


def _neither():
    msg = _submission()
    msg.scenario_predictions[0].ClearField("single_predictions")
    return [msg]


SUBMISSION_CASES = [
    ("unknown_type", lambda: [_submission(kind=0)], r"submission_type is 0; it must be MOTION_PREDICTION"),
    ("short_trajectory", lambda: [_submission(points=15)], r"part0.binproto: scenario 's1' object 7 trajectory 0: "
     r"wrong trajectory length 15; a submission needs exactly 16"),
    ("negative_confidence", lambda: [_submission(confidence=-1.0)], r"trajectory 0: negative confidence \(-1.0\)"),
    ("nan_confidence", lambda: [_submission(confidence=float("nan"))], r"trajectory 0: confidence is nan"),
    ("no_trajectories", _no_trajectories, r"scenario 's1': object 7 has no trajectories"),
    ("duplicate_object", _duplicate_object, r"scenario 's1': object 7 is predicted twice"),
    ("duplicate_scenario", lambda: [_submission(scenarios=("s1", "s2")), _submission(scenarios=("s3", "s1"))],
     r"part1.binproto: scenario 's1' is predicted twice \(also in .*part0.binproto\)"),
    ("mixed_types", lambda: [_submission(), _submission(kind=2, scenarios=("s2",))],
     r"submission_type 2 differs from the archive's other shards"),
    ("joint_three", lambda: [_submission(kind=2, joint_agents=3)],
     r"joint trajectory 0: has 3 object trajectories, a joint prediction needs exactly 2"),
    ("joint_objects_differ", _different_objects, r"joint trajectory 1: objects \[7, 99\] differ from the first"),
    ("neither_set", _neither, r"scenario 's1' has neither single_predictions nor joint_prediction"),
]


@pytest.mark.parametrize(("make", "pattern"), [c[1:] for c in SUBMISSION_CASES], ids=[c[0] for c in SUBMISSION_CASES])
def test_submission_validation(make, pattern, synthetic_raw, tmp_path):
    path = _tar(tmp_path / "bad.tar.gz", make())
    with pytest.raises(PredictionError, match=pattern) as exc:
        read_predictions(path)
    assert str(path) in str(exc.value)
    res = CliRunner().invoke(score_main, [str(path), "-g", str(synthetic_raw[0])])
    assert res.exit_code == 1
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {path}")


def test_empty_and_corrupt_archives(tmp_path):
    with pytest.raises(PredictionError, match=r"the archive holds no files"):
        read_predictions(_tar(tmp_path / "empty.tar.gz", []))
    good = _tar(tmp_path / "good.tar.gz", [_submission()])
    (tmp_path / "cut.tar.gz").write_bytes(good.read_bytes()[:-40])
    with pytest.raises(PredictionError, match=r"cut.tar.gz: corrupt archive"):
        read_predictions(tmp_path / "cut.tar.gz")
    with pytest.raises(PredictionError, match=r"holds no scenario predictions"):
        read_predictions(_tar(tmp_path / "nothing.tar.gz", [_submission(scenarios=())]))
