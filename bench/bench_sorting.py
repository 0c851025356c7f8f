"""Benchmark: kemp's sorting kernels against the numpy functions they replaced, in numba (kemp_data.sorting).

    python bench/bench_sorting.py [--rounds 3] [--json FILE]

numba compiles numpy's sorts from large generic implementations, which a user pays once per machine on a
cold cache. Two replacements, each measured against what it replaced, side by side, each in a fresh process
with an empty numba cache:

  - selection: `nearest_segments` picks its pruning threshold as the m_cap-th smallest distance (m_cap = 256
    by default) among a scenario's segment first points near the target: `kth_smallest` (a Hoare selection)
    against `np.partition`; k = 255 in arrays of 300, 1,000 and 5,000 random distances;
  - stable argsort: `nearest_rows` orders a target's distances to every track (tens to a few hundred) and
    `nearest_segments` its candidate segments (hundreds): `stable_argsort` (a Shell sort by value and index)
    against `np.argsort(kind="mergesort")`; arrays of 80, 300 and 1,000 random distances with ties.

For each: compile, the first call of a kernel that calls it once (wall clock of the call: numba compiles
it); run, microseconds per call (the copy of the array that the selection needs included), the median of
--rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, time
import numpy as np
from numba import njit
from kemp_data.sorting import kth_smallest, stable_argsort

@njit
def once(a, k):
    return EXPRESSION

@njit
def many(a, k, n):
    s = 0.0
    for _ in range(n):
        b = a.copy()
        s += once(b, k)
    return s

rng = np.random.default_rng(0)
def distances(size):
    return np.round(rng.random(size) * 1e4, -int(sys.argv[1]))  # rounded: ties, as between equal distances

sizes = json.loads(sys.argv[2])
t = time.perf_counter()
many(distances(sizes[0]), 255, 1)
compile_s = time.perf_counter() - t
run = {}
for size in sizes:
    a = distances(size)
    n = 200_000_000 // (size * 50)
    many(a, 255, 1)
    t = time.perf_counter()
    many(a, 255, n)
    run[size] = (time.perf_counter() - t) / n * 1e6
print(json.dumps({"compile_s": compile_s, "run_us": run}))
"""

# kind: (the expression each kernel computes, digits rounded away for ties, sizes)
KINDS = {
    "selection": ({"kth_smallest": "kth_smallest(a, k)", "np.partition": "np.partition(a, k)[k]"},
                  0, (300, 1000, 5000)),
    "stable argsort": ({"stable_argsort": "stable_argsort(a)[k % len(a)]",
                        "np.argsort (mergesort)": "np.argsort(a, kind='mergesort')[k % len(a)]"},
                       2, (80, 300, 1000)),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    results: dict[str, dict[str, list[dict]]] = {kind: {name: [] for name in exprs}
                                                 for kind, (exprs, _, _) in KINDS.items()}
    for _ in range(args.rounds):
        for kind, (exprs, digits, sizes) in KINDS.items():
            for name, expression in exprs.items():  # interleaved, so that the machine's drift hits both alike
                with tempfile.TemporaryDirectory(prefix="kemp-sorting-") as cache:
                    env = {**os.environ, "NUMBA_CACHE_DIR": cache}
                    out = subprocess.run([sys.executable, "-c", CHILD.replace("EXPRESSION", expression),
                                          str(digits), json.dumps(list(sizes))], env=env, capture_output=True,
                                         text=True, check=True).stdout
                results[kind][name].append(json.loads(out))
    print(f"{args.rounds} rounds, interleaved; {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}")
    for kind, (_, _, sizes) in KINDS.items():
        print(f"\n| {kind} | compile s (cold cache) | µs per call, {sizes[0]:,} | {sizes[1]:,} | {sizes[2]:,} |")
        print("|---|---:|---:|---:|---:|")
        for name, rows in results[kind].items():
            comp = statistics.median(r["compile_s"] for r in rows)
            run = [statistics.median(r["run_us"][str(s)] for r in rows) for s in sizes]
            print(f"| `{name}` | {comp:.2f} | {run[0]:.2f} | {run[1]:.2f} | {run[2]:.2f} |")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
