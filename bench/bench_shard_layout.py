"""Benchmark: shard schema version 2 (nested fixed-size lists, samples/ + tracks/, page checksums) against version 1
(flat lists, kemp as of commit a871dd9), side by side in one run, and what verifying files costs a reader.

    python bench/bench_shard_layout.py [--scenarios 128] [--files 2] [--repeat 3] [--baseline-rev a871dd9]
                                       [--workdir DIR] [--json FILE]

The baseline code is taken from git (`git archive REV kemp_data`) into a temporary folder and run from there;
the current code is this checkout's. Both convert the same realistic synthetic WOMD files (80 tracks x 91 steps,
~20,000 map points, 4 targets per scenario, made by kemp's own generator) in fresh processes, one worker,
interleaved process by process (baseline, current, baseline, ...), --repeat processes each; each process warms
up on a small file (numba kernels loaded, first-call costs paid) and times 3 conversions; the best of all is
kept. Printed per shard format:
  - CPU seconds of one conversion in the converting process (per-core cost) and scenarios per CPU-second;
  - bytes of the samples files and the tracks tables;
  - the ratio current / baseline of each.
Then, current code only: reading every sample back with `iter_batches` (CPU seconds, after a warm-up read,
interleaved, best of max(--repeat, 3)) with
verify="crc" (the default: size and CRC-32C of each file against the manifest first), "size" and "none";
the CRC-32C of a 256 MB file from the page cache, read in 1 MB chunks and memory-mapped (what
`kemp_data.shards.manifest.crc32c_file` does); and, per array column, the CPU time of writing it to Parquet
alone (kemp's codec and encodings) as one flat fixed-size list (version 1) and nested (version 2), per sample:
where the Parquet writer's extra cost of nested lists goes.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

_CONVERT = r"""
import json, os, sys, time
sys.path.insert(0, os.getcwd())
import kemp_data
assert kemp_data.__file__.startswith(os.getcwd()), kemp_data.__file__
try:
    from kemp_data.conversion import convert_womd
except ImportError:  # the v1 code of a871dd9
    from kemp_data.womd import convert_womd
warm, out, fmt, files = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
convert_womd([warm], out + "-warm", fmt=fmt, overwrite=True)
cpu = wall = float("inf")
for _ in range(3):  # steady state: the best of 3 conversions in this process
    c, t = time.process_time(), time.perf_counter()
    s = convert_womd(files, out, fmt=fmt, overwrite=True)
    cpu, wall = min(cpu, time.process_time() - c), min(wall, time.perf_counter() - t)
m = json.load(open(os.path.join(out, "manifest.json")))
print(json.dumps({"cpu": cpu, "wall": wall, "scenarios": s.scenarios, "samples": s.samples,
                  "samples_bytes": sum(x["bytes"] for x in m["shards"]),
                  "tracks_bytes": sum(x["tracks_bytes"] for x in m["shards"]),
                  "schema_version": m["schema_version"]}))
"""

_READ = r"""
import json, sys, time
from kemp_data.shards.reader import iter_batches
folder, repeat = sys.argv[1], int(sys.argv[2])
sum(len(b["track_id"]) for b in iter_batches(folder, 256, verify="none"))  # warm-up: first-use costs
out = {v: {"cpu": float("inf")} for v in ("crc", "size", "none")}
for _ in range(max(repeat, 3)):
    for verify in out:  # interleaved
        c = time.process_time()
        n = sum(len(b["track_id"]) for b in iter_batches(folder, 256, verify=verify))
        out[verify] = {"cpu": min(out[verify]["cpu"], time.process_time() - c), "samples": n}
print(json.dumps(out))
"""


_CRC = r"""
import json, os, sys, time
import google_crc32c
from kemp_data.shards.manifest import crc32c_file
path = sys.argv[1]
def chunked(p):
    c = google_crc32c.Checksum()
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            c.update(chunk)
    return c.hexdigest().decode()
best = {"chunked": float("inf"), "mmap": float("inf")}
for _ in range(5):
    for name, fn in (("chunked", chunked), ("mmap", crc32c_file)):
        c = time.perf_counter()
        fn(path)
        best[name] = min(best[name], time.perf_counter() - c)
print(json.dumps({k: os.path.getsize(path) / v / 1e9 for k, v in best.items()}))
"""


_PERCOL = r"""
import io, json, sys, time
import numpy as np, pyarrow as pa, pyarrow.parquet as pq
from kemp_data.shards.reader import read_all
from kemp_data.shards.schema import arrow_schema, shape_of
from kemp_data.shards.writer import ZSTD_LEVEL
from kemp_data.vectorize.config import VectorizeConfig
data = read_all(sys.argv[1])
rows = len(data["track_id"])
out = {}
for f in arrow_schema(VectorizeConfig.for_dataset("womd")):
    shape, leaf = shape_of(f.type)
    if not shape:
        continue
    def column(nested):
        arr = pa.array(data[f.name].reshape(-1), type=leaf)
        if not nested:
            return pa.FixedSizeListArray.from_arrays(arr, int(np.prod(shape)))
        for n in reversed(shape):
            t = pa.list_(pa.field("element", arr.type, nullable=False), n)
            arr = pa.FixedSizeListArray.from_arrays(arr, type=t)
        return arr
    res = {}
    for kind, nested in (("flat", False), ("nested", True)):
        table = pa.table({f.name: column(nested)})
        enc = ({f.name + ".list.element" * (len(shape) if nested else 1): "BYTE_STREAM_SPLIT"}
               if pa.types.is_floating(leaf) else None)
        best = float("inf")
        for _ in range(5):
            c = time.process_time()
            pq.write_table(table, io.BytesIO(), compression="zstd", compression_level=ZSTD_LEVEL, use_dictionary=False,
                           write_statistics=False, column_encoding=enc, row_group_size=128)
            best = min(best, time.process_time() - c)
        res[kind] = 1e3 * best / rows
    out[f.name] = res
print(json.dumps(out))
"""


def _generate(workdir: Path, scenarios: int, files: int) -> tuple[list[Path], Path]:
    """bench_womd_convert's realistic scenarios, and one more file of a single scenario to warm up on."""
    from bench_womd_convert import _generate as realistic_files  # bench/ is this script's folder

    from kemp_data.womd.synthetic import write_synthetic_file

    paths = realistic_files(workdir, scenarios, files)
    warm = workdir / "warm.tfrecord"
    if not warm.exists():
        write_synthetic_file(warm, [1], num_tracks=80, num_map_points=20_000, num_to_predict=4)
    return paths, warm


def _run(code_dir: Path, script: str, *args: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code_dir)}
    proc = subprocess.run([sys.executable, "-c", script, *args], cwd=code_dir, env=env, capture_output=True,
                          text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"benchmark run failed in {code_dir}:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=128)
    ap.add_argument("--files", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--baseline-rev", default="a871dd9", help="git revision of the version-1 code")
    ap.add_argument("--workdir", type=Path, help="keep the generated input here (default: a temporary folder)")
    ap.add_argument("--json", type=Path, help="also write the results as JSON")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp_s:
        tmp = Path(tmp_s)
        workdir = args.workdir or tmp / "input"
        workdir.mkdir(parents=True, exist_ok=True)
        files, warm = _generate(workdir, args.scenarios, args.files)
        base = tmp / "baseline"
        base.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.baseline_rev, "kemp_data"],
                                 capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(base)], input=archive, check=True)
        versions = {"baseline": base, "current": ROOT}
        results: dict[str, dict[str, dict]] = {v: {} for v in versions}
        for fmt in ("parquet", "arrow"):
            for _ in range(args.repeat):
                for name, code in versions.items():
                    r = _run(code, _CONVERT, str(warm), str(tmp / f"{name}-{fmt}"), fmt, *map(str, files))
                    best = results[name].get(fmt)
                    if best is None or r["cpu"] < best["cpu"]:
                        results[name][fmt] = r
        reads = _run(ROOT, _READ, str(tmp / "current-parquet"), str(args.repeat))
        reads_arrow = _run(ROOT, _READ, str(tmp / "current-arrow"), str(args.repeat))
        big = tmp / "crc.bin"
        big.write_bytes(os.urandom(256 << 20))
        crc = _run(ROOT, _CRC, str(big))
        percol = _run(ROOT, _PERCOL, str(tmp / "current-arrow"))

    n = results["current"]["parquet"]["scenarios"]
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; {n} scenarios ({args.files} files), 1 worker, best of {args.repeat}; "
          f"baseline = kemp at {args.baseline_rev}")
    print()
    print("| format | code | schema | CPU s | scenarios / CPU-s | samples bytes | tracks bytes | total bytes |")
    print("|---|---|---|---|---|---|---|---|")
    for fmt in ("parquet", "arrow"):
        for name in versions:
            r = results[name][fmt]
            total = r["samples_bytes"] + r["tracks_bytes"]
            print(f"| {fmt} | {name} | v{r['schema_version']} | {r['cpu']:.3f} | {r['scenarios'] / r['cpu']:.0f} | "
                  f"{r['samples_bytes']:,} | {r['tracks_bytes']:,} | {total:,} |")
        b, c = results["baseline"][fmt], results["current"][fmt]
        print(f"| {fmt} | current / baseline | | {c['cpu'] / b['cpu']:.3f} | "
              f"{(c['scenarios'] / c['cpu']) / (b['scenarios'] / b['cpu']):.3f} | "
              f"{c['samples_bytes'] / b['samples_bytes']:.3f} | {c['tracks_bytes'] / b['tracks_bytes']:.3f} | "
              f"{(c['samples_bytes'] + c['tracks_bytes']) / (b['samples_bytes'] + b['tracks_bytes']):.3f} |")
    print()
    print("| reading every sample (iter_batches) | verify | CPU s | vs verify=\"none\" |")
    print("|---|---|---|---|")
    for fmt, rd in (("parquet", reads), ("arrow", reads_arrow)):
        for verify in ("crc", "size", "none"):
            print(f"| {fmt}, {rd[verify]['samples']} samples | {verify} | {rd[verify]['cpu']:.3f} | "
                  f"{rd[verify]['cpu'] / rd['none']['cpu']:.3f} |")
    print()
    print(f"CRC-32C of a 256 MB file from the page cache: {crc['chunked']:.1f} GB/s read in 1 MB chunks, "
          f"{crc['mmap']:.1f} GB/s memory-mapped (crc32c_file)")
    print()
    print("| array column | Parquet write, flat (v1), ms / sample | nested (v2) | extra |")
    print("|---|---|---|---|")
    order = sorted(percol, key=lambda k: percol[k]["flat"] - percol[k]["nested"])
    for name in order:
        r = percol[name]
        print(f"| {name} | {r['flat']:.3f} | {r['nested']:.3f} | {r['nested'] - r['flat']:+.3f} |")
    flat, nested = sum(r["flat"] for r in percol.values()), sum(r["nested"] for r in percol.values())
    print(f"| all array columns | {flat:.3f} | {nested:.3f} | {nested - flat:+.3f} |")
    if args.json:
        args.json.write_text(json.dumps({"convert": results, "read": {"parquet": reads, "arrow": reads_arrow},
                                         "crc_gb_per_s": crc, "parquet_columns_ms_per_sample": percol}, indent=2))


if __name__ == "__main__":
    main()
