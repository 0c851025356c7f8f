"""Benchmark: scoring validation-sized synthetic Argoverse sets, kemp beside the official functions.

    python bench/bench_argoverse_score.py [--av1 39472] [--av2 24988] [--modes 6] [--actors 3] [--workdir DIR]
                                          [--no-official] [--json FILE]

Synthetic data (random walks at city coordinates, 6 modes around the truth, random probabilities): AV1 val
size (39,472 sequences, 30 future steps) and AV2 val size (24,988 scenarios, 60 steps). Rows, each timed
after a warm-up call (numba kernels come from the on-disk cache):

- kemp metrics: `compute_forecasting_metrics` on pooled arrays, K = 6 and 1 (all eight AV1 metrics);
  `compute_multi_world_metrics` for AV2 with --actors scored actors per scenario;
- kemp end to end: `score_argoverse(predictions file, shard folder)`: reading and validating the predictions
  (the project's Parquet for AV1, a ChallengeSubmission for AV2), streaming the ground truth from the shard
  folder's tracks tables (written directly here, like kemp-preprocess writes them), matching, metrics;
- AV1 official-style: argoverse-api has no installable package here, so its get_displacement_errors_and_miss_rate
  loop is timed through kemp's line-by-line re-implementation (`kemp_metrics.argoverse.reference`);
- AV2 official: av2's `ChallengeSubmission.from_parquet` and a per-scenario loop over av2's compute_ade /
  compute_fde / compute_brier_fde (argmin FDE), as users run them, in the av2 venv ($KEMP_AV2_VENV, default
  .cache/av2-venv; tools/av2_official/build_venv.sh). Its numbers are compared with kemp's (max |diff|).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
AV2_VENV = Path(os.environ.get("KEMP_AV2_VENV", ROOT / ".cache" / "av2-venv"))


def synthetic(rng: np.random.Generator, n: int, m: int, t: int, actors: int = 1):
    """GT (n*actors, t, 2) at city coordinates and forecasts (n*actors, m, t, 2) around it, probs (n, m)."""
    a = n * actors
    gt = rng.uniform(0, 4000, (a, 1, 2)) + rng.normal(0, 1.0, (a, t, 2)).cumsum(axis=1)
    traj = gt[:, None] + rng.normal(0, 2.0, (a, m, 1, 2)) + rng.normal(0, 0.25, (a, m, t, 2)).cumsum(axis=2)
    probs = rng.dirichlet(np.ones(m), size=n)
    return gt, traj, probs


def timed(fn, repeat: int = 3) -> tuple[float, object]:
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def write_shards(folder: Path, dataset: str, ids: list[str], names: list[str], gt: np.ndarray) -> Path:
    """A shard folder holding only the ground-truth tracks tables and the manifest (what scoring reads)."""
    from kemp_data.shards.manifest import crc32c_file, tracks_file
    from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION
    from kemp_data.shards.tracks import ScenarioTracks, TracksWriter

    folder.mkdir(parents=True, exist_ok=True)
    hist = 20 if dataset == "av1" else 50
    n_steps = hist + gt.shape[1]
    per_shard = 1000
    shards = []
    for k, start in enumerate(range(0, len(ids), per_shard)):
        rel = tracks_file(k, (len(ids) + per_shard - 1) // per_shard, "parquet")
        (folder / rel).parent.mkdir(exist_ok=True)
        with TracksWriter(folder / rel) as w:
            for i in range(start, min(start + per_shard, len(ids))):
                states = np.zeros((1, n_steps, 7), np.float32)
                states[0, hist:, :2] = gt[i]
                w.write(ScenarioTracks(dataset=dataset, scenario_id=ids[i], current_index=hist - 1,
                                       track_id=np.zeros(1, np.int64), object_type=np.ones(1, np.int8), states=states,
                                       valid=np.ones((1, n_steps), np.bool_), tracks_to_predict=np.zeros(1, np.int32),
                                       difficulty=np.zeros(1, np.int8), sdc_index=-1, track_name=(names[i],)))
        # only the ground-truth tables: scoring reads (and verifies) nothing else
        shards.append({"file": None, "tracks_file": rel, "tracks_bytes": (folder / rel).stat().st_size,
                       "tracks_crc32c": crc32c_file(folder / rel)})
    manifest = {"schema": SCHEMA_NAME, "schema_version": SCHEMA_VERSION, "dataset": dataset, "shards": shards,
                dataset: {"targets": "agent" if dataset == "av1" else "focal"}}
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def bench_av1(rng: np.random.Generator, n: int, m: int, work: Path) -> list[dict]:
    from kemp_metrics.argoverse import ForecastingConfig, Forecasts, GroundTruthFutures, compute_forecasting_metrics
    from kemp_metrics.argoverse import reference as ref
    from kemp_metrics.io.argoverse.predictions import predictions_from_arrays, write_argoverse_parquet
    from kemp_metrics.score.argoverse import score_argoverse

    gt, traj, probs = synthetic(rng, n, m, 30)
    probs = probs * rng.uniform(0.5, 2.0, (n, 1))  # AV1 probabilities need not sum to 1
    f, g = Forecasts(traj, probs), GroundTruthFutures(gt)
    cfg = ForecastingConfig.for_dataset("av1")
    compute_forecasting_metrics(Forecasts(traj[:10], probs[:10]), GroundTruthFutures(gt[:10]), cfg)  # warm-up
    t_kemp, res = timed(lambda: compute_forecasting_metrics(f, g, cfg))
    rows = [{"dataset": "av1", "what": "kemp metrics (pooled arrays)", "agents": n, "seconds": t_kemp}]
    fd = {i: list(traj[i]) for i in range(n)}
    gd = {i: gt[i] for i in range(n)}
    pd_ = {i: list(probs[i]) for i in range(n)}
    def official_loop() -> list[dict]:
        return [ref.get_displacement_errors_and_miss_rate(fd, gd, k, 30, 2.0, pd_) for k in (6, 1)]

    t_ref, official = timed(official_loop, repeat=1)
    diff = max(abs(res.for_k(k).to_dict()[name] - o[key]) for k, o in zip((6, 1), official, strict=True)
               for name, key in (("min_ade", "minADE"), ("min_fde", "minFDE"), ("brier_min_fde", "brier-minFDE"),
                                 ("p_min_fde", "p-minFDE"), ("p_miss_rate", "p-MR")))
    rows.append({"dataset": "av1", "what": "argoverse-api loop (kemp reference)", "agents": n, "seconds": t_ref,
                 "max_abs_diff": diff})
    ids = [str(i + 1) for i in range(n)]
    names = [f"00000000-0000-0000-0000-{i:012d}" for i in range(n)]
    preds_path = write_argoverse_parquet(work / "av1.parquet", predictions_from_arrays("av1", ids, names, traj, probs))
    shards = write_shards(work / "av1-shards", "av1", ids, names, gt)
    t_e2e, _ = timed(lambda: score_argoverse(preds_path, [shards], dataset="av1"), repeat=2)
    rows.append({"dataset": "av1", "what": "kemp score_argoverse (Parquet + shards)", "agents": n, "seconds": t_e2e})
    return rows


def bench_av2(rng: np.random.Generator, n: int, m: int, actors: int, work: Path, official: bool) -> list[dict]:
    from kemp_metrics.argoverse import (
        ForecastingConfig,
        Forecasts,
        GroundTruthFutures,
        WorldForecasts,
        compute_forecasting_metrics,
        compute_multi_world_metrics,
    )
    from kemp_metrics.io.argoverse.predictions import predictions_from_arrays, write_challenge_submission
    from kemp_metrics.score.argoverse import score_argoverse

    gt, traj, probs = synthetic(rng, n, m, 60)
    cfg = ForecastingConfig.for_dataset("av2")
    f, g = Forecasts(traj, probs), GroundTruthFutures(gt)
    compute_forecasting_metrics(Forecasts(traj[:10], probs[:10]), GroundTruthFutures(gt[:10]), cfg)
    t_kemp, res = timed(lambda: compute_forecasting_metrics(f, g, cfg))
    rows = [{"dataset": "av2", "what": "kemp metrics (pooled arrays)", "agents": n, "seconds": t_kemp}]
    wgt, wtraj, wprobs = synthetic(rng, n, m, 60, actors)
    offsets = np.arange(n + 1, dtype=np.int64) * actors
    wf, wg = WorldForecasts(wtraj, offsets, wprobs), GroundTruthFutures(wgt)
    compute_multi_world_metrics(WorldForecasts(wtraj[:actors], offsets[:2], wprobs[:1]),
                                GroundTruthFutures(wgt[:actors]), cfg)  # warm-up
    t_multi, _ = timed(lambda: compute_multi_world_metrics(wf, wg, cfg))
    rows.append({"dataset": "av2", "what": f"kemp multi-world metrics ({actors} actors/scenario)",
                 "agents": n * actors, "seconds": t_multi})
    ids = [f"{i:08x}-0000-0000-0000-000000000000" for i in range(n)]
    names = [str(100_000 + i) for i in range(n)]
    sub = write_challenge_submission(work / "av2.parquet", predictions_from_arrays("av2", ids, names, traj, probs))
    shards = write_shards(work / "av2-shards", "av2", ids, names, gt)
    t_e2e, e2e = timed(lambda: score_argoverse(sub, [shards], dataset="av2"), repeat=2)
    rows.append({"dataset": "av2", "what": "kemp score_argoverse (ChallengeSubmission + shards)", "agents": n,
                 "seconds": t_e2e})
    python = AV2_VENV / "bin" / "python"
    if official and python.exists():
        np.savez(work / "av2-gt.npz", scenario_id=np.array(ids), track_id=np.array(names), gt=gt)
        jobs = {"jobs": [{"name": "bench", "kind": "score_arrays", "submission": str(sub),
                          "gt": str(work / "av2-gt.npz"), "ks": [6, 1]}]}
        (work / "jobs.json").write_text(json.dumps(jobs))
        subprocess.run([str(python), str(ROOT / "tools" / "av2_official" / "run_av2.py"), str(work / "jobs.json"),
                        str(work / "out.json")], check=True)
        out = json.loads((work / "out.json").read_text())["bench"]
        if "error" in out:
            raise RuntimeError(out["error"])
        diff = max(abs(e2e.metrics.for_k(k).to_dict()[name] - v) for k in (6, 1)
                   for name, v in out["metrics"][str(k)].items())
        rows.append({"dataset": "av2", "what": "av2 ChallengeSubmission.from_parquet", "agents": n,
                     "seconds": out["read_seconds"]})
        rows.append({"dataset": "av2", "what": "av2 per-scenario loop (compute_fde/ade/brier_fde)", "agents": n,
                     "seconds": out["loop_seconds"], "max_abs_diff": diff})
        rows.append({"dataset": "av2", "what": "av2 official total", "agents": n,
                     "seconds": out["read_seconds"] + out["loop_seconds"]})
    elif official:
        print(f"(no av2 venv at {AV2_VENV}: official rows skipped; build it with tools/av2_official/build_venv.sh)",
              file=sys.stderr)
    del res
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--av1", type=int, default=39_472, help="AV1 sequences (0: skip)")
    ap.add_argument("--av2", type=int, default=24_988, help="AV2 scenarios (0: skip)")
    ap.add_argument("--modes", type=int, default=6)
    ap.add_argument("--actors", type=int, default=3, help="scored actors per scenario (multi-world row)")
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--no-official", action="store_true", help="skip the av2 venv rows")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    import numba

    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        work = args.workdir or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        rows = []
        if args.av1:
            rows += bench_av1(rng, args.av1, args.modes, work)
        if args.av2:
            rows += bench_av2(rng, args.av2, args.modes, args.actors, work, not args.no_official)
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, numba threads "
          f"{numba.get_num_threads()}, {args.modes} modes, K = 6 and 1")
    header = f"{'dataset':7}  {'what':58}  {'agents':>7}  {'seconds':>8}  {'agents/s':>10}  max |diff|"
    print(header)
    print("-" * len(header))
    for r in rows:
        diff = f"{r['max_abs_diff']:.1e}" if "max_abs_diff" in r else ""
        print(f"{r['dataset']:7}  {r['what']:58}  {r['agents']:>7}  {r['seconds']:8.3f}  "
              f"{r['agents'] / r['seconds']:10,.0f}  {diff}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
