"""Benchmark: the training data loader (`kemp_model.data.ShardDataset`, what kemp-train feeds the model with).

    python bench/bench_loader.py [--workdir DIR] [--scenarios 240] [--targets 8] [--epochs 3] [--rounds 3]
                                 [--rev REV] [--json FILE]

Writes realistic synthetic WOMD scenarios (`kemp_data.womd.synthetic`: 80 tracks, ~20,000 map points, --targets
prediction targets each; 16 per file) and converts them into shard folders (cached in --workdir): Parquet and
Arrow IPC with their default compression, and Arrow IPC uncompressed (`--compression none`, which the reader
maps without a copy). Then, each in a fresh process, the shuffled training stream (batches of 32,
buffer 1,024, seed 0) is read for one untimed epoch (imports, first calls) and --epochs timed ones, with

  - columns "model": what kemp-train reads (the model's inputs cut to its default 16 neighbours and 64 map
    segments, and the targets), or "all": those columns uncut (64 neighbours, 256 segments) and the ids;
  - page cache "warm" (the files were just read) or "cold" (each shard file evicted from the page cache with
    posix_fadvise(DONTNEED) before every epoch, so the epoch reads it from the disk again).

Prints agent-frame samples per CPU-second of the process (user + system time: the figure that says how many
cores a loader needs) and per wall second, median over --rounds. With --rev REV the same runs are made with
the code of git revision REV (a temporary worktree), the two trees alternating run by run, and the table gives
both and their ratio.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
from pathlib import Path

from _revs import CHECK_TREE, REPO, revision_trees, tree_env

# name: (format, compression); "arrow-none" is the uncompressed Arrow IPC that is read without a copy.
FORMATS = {"parquet": ("parquet", None), "arrow": ("arrow", None), "arrow-none": ("arrow", "none")}
COLUMNS = ("model", "all")
CACHES = ("warm", "cold")

CHILD = CHECK_TREE + r"""
import json, os, time
from pathlib import Path
from kemp_model.config import ModelConfig
from kemp_model.data import ShardDataset
folder, columns, cache, epochs = sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])
cfg = ModelConfig()
cut = dict(max_neighbors=cfg.max_neighbors, max_map_segments=cfg.max_map_segments) if columns == "model" else {}
ds = ShardDataset([folder], 32, shuffle=True, seed=0, buffer_size=1024, meta=columns == "all", **cut)
files = [p for p in Path(folder).rglob("*") if p.is_file()]

def evict():
    for p in files:
        fd = os.open(p, os.O_RDONLY)
        try:
            os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)
        finally:
            os.close(fd)

for batch in ds:  # warm-up: imports, first calls, the page cache
    pass
n, cpu, wall = 0, 0.0, 0.0
for epoch in range(1, epochs + 1):
    ds.set_epoch(epoch)
    if cache == "cold":
        evict()
    c, w = time.process_time(), time.perf_counter()
    for batch in ds:
        n += len(batch["fut_xy"])
    cpu, wall = cpu + time.process_time() - c, wall + time.perf_counter() - w
print(json.dumps({"samples": n, "cpu_s": cpu, "wall_s": wall}))
"""


STAGES = CHECK_TREE + r"""
import json, time
from kemp_data.shards.manifest import read_manifest, verify_file
from kemp_data.shards.reader import iter_batches
from kemp_model.config import ModelConfig
from kemp_model.data import READ_ROWS, ShardDataset
folder, rounds = sys.argv[2], int(sys.argv[3])
cfg = ModelConfig()
cut = dict(max_neighbors=cfg.max_neighbors, max_map_segments=cfg.max_map_segments)
ds = ShardDataset([folder], 32, shuffle=True, seed=0, buffer_size=1024, **cut)
entries = read_manifest(folder)["shards"]

def crc():
    for e in entries:
        verify_file(folder, e["file"], e["bytes"], e["crc32c"])

def read():
    for b in iter_batches(folder, READ_ROWS, ds.columns, verify="none"):
        pass

def chunks():
    for b in ShardDataset([folder], 32, **cut)._chunks(ds._my_shards()[0]):
        pass

def ordered():
    for b in ShardDataset([folder], 32, **cut):
        pass

def shuffled():
    for b in ShardDataset([folder], 32, shuffle=True, seed=0, buffer_size=1024, **cut):
        pass

def later():
    for b in ds:
        pass

steps = {"size + CRC-32C of each file": crc, "read the columns (verify='none')": read,
         "+ CRC, cut to 16 / 64": chunks, "+ batches of 32, in order": ordered,
         "+ shuffle buffer: a first epoch": shuffled, "a later epoch of the same dataset": later}
best = {}
for fn in steps.values():
    fn()
for _ in range(rounds):
    for name, fn in steps.items():
        c = time.process_time()
        fn()
        best[name] = min(best.get(name, 1e9), time.process_time() - c)
best = {k: best[k] for k in steps}
print(json.dumps(best))
"""


def make_shards(workdir: Path, scenarios: int, targets: int) -> dict[str, Path]:
    """The scenarios (16 per file) and their shard folders in each format, made once per size."""
    from kemp_data.conversion import ConversionOptions, convert_womd
    from kemp_data.womd.synthetic import write_synthetic_file

    base = workdir / f"womd-{scenarios}x{targets}"
    raw = base / "raw"
    folders = {fmt: base / fmt for fmt in FORMATS}
    if all((f / "manifest.json").exists() for f in folders.values()):
        return folders
    raw.mkdir(parents=True, exist_ok=True)
    starts = range(0, scenarios, 16)
    for i, start in enumerate(starts):
        write_synthetic_file(raw / f"synthetic.tfrecord-{i:05d}-of-{len(starts):05d}",
                             list(range(10_000 + start, 10_000 + min(start + 16, scenarios))), num_to_predict=targets)
    for name, folder in folders.items():
        fmt, compression = FORMATS[name]
        convert_womd([raw], folder, options=ConversionOptions(overwrite=True, fmt=fmt, compression=compression))
    return folders


def _child_json(tree: Path, code: str, *args: str) -> dict:
    proc = subprocess.run([sys.executable, "-c", code, str(tree), *args], env=tree_env(tree), cwd=tree,
                          capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"loader run in {tree} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def run_child(tree: Path, folder: Path, columns: str, cache: str, epochs: int) -> dict:
    return _child_json(tree, CHILD, str(folder), columns, cache, str(epochs))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--workdir", type=Path, default=Path.home() / ".cache" / "kemp" / "bench-loader")
    parser.add_argument("--scenarios", type=int, default=240)
    parser.add_argument("--targets", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--rev", help="also run the loader of this git revision, interleaved")
    parser.add_argument("--json", type=Path, help="write the results here too")
    args = parser.parse_args()

    folders = make_shards(args.workdir, args.scenarios, args.targets)
    cases = [(fmt, col, cache) for fmt in FORMATS for col in COLUMNS for cache in CACHES]
    with revision_trees(args.rev, "kemp-loader-rev-") as (_, trees):
        runs: dict[tuple[str, str, str, str], list[dict]] = {}
        for _ in range(args.rounds):
            for case in cases:
                for name, tree in trees.items():
                    runs.setdefault((name, *case), []).append(run_child(tree, folders[case[0]], *case[1:], args.epochs))
        stages = {(name, fmt): _child_json(tree, STAGES, str(folders[fmt]), str(args.rounds))
                  for fmt in FORMATS for name, tree in trees.items()}
    samples = runs[next(iter(runs))][0]["samples"] // args.epochs
    print(f"ShardDataset, shuffled, batch 32: {args.scenarios} synthetic scenarios x {args.targets} targets = "
          f"{samples} samples per epoch, {args.epochs} timed epochs, median of {args.rounds} rounds; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    names = list(trees)
    head = " | ".join(f"{n}: per CPU-s | per wall s" for n in names)
    print(f"| shards | columns | page cache | {head} |{' ratio (CPU) |' if len(names) > 1 else ''}")
    print("|---|---|---|" + "---:|---:|" * len(names) + ("---:|" if len(names) > 1 else ""))
    table = []
    for case in cases:
        row = {"shards": case[0], "columns": case[1], "cache": case[2]}
        cells = []
        for n in names:
            rs = runs[(n, *case)]
            per_cpu = statistics.median(r["samples"] / r["cpu_s"] for r in rs)
            per_wall = statistics.median(r["samples"] / r["wall_s"] for r in rs)
            row[n] = {"per_cpu_s": per_cpu, "per_wall_s": per_wall}
            cells += [f"{per_cpu:,.0f}", f"{per_wall:,.0f}"]
        if len(names) > 1:
            cells.append(f"{row[names[0]]['per_cpu_s'] / row[names[1]]['per_cpu_s']:.2f}")
        print(f"| {' | '.join(case)} | {' | '.join(cells)} |")
        table.append(row)
    print(f"\nWhere a shuffled epoch's CPU time goes (the model's columns, warm page cache; best of {args.rounds}, "
          f"each step includes the ones above it except the first; a later epoch: what kemp-train's epochs after "
          f"the first cost): microseconds per sample")
    print(f"| step | {' | '.join(f'{fmt}, {n}' for fmt in FORMATS for n in names)} |")
    print("|---|" + "---:|" * (len(FORMATS) * len(names)))
    steps = list(stages[(names[0], next(iter(FORMATS)))])
    for step in steps:
        cells = [f"{stages[(n, fmt)][step] / samples * 1e6:.1f}" for fmt in FORMATS for n in names]
        print(f"| {step} | {' | '.join(cells)} |")
    if args.json:
        by_tree = {f"{n}, {fmt}": v for (n, fmt), v in stages.items()}
        args.json.write_text(json.dumps({"samples_per_epoch": samples, "rows": table, "stages": by_tree}, indent=1))


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    main()
