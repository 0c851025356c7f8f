"""The numba kernels of this checkout against another git revision's, side by side: speed and compile time.

For changing a kernel without slowing it: `evaluate_units` (per-unit WOMD metrics, through
`kemp_metrics.womd.evaluate_units`) and the wire decoder (`kemp_data.womd._wire.decode_scenario_arrays`). Each
measurement runs in a fresh process that imports its tree's own code (the revision in a temporary worktree),
so a kernel whose signature changed is compared through the same public call; the trees alternate round by
round, and the best of each is reported, with the results' checksums (which must agree). Each process has an
empty numba cache, so its first call compiles: that call's time is the "compile s" column (the kernel and its
callees, with numba's and the module's imports beside it: the same for both trees). ``--threads N`` runs each
with NUMBA_NUM_THREADS=N (numba's parallel kernels of older revisions and kemp's `run_split` both read it);
several values give a row each.

    python bench/bench_kernel_revisions.py --rev HEAD~1 --rounds 3 [--threads 1 2]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from _revs import REPO, revision_trees, tree_env

KERNELS = ("evaluate_units", "wire decoder")


def _pooled(num_scenarios: int, seed: int = 0):
    """Random scenarios: 30 tracks on noisy straight paths, 8 predicted with 6 noisy modes each."""
    import numpy as np

    from kemp_metrics.womd import GroundTruth, Predictions

    rng = np.random.default_rng(seed)
    a, t = 30, 91
    n = num_scenarios * a
    start = rng.uniform(-50, 50, (n, 1, 2))
    vel = rng.uniform(-12, 12, (n, 1, 2))
    xy = start + vel * np.arange(t)[None, :, None] * 0.1 + rng.normal(0, 0.05, (n, t, 2)).cumsum(axis=1)
    states = np.zeros((n, t, 7), np.float32)
    states[..., :2] = xy
    states[..., 2:4] = rng.uniform(1, 5, (n, 1, 2))
    states[..., 4] = np.arctan2(vel[..., 1], vel[..., 0])
    states[..., 5:7] = vel
    valid = rng.random((n, t)) > 0.05
    offsets = np.arange(0, n + 1, a, dtype=np.int64)
    gt = GroundTruth(states=states, valid=valid, object_id=np.tile(np.arange(a), num_scenarios).astype(np.int64),
                     object_type=rng.integers(1, 4, n).astype(np.int64), scenario_offsets=offsets)
    rows = (offsets[:-1, None] + np.arange(8)[None]).reshape(-1)
    fut = states[rows][:, 15::5, :2]  # 16 points at 2 Hz
    traj = fut[:, None, None] + rng.normal(0, 1.5, (len(rows), 6, 1, 16, 2)).cumsum(axis=3).astype(np.float32)
    preds = Predictions(trajectories=traj, scores=rng.random((len(rows), 6)).astype(np.float32),
                        track_index=rows[:, None].astype(np.int64), num_modes=np.full(len(rows), 6))
    return gt, preds


def _child(kernel: str, tree: str) -> dict:
    sys.path.insert(0, tree)
    import numpy as np

    import kemp_data

    assert kemp_data.__file__.startswith(tree), kemp_data.__file__
    if kernel == "evaluate_units":
        from kemp_metrics.womd import MotionMetricsConfig, evaluate_units

        gt, preds = _pooled(400)
        cfg = MotionMetricsConfig()
        t = time.perf_counter()
        evaluate_units(gt, preds, cfg)  # compiles (an empty cache), outside the timing
        compile_s = time.perf_counter() - t
        best = float("inf")
        for _ in range(5):
            t = time.perf_counter()
            ev = evaluate_units(gt, preds, cfg)
            best = min(best, time.perf_counter() - t)
        return {"rate": preds.num_units / best, "unit": "units/s", "compile_s": compile_s,
                "checksum": float(np.nansum(ev.per_object.min_ade) + np.nansum(ev.per_object.miss))}
    from kemp_data.io.tfrecord import read_tfrecord
    from kemp_data.womd._wire import decode_scenario_arrays

    payloads = [r.payload for f in sorted((REPO / "fixtures" / "womd").glob("*.tfrecord-*")) for r in read_tfrecord(f)]
    t = time.perf_counter()
    decode_scenario_arrays(payloads[0])
    compile_s = time.perf_counter() - t
    for p in payloads:
        decode_scenario_arrays(p)
    best = float("inf")
    for _ in range(7):
        t = time.perf_counter()
        for _ in range(10):
            for p in payloads:
                decode_scenario_arrays(p)
        best = min(best, time.perf_counter() - t)
    check = sum(float(np.nansum(v)) for p in payloads for v in decode_scenario_arrays(p).values()
                if isinstance(v, np.ndarray) and v.dtype.kind in "fiu")
    return {"rate": 10 * sum(map(len, payloads)) / 1e6 / best, "unit": "MB/s", "compile_s": compile_s,
            "checksum": check}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rev", default="HEAD~1", help="the git revision to compare with (default HEAD~1)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, nargs="+", default=[1], help="NUMBA_NUM_THREADS of each run (default 1)")
    ap.add_argument("--kernel", choices=KERNELS, action="append", help="only this kernel (default both)")
    ap.add_argument("--child", nargs=2, metavar=("KERNEL", "TREE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(_child(*args.child)))
        return 0
    rows = []
    with revision_trees(args.rev, "kemp-kernel-rev-") as (work, trees):
        for kernel in args.kernel or KERNELS:
            for threads in args.threads:
                runs: dict[str, list[dict]] = {name: [] for name in trees}
                for r in range(args.rounds):
                    for name, tree in trees.items():
                        cache = tempfile.mkdtemp(prefix=f"cache-{r}-", dir=work)
                        env = tree_env(tree, NUMBA_CACHE_DIR=cache, NUMBA_NUM_THREADS=str(threads))
                        out = subprocess.run([sys.executable, __file__, "--child", kernel, str(tree)], env=env,
                                             cwd=tree, check=True, capture_output=True, text=True).stdout
                        runs[name].append(json.loads(out.strip().splitlines()[-1]))
                for name, rs in runs.items():
                    rows.append((kernel, threads, name, max(r["rate"] for r in rs), rs[0]["unit"],
                                 " / ".join(f"{r['rate']:.0f}" for r in rs),
                                 min(r["compile_s"] for r in rs), " / ".join(f"{r['compile_s']:.2f}" for r in rs),
                                 {r["checksum"] for r in rs}))
    print(f"{args.rounds} rounds interleaved; {os.cpu_count()} CPUs")
    print("| kernel | threads | code | best | every round | compile s, best | every round | checksum |")
    print("|---|---:|---|---:|---|---:|---|---|")
    for kernel, threads, name, best, unit, every, comp, comps, checks in rows:
        print(f"| {kernel} | {threads} | {name} | {best:,.0f} {unit} | {every} | {comp:.2f} | {comps} | "
              f"{', '.join(f'{c:.6g}' for c in checks)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
