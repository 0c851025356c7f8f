"""Parity with av2's own code (av2 0.3.6 from PyPI), run in its own venv through tools/av2_official/run_av2.py.

The venv is $KEMP_AV2_VENV (default .cache/av2-venv, relative to the repo root); build it with
tools/av2_official/build_venv.sh. Without it these tests skip. Everything av2 has to do runs in ONE subprocess:
scenarios written by av2's serializer, the metric primitives on random cases, ChallengeSubmission read / write /
validation, and the metrics computed the way users compute them with av2 (a per-scenario loop) on those
scenarios, the real scenario and kemp's synthetic ones.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from kemp_data.av2 import parse_scenario_parquet
from kemp_data.av2.synthetic import write_synthetic_split
from kemp_metrics.argoverse import (
    ForecastingConfig,
    Forecasts,
    GroundTruthFutures,
    WorldForecasts,
    compute_multi_world_metrics,
    trajectory_errors,
)
from kemp_metrics.errors import PredictionError
from kemp_metrics.io.argoverse.ground_truth import iter_argoverse_ground_truth
from kemp_metrics.io.argoverse.predictions import (
    ArgoversePredictions,
    predictions_from_arrays,
    read_challenge_submission,
    write_challenge_submission,
)
from kemp_metrics.score.argoverse import score_argoverse

from _support.argoverse_cases import REAL_AV2_ID, noisy_worlds, shared_data_dir, synthetic_av2_scenarios
from _support.av2_venv_runner import SKIP_REASON, av2_python, run_av2
from _support.strict import skip_or_fail

pytestmark = [pytest.mark.parity, pytest.mark.slow]  # the official implementations run in their own venvs


@pytest.fixture(autouse=True, scope="module")
def _av2_venv() -> None:
    if av2_python() is None:
        skip_or_fail(SKIP_REASON)

# kemp scores against ScenarioTracks, which keep float64 positions as av2 does: only the summation order
# differs. Against float32-rounded ground truth (what a float32 table would give) the means move by < 1e-4.
TOL_SCORE = 1e-4
TOL_SAME_GT = 1e-9


def _primitive_cases(rng: np.random.Generator) -> dict[str, np.ndarray]:
    arrays = {}
    for c in range(12):
        k = int(rng.choice([1, 3, 6]))
        n = 10 if c < 2 else 60
        gt = rng.normal(0, 1, (n, 2)).cumsum(0) + rng.uniform(-5000, 5000, 2)
        arrays[f"c{c}/gt"] = gt
        arrays[f"c{c}/forecasts"] = gt + rng.normal(0, 2, (k, 1, 2)) + rng.normal(0, 0.3, (k, n, 2)).cumsum(1)
        arrays[f"c{c}/probs"] = rng.dirichlet(np.ones(k)) if c % 2 else rng.random(k)
        m = int(rng.integers(1, 5))
        wgt = rng.normal(0, 1, (m, 60, 2)).cumsum(1) + rng.uniform(-50, 50, (m, 1, 2))
        arrays[f"c{c}/world_gt"] = wgt
        worlds = wgt[:, None] + rng.normal(0, 1.5, (m, 6, 1, 2)) + rng.normal(0, 0.3, (m, 6, 60, 2)).cumsum(2)
        if m >= 2:
            worlds[1] = worlds[0] + rng.normal(0, 0.5, (6, 60, 2))  # close actors: collisions in some worlds
        arrays[f"c{c}/worlds"] = worlds
        arrays[f"c{c}/world_probs"] = rng.dirichlet(np.ones(6))
    return arrays


def _predictions(futures: dict, worlds: dict) -> ArgoversePredictions:
    sids, tids, trajs, probs = [], [], [], []
    for sid, (p, tracks) in worlds.items():
        for tid in futures[sid]:
            sids.append(sid)
            tids.append(tid)
            trajs.append(tracks[tid])
            probs.append(p)
    return predictions_from_arrays("av2", sids, tids, np.array(trajs), np.array(probs))


def _focal_only(preds: ArgoversePredictions, focal: dict[str, str]) -> ArgoversePredictions:
    keep = [i for i in range(preds.num_agents)
            if preds.track_ids[i] == focal[preds.scenario_ids[preds.agent_scenario[i]]]]
    return predictions_from_arrays("av2", [preds.scenario_ids[preds.agent_scenario[i]] for i in keep],
                                   [preds.track_ids[i] for i in keep], preds.trajectories[keep],
                                   preds.probabilities[keep])


def _kemp_futures(folders: list[Path]) -> tuple[dict, dict]:
    """{sid: {track: (60, 2)}} of the scored tracks, and {sid: focal track}, as kemp reads them."""
    futures, focal = {}, {}
    for item in iter_argoverse_ground_truth(folders, "av2", task="multi"):
        xy, _ = item.future(item.scored, 60)
        futures[item.scenario_id] = dict(zip(item.scored_names, xy, strict=True))
        focal[item.scenario_id] = item.scored_names[0]
    return futures, focal


@pytest.fixture(scope="module")
def parity(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Prepare every input, run all av2 jobs in one subprocess, and keep what the tests compare."""
    rng = np.random.default_rng(2024)
    tmp = tmp_path_factory.mktemp("av2parity")
    jobs: list[dict] = []
    out: dict = {"tmp": tmp}

    # 1. Scenarios written by av2's own serializer.
    arrays, meta, ser_futures = synthetic_av2_scenarios(rng, 12)
    np.savez(tmp / "serialize.npz", **arrays)
    ser_root = tmp / "serialized"
    jobs.append({"name": "serialize", "kind": "serialize", "inputs": str(tmp / "serialize.npz"),
                 "root": str(ser_root)})
    out["serialized"] = (arrays, meta, ser_futures)
    sets: dict[str, tuple[list[Path], dict, dict]] = {}
    ser_folders = [ser_root / sc["id"] for sc in meta["scenarios"]]
    sets["av2-serializer"] = (ser_folders, ser_futures, {sc["id"]: sc["focal"] for sc in meta["scenarios"]})
    # 2. kemp's synthetic scenarios and the real one.
    kemp_folders = write_synthetic_split(tmp / "kemp", 8, seed=7)
    sets["kemp-synthetic"] = (kemp_folders, *_kemp_futures(kemp_folders))
    real = shared_data_dir() / "av2" / REAL_AV2_ID
    if real.is_dir():
        sets["real"] = ([real], *_kemp_futures([real]))
    # Multi-world predictions for each set, written by kemp; scored by av2 single and multi.
    for name, (folders, futures, focal) in sets.items():
        preds = _predictions(futures, noisy_worlds(rng, futures))
        path = write_challenge_submission(tmp / f"{name}.parquet", preds)
        out[name] = (folders, path, preds, focal)
        for task in ("single", "multi"):
            for rounded in (False, True):
                jobs.append({"name": f"score/{name}/{task}/{'f32' if rounded else 'f64'}", "kind": "score",
                             "submission": str(path), "task": task, "ks": [6, 1], "gt_float32": rounded,
                             "scenarios": [str(f) for f in folders]})
        jobs.append({"name": f"read/{name}", "kind": "read_submission", "path": str(path),
                     "out": str(tmp / f"read-{name}.npz")})
    # 3. A submission written by av2 from arrays; validation of a bad one.
    worlds = noisy_worlds(rng, ser_futures, worlds=4)
    sub = {"meta": np.array(json.dumps({"tracks": {s: list(t) for s, (_, t) in worlds.items()}}))}
    for sid, (p, tracks) in worlds.items():
        sub[f"{sid}/probabilities"] = p
        sub.update({f"{sid}/{t}": x for t, x in tracks.items()})
    np.savez(tmp / "to-write.npz", **sub)
    out["written"] = worlds
    jobs.append({"name": "write", "kind": "write_submission", "inputs": str(tmp / "to-write.npz"),
                 "path": str(tmp / "av2-written.parquet")})
    bad = dict(sub)
    first = next(iter(worlds))
    bad[f"{first}/probabilities"] = sub[f"{first}/probabilities"] * 0.9
    np.savez(tmp / "bad.npz", **bad)
    jobs.append({"name": "validate/bad-sum", "kind": "validate_submission", "inputs": str(tmp / "bad.npz")})
    jobs.append({"name": "validate/good", "kind": "validate_submission", "inputs": str(tmp / "to-write.npz")})
    # 4. The primitives.
    prim = _primitive_cases(rng)
    np.savez(tmp / "prim.npz", **prim)
    out["primitives"] = prim
    jobs.append({"name": "primitives", "kind": "primitives", "inputs": str(tmp / "prim.npz"),
                 "out": str(tmp / "prim-out.npz")})
    results = run_av2(jobs)
    errors = {k: v["error"] for k, v in results.items() if isinstance(v, dict) and "error" in v}
    assert not errors, errors
    out["results"] = results
    out["sets"] = list(sets)
    return out


def test_primitives(parity: dict) -> None:
    tmp, prim = parity["tmp"], parity["primitives"]
    got = np.load(tmp / "prim-out.npz")
    cases = sorted({k.split("/")[0] for k in prim})
    diffs = []
    for c in cases:
        f, g, p = prim[f"{c}/forecasts"], prim[f"{c}/gt"], prim[f"{c}/probs"]
        ade, fde = trajectory_errors(Forecasts(f[None]), GroundTruthFutures(g[None]))
        np.testing.assert_allclose(ade[0], got[f"{c}/ade"], rtol=1e-14)
        np.testing.assert_allclose(fde[0], got[f"{c}/fde"], rtol=1e-15)
        np.testing.assert_array_equal(fde[0] > 2.0, got[f"{c}/missed"])
        np.testing.assert_allclose(fde[0] + (1 - p) ** 2, got[f"{c}/brier_fde"], rtol=1e-15)
        np.testing.assert_allclose(ade[0] + (1 - p) ** 2, got[f"{c}/brier_ade"], rtol=1e-14)
        np.testing.assert_allclose(fde[0] + (1 - p / p.sum()) ** 2, got[f"{c}/brier_fde_normalized"], rtol=1e-15)
        diffs.append(np.abs(ade[0] - got[f"{c}/ade"]).max())
        # Multi-world, K = 6 worlds: kemp's best world and its values against av2's world vectors.
        w, wg, wp = prim[f"{c}/worlds"], prim[f"{c}/world_gt"], prim[f"{c}/world_probs"]
        res = compute_multi_world_metrics(WorldForecasts(w, np.array([0, len(w)]), wp[None]), GroundTruthFutures(wg),
                                          ForecastingConfig.for_dataset("av2", ks=(6,)))
        v = res.per_scenario[0]
        best = int(np.argmin(got[f"{c}/world_fde"]))
        assert v.best_world[0] == best
        assert v.min_fde[0] == pytest.approx(got[f"{c}/world_fde"][best], rel=1e-14)
        assert v.min_ade[0] == pytest.approx(got[f"{c}/world_ade"][best], rel=1e-14)
        assert v.brier_min_fde[0] == pytest.approx(got[f"{c}/world_brier_fde"][best], rel=1e-14)
        np.testing.assert_array_equal(v.actor_miss, got[f"{c}/world_misses"][:, best])
        np.testing.assert_array_equal(v.actor_collided, got[f"{c}/world_collisions"][:, best])
    assert any(got[f"{c}/world_collisions"].any() for c in cases)
    print(f"\nprimitives: max |kemp - av2| ADE {max(diffs):.2e}")


def test_av2_serializer_scenarios_read_by_kemp(parity: dict) -> None:
    arrays, meta, futures = parity["serialized"]
    for sc in meta["scenarios"]:
        s = parse_scenario_parquet(parity["tmp"] / "serialized" / sc["id"] / f"scenario_{sc['id']}.parquet")
        assert s.scenario_id == sc["id"] and s.focal_track_id == sc["focal"]
        for tid, fut in futures[sc["id"]].items():
            i = s.track_names.index(tid)
            np.testing.assert_array_equal(s.position[i, 50:110], fut)


def test_challenge_submission_reader(parity: dict) -> None:
    """av2's from_parquet and kemp's reader see the same worlds in the same order in kemp-written files."""
    for name in parity["sets"]:
        _, path, _, _ = parity[name]
        theirs = np.load(parity["tmp"] / f"read-{name}.npz")
        ours = read_challenge_submission(path)
        tracks = parity["results"][f"read/{name}"]["tracks"]
        assert sorted(tracks) == list(ours.scenario_ids)
        for s, sid in enumerate(ours.scenario_ids):
            rows = ours.agents_of(s)
            assert sorted(tracks[sid]) == list(ours.track_ids[rows])
            for r in range(rows.start, rows.stop):
                np.testing.assert_array_equal(ours.trajectories[r], theirs[f"{sid}/{ours.track_ids[r]}"])
                np.testing.assert_array_equal(ours.probabilities[r], theirs[f"{sid}/probabilities"])


def test_challenge_submission_writer(parity: dict) -> None:
    """A file written by av2's to_parquet reads back in kemp as the arrays av2 was given (sorted by probability)."""
    ours = read_challenge_submission(parity["tmp"] / "av2-written.parquet")
    for sid, (p, tracks) in parity["written"].items():
        s = ours.scenario_ids.index(sid)
        order = np.argsort(-p, kind="stable")
        for r in range(ours.agents_of(s).start, ours.agents_of(s).stop):
            np.testing.assert_array_equal(ours.probabilities[r], p[order])
            np.testing.assert_array_equal(ours.trajectories[r], tracks[ours.track_ids[r]][order])


def test_challenge_submission_validation(parity: dict, tmp_path: Path) -> None:
    res = parity["results"]
    assert res["validate/good"]["ok"] and not res["validate/bad-sum"]["ok"]
    assert "must sum to 1" in res["validate/bad-sum"]["message"]
    # kemp rejects the same file (written here from the same arrays).
    worlds = parity["written"]
    first = next(iter(worlds))
    sids, tids, trajs, probs = [], [], [], []
    for sid, (p, tracks) in worlds.items():
        for t, x in tracks.items():
            sids.append(sid)
            tids.append(t)
            trajs.append(x)
            probs.append(p * 0.9 if sid == first else p)
    with pytest.raises(PredictionError, match="must sum to 1 per agent"):
        predictions_from_arrays("av2", sids, tids, np.array(trajs), np.array(probs))


@pytest.mark.parametrize("task", ["single", "multi"])
@pytest.mark.parametrize("name", ["av2-serializer", "kemp-synthetic", "real"])
def test_scores_match_av2_loop(parity: dict, name: str, task: str) -> None:
    if name not in parity["sets"]:
        pytest.skip(f"real AV2 scenario not found under {shared_data_dir()} (set KEMP_SHARED_DATA)")
    folders, path, preds, focal = parity[name]
    av2 = parity["results"][f"score/{name}/{task}/f64"]["metrics"]
    av2_f32 = parity["results"][f"score/{name}/{task}/f32"]["metrics"]
    work = parity["tmp"] / f"gt-{name}"
    if not work.exists():  # one ground-truth folder holding every scenario folder of the set
        work.mkdir()
        for f in folders:
            shutil.copytree(f, work / f.name)
    if task == "single":
        res = score_argoverse(_focal_only(preds, focal), [work], dataset="av2")
    else:
        res = score_argoverse(path, [work], dataset="av2", task="multi")
    worst = worst_f32 = 0.0
    for m in res.to_dict()["metrics"]:
        for key, value in av2[str(m["k"])].items():
            assert m[key] == pytest.approx(value, abs=TOL_SAME_GT), (m["k"], key)
            worst = max(worst, abs(m[key] - value))
        for key, value in av2_f32[str(m["k"])].items():
            assert m[key] == pytest.approx(value, abs=TOL_SCORE), (m["k"], key)
            worst_f32 = max(worst_f32, abs(m[key] - value))
    print(f"\n{name}/{task}: max |kemp - av2| = {worst:.2e} (float64 GT), {worst_f32:.2e} (float32 GT) over "
          f"{len(folders)} scenarios")
