"""Benchmark: kemp-score's ground-truth read from raw WOMD files, per core, beside this machine's byte-pass ceilings.

    python bench/bench_womd_gt_read.py [--real FILE] [--copies 300] [--synthetic 200] [--rounds 3] [--json FILE]

The scoring path reads every raw scenario with `read_womd_file(..., tracks_only=True)` (the map features
and signals are skipped at the wire level, every byte still checked by both TFRecord CRCs) and builds one
`ScenarioTracks` per scenario (kemp_metrics.io.womd.ground_truth). Measured in this process, one core, in
steady state (the kernels loaded and the file in the page cache by a first pass that is not counted), on
one file of --copies copies of the real WOMD scenario (--real; `motion_data_one_scenario.tfrecord` of the
shared data, 0.95 MB, 83 tracks) and on one of --synthetic realistic synthetic scenarios (`make_scenario`: 80 tracks,
20,000 map points, ~1 MB):

  - page-cache read: the file's bytes into a buffer (readinto, 16 MB reads): the I/O floor;
  - framing + CRCs: `read_tfrecord` over the file (both CRC-32C checks of every record);
  - ground-truth read: `map_ground_truth([file], consume, workers=1)`, which is what kemp-score runs per raw
    file (framing, CRCs, the tracks-only wire decode, Scene validation, ScenarioTracks);
  - full decode, for scale: `read_womd_file(file)` with the map (what conversion reads).

Each input is measured twice, in two fresh processes, interleaved: with glibc malloc's defaults and after
`kemp_data.io.memory.keep_freed_memory()` (what kemp's commands and worker processes set: blocks up to 32 MB from
the heap, 64 MB of freed memory kept), which matters where the records' sizes vary, as real files' do.

Prints GB/s of raw file bytes and ms per scenario, the median of --rounds.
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
import time
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REAL = Path(os.environ.get("KEMP_SHARED_DATA", ROOT.parent / "shared" / "data")) / "womd" / \
    "motion_data_one_scenario.tfrecord"


def _median_s(fn: Callable[[], object], rounds: int) -> float:
    fn()  # not counted: kernels, page cache
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def measure(path: Path, scenarios: int, rounds: int) -> dict[str, float]:
    from kemp_data.io.tfrecord import read_tfrecord
    from kemp_data.womd import read_womd_file
    from kemp_metrics.io.womd.ground_truth import map_ground_truth

    buf = memoryview(bytearray(16 << 20))

    def page_cache() -> None:
        with open(path, "rb", buffering=0) as f:
            while f.readinto(buf):
                pass

    def framing() -> None:
        for _ in read_tfrecord(path):
            pass

    def ground_truth() -> None:
        n = sum(map_ground_truth([path], lambda items: sum(1 for it in items if it.tracks is not None), workers=1))
        assert n == scenarios, n

    def full() -> None:
        for _ in read_womd_file(path):
            pass

    return {name: _median_s(fn, rounds) for name, fn in (
        ("page-cache read", page_cache), ("framing + CRCs", framing), ("ground-truth read (kemp-score)", ground_truth),
        ("full decode, maps included (conversion)", full))}


MALLOC = ("glibc defaults", "keep_freed_memory")


def _child(setting: str, path: Path, scenarios: int, rounds: int) -> dict[str, float]:
    """`measure` in a fresh process, with malloc as `setting` says."""
    proc = subprocess.run([sys.executable, __file__, "--child", setting, str(path), str(scenarios), str(rounds)],
                          capture_output=True, text=True, check=False, env={**os.environ, "PYTHONPATH": str(ROOT)})
    if proc.returncode != 0:
        raise SystemExit(f"measuring {path} ({setting}) failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    if sys.argv[1:2] == ["--child"]:
        setting, path, scenarios, rounds = sys.argv[2:6]
        if setting == "keep_freed_memory":
            from kemp_data.io.memory import keep_freed_memory

            assert keep_freed_memory() or platform.libc_ver()[0] != "glibc"
        print(json.dumps(measure(Path(path), int(scenarios), int(rounds))))
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", type=Path, default=REAL)
    ap.add_argument("--copies", type=int, default=300)
    ap.add_argument("--synthetic", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if not args.real.is_file():
        raise SystemExit(f"{args.real}: no such file (the shared data's real WOMD scenario; give --real FILE)")
    from kemp_data.io.tfrecord import read_tfrecord, write_tfrecord
    from kemp_data.womd.synthetic import make_scenario

    results = {}
    with tempfile.TemporaryDirectory(prefix="kemp-gt-read-") as tmp:
        real = [r.payload for r in read_tfrecord(args.real)]
        inputs = {
            f"real scenario x {args.copies * len(real)}": (real * args.copies, Path(tmp) / "real.tfrecord"),
            f"synthetic realistic x {args.synthetic}": ([make_scenario(i).SerializeToString()
                                                         for i in range(args.synthetic)],
                                          Path(tmp) / "synthetic.tfrecord"),
        }
        for name, (records, path) in inputs.items():
            write_tfrecord(path, records)
            results[name] = {"bytes": path.stat().st_size, "scenarios": len(records),
                             "seconds": {setting: {} for setting in MALLOC}}
        for _ in range(2):  # two interleaved rounds of fresh processes, the faster of each
            for name, (records, path) in inputs.items():
                for setting in MALLOC:
                    got = _child(setting, path, len(records), args.rounds)
                    best = results[name]["seconds"][setting]
                    for stage, sec in got.items():
                        best[stage] = min(best.get(stage, float("inf")), sec)
    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    print(f"one core, steady state, median of {args.rounds} in each process, the faster of 2 processes; {machine}")
    print("| input | pass | malloc | GB/s | ms per scenario |")
    print("|---|---|---|---:|---:|")
    for name, r in results.items():
        for stage in r["seconds"][MALLOC[0]]:
            for setting in MALLOC:
                sec = r["seconds"][setting][stage]
                print(f"| {name} ({r['bytes'] / 1e6:,.0f} MB) | {stage} | {setting} | {r['bytes'] / sec / 1e9:.2f} | "
                      f"{sec / r['scenarios'] * 1e3:.3f} |")
    if args.json:
        args.json.write_text(json.dumps({"machine": machine, "results": results}, indent=1))


if __name__ == "__main__":
    sys.exit(main())
