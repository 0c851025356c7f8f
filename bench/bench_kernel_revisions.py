"""The numba kernels of this checkout against the same files at another git revision, side by side.

For refactoring a kernel without slowing it: `kemp_metrics/womd/_kernels.py` (`evaluate_units`, per-unit WOMD
metrics) and `kemp_data/womd/_wire.py` (the Scenario wire decoder). Each measurement runs in a fresh process
(a module loaded twice in one process shares numba's and the CPU's state in ways that skew the second),
the two revisions alternate round by round, and the best of each is reported, with the results' checksums
(which must agree). One thread each. The revision's kernel file replaces this checkout's, so its callers must
call it the same way (a change of a kernel's signature is compared by running --child in each checkout).

    python bench/bench_kernel_revisions.py --rev HEAD~1 --rounds 3
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
KERNELS = {
    "evaluate_units": ("kemp_metrics/womd/_kernels.py", "kemp_metrics.womd._kernels"),
    "wire decoder": ("kemp_data/womd/_wire.py", "kemp_data.womd._wire"),
}


def _inject(module: str, path: str) -> None:
    """Make `module` the file at `path` (an older revision) before anything imports it."""
    spec = importlib.util.spec_from_file_location(module, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[module] = mod
    spec.loader.exec_module(mod)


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


def _child(kernel: str, old_file: str | None) -> dict:
    sys.path.insert(0, str(REPO))
    if old_file is not None:
        _inject(KERNELS[kernel][1], old_file)
    import numba
    import numpy as np

    numba.set_num_threads(1)
    if kernel == "evaluate_units":
        from kemp_metrics.womd import MotionMetricsConfig, evaluate_units

        gt, preds = _pooled(400)
        cfg = MotionMetricsConfig()
        evaluate_units(gt, preds, cfg)  # compile / load the cache outside the timing
        best = float("inf")
        for _ in range(5):
            t = time.perf_counter()
            ev = evaluate_units(gt, preds, cfg)
            best = min(best, time.perf_counter() - t)
        return {"rate": preds.num_units / best, "unit": "units/s",
                "checksum": float(np.nansum(ev.per_object.min_ade) + np.nansum(ev.per_object.miss))}
    from kemp_data.io.tfrecord import read_tfrecord
    from kemp_data.womd._wire import decode_scenario_arrays

    payloads = [r.payload for f in sorted((REPO / "fixtures" / "womd").glob("*.tfrecord-*")) for r in read_tfrecord(f)]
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
    return {"rate": 10 * sum(map(len, payloads)) / 1e6 / best, "unit": "MB/s", "checksum": check}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rev", default="HEAD~1", help="the git revision to compare with (default HEAD~1)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--child", nargs=2, metavar=("KERNEL", "OLD_FILE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        kernel, old = args.child
        print(json.dumps(_child(kernel, None if old == "-" else old)))
        return 0
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for kernel, (rel, _) in KERNELS.items():
            old = Path(tmp) / kernel.replace(" ", "_") / Path(rel).name
            old.parent.mkdir()
            old.write_bytes(subprocess.run(["git", "show", f"{args.rev}:{rel}"], cwd=REPO, check=True,
                                           capture_output=True).stdout)
            runs: dict[str, list[dict]] = {"this checkout": [], args.rev: []}
            for _ in range(args.rounds):
                for name, path in (("this checkout", "-"), (args.rev, str(old))):
                    out = subprocess.run([sys.executable, __file__, "--child", kernel, path], check=True,
                                         capture_output=True, text=True).stdout
                    runs[name].append(json.loads(out.strip().splitlines()[-1]))
            for name, rs in runs.items():
                rows.append((kernel, name, max(r["rate"] for r in rs), rs[0]["unit"],
                             " / ".join(f"{r['rate']:.0f}" for r in rs), {r["checksum"] for r in rs}))
    print("| kernel | code | best | every round | checksum |")
    print("|---|---|---:|---|---|")
    for kernel, name, best, unit, every, checks in rows:
        print(f"| {kernel} | {name} | {best:,.0f} {unit} | {every} | {', '.join(f'{c:.6g}' for c in checks)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
