"""Run av2's own motion-forecasting code on a batch of jobs (runs INSIDE the av2 venv, tools/av2_official/).

Usage: python run_av2.py JOBS.json OUTPUT.json

JOBS.json is {"jobs": [{"name": ..., "kind": ..., ...}, ...]}, run in order; OUTPUT.json maps each job name to
its result or {"error": message}. Kinds:

- "primitives": {"inputs": NPZ, "out": NPZ}. For each case C in the NPZ (``C/forecasts`` (K, N, 2), ``C/gt``
  (N, 2), ``C/probs`` (K,)): compute_ade, compute_fde, compute_is_missed_prediction and compute_brier_ade /
  compute_brier_fde (normalize False and True); for ``C/worlds`` (M, K, N, 2), ``C/world_gt`` (M, N, 2),
  ``C/world_probs`` (K,): compute_world_ade / _fde / _misses / _brier_fde and compute_world_collisions.
- "serialize": {"inputs": NPZ, "root": DIR}: write scenarios with av2's serialize_argoverse_scenario_parquet
  into DIR/<id>/scenario_<id>.parquet (NPZ layout: see kemp tests/_support/argoverse_cases.py).
- "read_submission": {"path": PARQUET, "out": NPZ}: ChallengeSubmission.from_parquet, dumped as
  ``<scenario>/probabilities`` and ``<scenario>/<track>`` (K, 60, 2) arrays.
- "write_submission": {"inputs": NPZ, "path": PARQUET}: the inverse (ChallengeSubmission(...).to_parquet).
- "validate_submission": {"inputs": NPZ}: build a ChallengeSubmission; returns {"ok": bool, "message": str}.
- "score": {"submission": PARQUET, "scenarios": [DIR...], "task": "single"|"multi", "ks": [6, 1]}: the metrics
  the way users compute them with av2: per scenario, load_argoverse_scenario_parquet, the scored tracks'
  future, ChallengeSubmission.from_parquet's trajectories (sorted by probability, so the first K are the
  top K), the av2 primitives, best = argmin FDE; means over scenarios (actor rates: over actors). Returns the
  metrics per K and the seconds the loop took. With "gt_float32": true the true futures are first rounded to
  float32 (the precision of kemp's shard tables), to compare arithmetic alone.
- "score_arrays": {"submission": PARQUET, "gt": NPZ (scenario_id (S,), track_id (S,), gt (S, 60, 2)), "ks"}:
  the single-agent loop of "score" with the true futures given as arrays; times from_parquet and the loop.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path


def _primitives(job: dict) -> dict:
    import numpy as np
    from av2.datasets.motion_forecasting.eval import metrics as M

    data = np.load(job["inputs"], allow_pickle=False)
    cases = sorted({k.split("/")[0] for k in data.files})
    out = {}
    for c in cases:
        if f"{c}/forecasts" in data.files:
            f, g, p = data[f"{c}/forecasts"], data[f"{c}/gt"], data[f"{c}/probs"]
            out[f"{c}/ade"] = M.compute_ade(f, g)
            out[f"{c}/fde"] = M.compute_fde(f, g)
            out[f"{c}/missed"] = M.compute_is_missed_prediction(f, g)
            out[f"{c}/brier_ade"] = M.compute_brier_ade(f, g, p)
            out[f"{c}/brier_fde"] = M.compute_brier_fde(f, g, p)
            out[f"{c}/brier_fde_normalized"] = M.compute_brier_fde(f, g, p, normalize=True)
        if f"{c}/worlds" in data.files:
            w, g, p = data[f"{c}/worlds"], data[f"{c}/world_gt"], data[f"{c}/world_probs"]
            out[f"{c}/world_ade"] = M.compute_world_ade(w, g)
            out[f"{c}/world_fde"] = M.compute_world_fde(w, g)
            out[f"{c}/world_misses"] = M.compute_world_misses(w, g)
            out[f"{c}/world_brier_fde"] = M.compute_world_brier_fde(w, g, p)
            out[f"{c}/world_collisions"] = M.compute_world_collisions(w)
    np.savez(job["out"], **out)
    return {"cases": len(cases)}


def _serialize(job: dict) -> dict:
    import numpy as np
    from av2.datasets.motion_forecasting.data_schema import (
        ArgoverseScenario,
        ObjectState,
        ObjectType,
        Track,
        TrackCategory,
    )
    from av2.datasets.motion_forecasting.scenario_serialization import serialize_argoverse_scenario_parquet

    data = np.load(job["inputs"], allow_pickle=False)
    meta = json.loads(str(data["meta"]))
    root = Path(job["root"])
    written = []
    for sc in meta["scenarios"]:
        tracks = []
        for tr in sc["tracks"]:
            key = f"{sc['id']}/{tr['id']}"
            steps, pos, head, vel = (data[f"{key}/timesteps"], data[f"{key}/position"], data[f"{key}/heading"],
                                     data[f"{key}/velocity"])
            states = [ObjectState(observed=bool(t < 50), timestep=int(t), position=(float(p[0]), float(p[1])),
                                  heading=float(h), velocity=(float(v[0]), float(v[1])))
                      for t, p, h, v in zip(steps, pos, head, vel, strict=True)]
            tracks.append(Track(track_id=tr["id"], object_states=states, object_type=ObjectType(tr["type"]),
                                category=TrackCategory(tr["category"])))
        scenario = ArgoverseScenario(
            scenario_id=sc["id"], timestamps_ns=np.arange(110, dtype=np.int64) * 100_000_000 + 315_986_559_459_579_008,
            tracks=tracks, focal_track_id=sc["focal"], city_name=sc["city"], map_id=sc.get("map_id"),
            slice_id=sc.get("slice_id"))
        folder = root / sc["id"]
        folder.mkdir(parents=True, exist_ok=True)
        serialize_argoverse_scenario_parquet(folder / f"scenario_{sc['id']}.parquet", scenario)
        written.append(str(folder))
    return {"folders": written}


def _read_submission(job: dict) -> dict:
    import numpy as np
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission

    sub = ChallengeSubmission.from_parquet(Path(job["path"]))
    out, tracks = {}, {}
    for sid, (probs, trajs) in sub.predictions.items():
        sid = sid[0] if isinstance(sid, tuple) else sid  # pandas >= 2 with groupby([...]) (av2 PR #147)
        out[f"{sid}/probabilities"] = np.asarray(probs, dtype=np.float64)
        tracks[sid] = []
        for tid, t in trajs.items():
            tid = tid[0] if isinstance(tid, tuple) else tid
            out[f"{sid}/{tid}"] = np.asarray(t, dtype=np.float64)
            tracks[sid].append(tid)
    np.savez(job["out"], **out)
    return {"tracks": tracks}


def _submission_from_npz(path: str):
    import numpy as np
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission

    data = np.load(path, allow_pickle=False)
    meta = json.loads(str(data["meta"]))
    predictions = {}
    for sid, tids in meta["tracks"].items():
        predictions[sid] = (data[f"{sid}/probabilities"], {t: data[f"{sid}/{t}"] for t in tids})
    return ChallengeSubmission(predictions=predictions)


def _write_submission(job: dict) -> dict:
    _submission_from_npz(job["inputs"]).to_parquet(Path(job["path"]))
    return {"path": job["path"]}


def _validate_submission(job: dict) -> dict:
    try:
        _submission_from_npz(job["inputs"])
    except ValueError as exc:
        return {"ok": False, "message": str(exc)}
    return {"ok": True, "message": ""}


def _score(job: dict) -> dict:
    import numpy as np
    from av2.datasets.motion_forecasting.eval import metrics as M
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission
    from av2.datasets.motion_forecasting.scenario_serialization import load_argoverse_scenario_parquet

    t0 = time.perf_counter()
    sub = ChallengeSubmission.from_parquet(Path(job["submission"]))
    predictions = {(k[0] if isinstance(k, tuple) else k): v for k, v in sub.predictions.items()}
    multi = job["task"] == "multi"
    rows = {k: [] for k in job["ks"]}
    for folder in job["scenarios"]:
        path = next(Path(folder).glob("scenario_*.parquet"))
        scenario = load_argoverse_scenario_parquet(path)
        probs, trajs = predictions[scenario.scenario_id]
        trajs = {(k[0] if isinstance(k, tuple) else k): v for k, v in trajs.items()}
        scored = [t for t in scenario.tracks
                  if t.track_id == scenario.focal_track_id or (multi and t.category.value == 2)]
        gts, fcs = [], []
        for track in scored:
            future = {s.timestep: s.position for s in track.object_states if s.timestep >= 50}
            gt = np.array([future[t] for t in range(50, 110)], dtype=np.float64)
            gts.append(gt.astype(np.float32).astype(np.float64) if job.get("gt_float32") else gt)
            fcs.append(trajs[track.track_id])
        for k in job["ks"]:
            p = probs[:k] / np.sum(probs[:k])  # the top k (from_parquet sorted by probability), renormalised
            if not multi:
                f, g = fcs[0][:k], gts[0]
                fde = M.compute_fde(f, g)
                best = int(np.argmin(fde))
                ade = M.compute_ade(f, g)
                brier = M.compute_brier_fde(f, g, p)
                rows[k].append([ade[best], fde[best], float(fde[best] > 2.0), brier[best]])
            else:
                w = np.stack([f[:k] for f in fcs])
                g = np.stack(gts)
                world_fde = M.compute_world_fde(w, g)
                best = int(np.argmin(world_fde))
                rows[k].append([M.compute_world_ade(w, g)[best], world_fde[best],
                                M.compute_world_brier_fde(w, g, p)[best],
                                M.compute_world_misses(w, g)[:, best].tolist(),
                                M.compute_world_collisions(w)[:, best].tolist()])
    seconds = time.perf_counter() - t0
    out = {}
    for k, r in rows.items():
        if not multi:
            a = np.array(r)
            out[str(k)] = {"min_ade": a[:, 0].mean(), "min_fde": a[:, 1].mean(), "miss_rate": a[:, 2].mean(),
                           "brier_min_fde": a[:, 3].mean()}
        else:
            misses = [m for x in r for m in x[3]]
            coll = [c for x in r for c in x[4]]
            out[str(k)] = {"avg_min_ade": float(np.mean([x[0] for x in r])),
                           "avg_min_fde": float(np.mean([x[1] for x in r])),
                           "avg_brier_min_fde": float(np.mean([x[2] for x in r])),
                           "actor_miss_rate": float(np.mean(misses)), "actor_collision_rate": float(np.mean(coll))}
        out[str(k)] = {n: float(v) for n, v in out[str(k)].items()}
    return {"metrics": out, "seconds": seconds, "scenarios": len(job["scenarios"])}


def _score_arrays(job: dict) -> dict:
    """The single-agent loop of "score" with the ground truth from arrays (for benchmarks at full size)."""
    import numpy as np
    from av2.datasets.motion_forecasting.eval import metrics as M
    from av2.datasets.motion_forecasting.eval.submission import ChallengeSubmission

    data = np.load(job["gt"], allow_pickle=False)
    ids, gt, tracks = data["scenario_id"], data["gt"], data["track_id"]
    t0 = time.perf_counter()
    sub = ChallengeSubmission.from_parquet(Path(job["submission"]))
    t1 = time.perf_counter()
    predictions = {(k[0] if isinstance(k, tuple) else k): v for k, v in sub.predictions.items()}
    rows = {k: [] for k in job["ks"]}
    for sid, tid, g in zip(ids, tracks, gt, strict=True):
        probs, trajs = predictions[str(sid)]
        trajs = {(k[0] if isinstance(k, tuple) else k): v for k, v in trajs.items()}
        f_all = trajs[str(tid)]
        for k in job["ks"]:
            f = f_all[:k]
            p = probs[:k] / np.sum(probs[:k])
            fde = M.compute_fde(f, g)
            best = int(np.argmin(fde))
            rows[k].append([M.compute_ade(f, g)[best], fde[best], float(fde[best] > 2.0),
                            M.compute_brier_fde(f, g, p)[best]])
    t2 = time.perf_counter()
    out = {}
    for k, r in rows.items():
        a = np.array(r)
        out[str(k)] = {"min_ade": float(a[:, 0].mean()), "min_fde": float(a[:, 1].mean()),
                       "miss_rate": float(a[:, 2].mean()), "brier_min_fde": float(a[:, 3].mean())}
    return {"metrics": out, "read_seconds": t1 - t0, "loop_seconds": t2 - t1, "scenarios": len(ids)}


KINDS = {"primitives": _primitives, "serialize": _serialize, "read_submission": _read_submission,
         "write_submission": _write_submission, "validate_submission": _validate_submission, "score": _score,
         "score_arrays": _score_arrays}


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        print("usage: run_av2.py JOBS.json OUTPUT.json", file=sys.stderr)
        return 2
    jobs = json.loads(Path(argv[0]).read_text())["jobs"]
    results = {}
    for job in jobs:
        try:
            results[job["name"]] = KINDS[job["kind"]](job)
        except Exception as exc:  # reported per job, the caller decides
            results[job["name"]] = {"error": f"{type(exc).__name__}: {exc}"}
    tmp = argv[1] + ".tmp"
    with open(tmp, "w") as f:
        json.dump(results, f)
    os.replace(tmp, argv[1])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
