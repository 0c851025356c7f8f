"""kemp-score vs the official WOMD op (waymo-open-dataset 1.6.7), whole pipeline, in the official venv.

Two official routes on the same predictions (exported as a leaderboard .tar.gz) and ground truth:
- tools/official_womd/score_official.py: tf.data over the raw scenario files + the official protos for the
  scenarios and the submission, the op's tensors built from those, one op call (independent of kemp);
- tools/official_womd/run_official.py on kemp's own pooled arrays (kemp_metrics.womd.official.to_op_inputs).
Tolerances (issue 3): 1e-4 for minADE/minFDE, 1e-5 for MR, overlap and mAP. The venv comes from
tools/official_womd/build_venv.sh ($KEMP_WOMD_OFFICIAL_VENV, default .cache/womd-official-venv).
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from kemp_metrics.io.womd.ground_truth import load_scenario_tracks
from kemp_metrics.io.womd.predictions import read_predictions
from kemp_metrics.io.womd.submission import SubmissionMetadata, write_submission
from kemp_metrics.score.womd import match_scenario, score_womd, to_metric_inputs
from kemp_metrics.womd import MotionMetricsConfig
from kemp_metrics.womd.official import to_op_inputs

from _support.score_cases import REPO_ROOT, joint_predictions, make_predictions, real_scenario_path, write_predictions
from _support.strict import skip_or_fail


def official_python() -> Path | None:
    venv = Path(os.environ.get("KEMP_WOMD_OFFICIAL_VENV", ".cache/womd-official-venv"))
    python = (venv if venv.is_absolute() else REPO_ROOT / venv) / "bin" / "python"
    return python if python.exists() else None


pytestmark = [pytest.mark.parity, pytest.mark.slow]  # the official implementations run in their own venvs


@pytest.fixture(autouse=True, scope="module")
def _official_venv() -> None:
    if official_python() is None:
        skip_or_fail("official WOMD venv not found: run tools/official_womd/build_venv.sh or set "
                     "KEMP_WOMD_OFFICIAL_VENV")

TOLERANCE = {"min_ade": 1e-4, "min_fde": 1e-4, "miss_rate": 1e-5, "overlap_rate": 1e-5,
             "mean_average_precision": 1e-5}
META = SubmissionMetadata(account_name="parity@example.org", unique_method_name="parity", authors=("kemp",),
                          affiliation="kemp", uses_lidar_data=False, uses_camera_data=False,
                          uses_public_model_pretraining=False, num_model_parameters="0")


def _run(args: list, timeout_s: float = 300) -> None:
    proc = subprocess.run([str(official_python()), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout_s, check=False)
    if proc.returncode != 0:
        raise RuntimeError(f"{args[0]} failed ({proc.returncode}): {proc.stderr[-3000:]}")


@pytest.fixture(scope="module")
def parity(synthetic_raw, synthetic_tracks, joint_raw, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("parity")
    cases = {}  # name -> (submission path, ground-truth files)
    cases["synthetic"] = (make_predictions(synthetic_tracks, seed=31), synthetic_raw)
    cases["synthetic_ties_noisy"] = (make_predictions(synthetic_tracks, seed=32, noise_m=5.0), synthetic_raw)
    real = real_scenario_path()
    if real is not None:
        cases["real"] = (make_predictions(load_scenario_tracks([real]), seed=33, noise_m=3.0), [real])
    subs = {}
    for name, (rows, gt) in cases.items():
        parquet = write_predictions(tmp / f"{name}.parquet", rows, hz=10)
        write_submission(read_predictions(parquet), tmp / f"{name}.tar.gz", META, scenarios_per_shard=3)
        subs[name] = (tmp / f"{name}.tar.gz", gt)
    write_submission(joint_predictions(load_scenario_tracks([joint_raw]), seed=34), tmp / "joint.tar.gz", META)
    subs["joint"] = (tmp / "joint.tar.gz", [joint_raw])

    # Route 1: the official pipeline end to end.
    spec = {name: {"submission": str(sub), "scenarios": [str(p) for p in gt]} for name, (sub, gt) in subs.items()}
    (tmp / "cases.json").write_text(json.dumps(spec))
    _run([REPO_ROOT / "tools/official_womd/score_official.py", "--cases", tmp / "cases.json",
          "--output", tmp / "pipeline.json"])
    pipeline = json.loads((tmp / "pipeline.json").read_text())

    # Route 2: the op on kemp's pooled arrays.
    arrays, configs = {}, {}
    cfg = MotionMetricsConfig()
    for name, (sub, gt) in subs.items():
        preds = read_predictions(sub)
        tracks = {st.scenario_id: st for st in load_scenario_tracks(gt, preds.scenario_ids)}
        matches = [match_scenario(preds, s, tracks[sid])[0] for s, sid in enumerate(preds.scenario_ids)]
        g, p, _ = to_metric_inputs(preds, matches)
        for key, value in to_op_inputs(g, p).items():
            arrays[f"{name}/{key}"] = value
        configs[name] = cfg.to_proto_dict()
    np.savez(tmp / "in.npz", **arrays)
    (tmp / "config.json").write_text(json.dumps(configs))
    _run([REPO_ROOT / "tools/official_womd/run_official.py", tmp / "in.npz", tmp / "config.json", tmp / "op.json"])
    op = json.loads((tmp / "op.json").read_text())

    mine = {name: score_womd(sub, gt) for name, (sub, gt) in subs.items()}
    return mine, pipeline, op


def _compare(name: str, mine: dict, theirs: dict) -> dict[str, float]:
    worst = {}
    for key, tol in TOLERANCE.items():
        a, b = np.asarray(mine[key]), np.asarray(theirs[key])
        assert a.shape == b.shape == (9,), (name, key)
        np.testing.assert_array_equal(a == -1, b == -1, err_msg=f"{name} {key}: breakdowns with data differ")
        worst[key] = float(np.max(np.abs(a - b)))
        assert worst[key] <= tol, f"{name} {key}: kemp {a.tolist()} official {b.tolist()}"
    return worst


def test_kemp_score_matches_the_official_pipeline(parity):
    mine, pipeline, _ = parity
    for name, result in mine.items():
        official = pipeline[name]
        assert "error" not in official, official
        assert official["num_units"] == result.evaluation.num_units
        assert official["names"][:3] == ["TYPE_VEHICLE_5", "TYPE_VEHICLE_9", "TYPE_VEHICLE_15"]
        worst = _compare(name, result.metrics.official_vectors(), official)
        print(f"{name}: max |kemp - official pipeline| = {worst}")


def test_kemp_score_matches_the_op_on_its_pooled_arrays(parity):
    mine, _, op = parity
    for name, result in mine.items():
        assert "error" not in op[name], op[name]
        _compare(name, result.metrics.official_vectors(), op[name])


def test_parity_cases_are_not_trivial(parity):
    mine, _, _ = parity
    for name, result in mine.items():
        v = result.metrics.official_vectors()
        has = v["min_ade"] != -1
        assert has.sum() >= 3, name
        assert (v["min_ade"][has] > 0).all(), name
    noisy = mine["synthetic_ties_noisy"].metrics.official_vectors()
    assert ((noisy["miss_rate"] > 0) & (noisy["miss_rate"] < 1)).any()
    assert (mine["synthetic"].metrics.official_vectors()["overlap_rate"] > 0).any()
    assert mine["joint"].kind == "joint"
