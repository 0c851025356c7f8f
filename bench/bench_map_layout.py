"""Benchmark: the per-scenario map table (`--map-layout table`, schema version 3) against the map in every sample
(`samples`, version 2), side by side in one run, by number of targets per scenario: conversion cost, the cost of
each extra target, bytes, and what reading costs (iter_batches, every column; the torch loader, kemp-train's).

    python bench/bench_map_layout.py [--scenarios 64] [--targets 4 8 all] [--repeat 3] [--workdir DIR] [--json FILE]
                                     [--writers-only | --rev REV]

Data: kemp's realistic synthetic WOMD scenarios (80 tracks x 91 steps, ~20,000 map points in ~210 features, ~1,160
20-point segments; the generator of bench_womd_convert.py), one file of --scenarios scenarios per target setting:
4 or 8 tracks_to_predict each, or `all` (every agent valid at the current step: `--targets all`, ~60-70 per
scenario). Conversion: one fresh process per (targets, format, layout), interleaved in rounds (--repeat rounds);
each process warms up on a small file (kernels loaded) and times 3 conversions of the file, one worker; the best
of all is kept. CPU seconds of the converting process. Reading: fresh processes too, interleaved in --repeat
rounds, each timing 3 reads after a warm-up read, best of all: `iter_batches(folder, 256)` (every column; the
table layout expands each sample's map), and
`kemp_model.data.ShardDataset` with kemp-train's columns (batch 32, shuffled, 64 map segments), whose rows
per CPU-second are what one loader core feeds a GPU.

First, with the first target setting, Parquet, map layout table: where the writer's time goes (each table's
`ParquetWriter.write_table` CPU time per scenario, best of 3 conversions), each map-table column written alone,
and kemp's Parquet writer settings against others on each of the three tables, interleaved; the default
layout's samples table written as it is and with the same values as flat lists (what the nested lists' levels,
the shapes in the types, cost Parquet), with zstd and with no codec, interleaved; and, for each format
and map layout, where a conversion's CPU time goes stage by stage (decode, Scene, vectorize, the samples writer, the
tracks table, the outputs' CRCs, the rest), with the format's default codec and with none (`--writers-only`: just
those). `--rev REV`: only the conversions, of this checkout and of the git revision REV (a temporary worktree),
interleaved, each tree's own code: the same file, the same settings, side by side.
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

from _revs import CHECK_TREE, revision_trees, tree_env

ROOT = Path(__file__).resolve().parents[1]
FORMATS = ("parquet", "arrow")
LAYOUTS = ("samples", "table")

# The conversion children set malloc as kemp-preprocess does (kemp_data.io.memory; a tree without it: as it was).
_KEEP_FREED = """
try:
    from kemp_data.io.memory import keep_freed_memory
except ImportError:
    pass
else:
    keep_freed_memory()
"""

_CONVERT = _KEEP_FREED + r"""
import json, os, sys, time
from kemp_data.conversion import ConversionOptions, convert_womd
from kemp_data.vectorize.config import VectorizeConfig
warm, out, fmt, layout, targets, src = sys.argv[2:8]
config = VectorizeConfig.for_dataset("womd", targets=targets)
opts = ConversionOptions(fmt=fmt, map_layout=layout, overwrite=True)
convert_womd([warm], out + "-warm", config, opts)
cpu = wall = float("inf")
for _ in range(3):
    c, t = time.process_time(), time.perf_counter()
    s = convert_womd([src], out, config, opts)
    cpu, wall = min(cpu, time.process_time() - c), min(wall, time.perf_counter() - t)
m = json.load(open(os.path.join(out, "manifest.json")))
print(json.dumps({"cpu": cpu, "wall": wall, "scenarios": s.scenarios, "samples": s.samples,
                  "samples_bytes": sum(x["bytes"] for x in m["shards"]),
                  "maps_bytes": sum(x.get("maps_bytes", 0) for x in m["shards"]),
                  "tracks_bytes": sum(x["tracks_bytes"] for x in m["shards"]),
                  "segments": sum(x.get("maps_rows", 0) for x in m["shards"])}))
"""

_READ = r"""
import json, sys, time
from kemp_data.shards.reader import iter_batches
folder = sys.argv[2]
def read():
    return sum(len(b["track_id"]) for b in iter_batches(folder, 256))
read()
best, n = float("inf"), 0
for _ in range(3):
    c = time.process_time()
    n = read()
    best = min(best, time.process_time() - c)
out = {"iter_batches": {"cpu": best, "samples": n}}
try:
    from kemp_model.data import ShardDataset
except ImportError:  # no torch
    print(json.dumps(out)); raise SystemExit
ds = ShardDataset([folder], 32, shuffle=True, seed=0, max_map_segments=64)
def epoch(e):
    ds.set_epoch(e)
    return sum(len(b["hist_xy"]) for b in ds)
epoch(0)
best = float("inf")
for e in range(1, 4):
    c = time.process_time()
    n = epoch(e)
    best = min(best, time.process_time() - c)
out["loader"] = {"cpu": best, "samples": n}
print(json.dumps(out))
"""

_WRITERS = _KEEP_FREED + r"""
import collections, io, json, sys, time
from pathlib import Path
import pyarrow as pa, pyarrow.parquet as pq
from kemp_data.conversion import ConversionOptions, convert_womd
from kemp_data.shards.writer import ZSTD_LEVEL, _float_encodings
from kemp_data.vectorize.config import VectorizeConfig
warm, out, src = sys.argv[2:5]
acc = collections.Counter()
write_table = pq.ParquetWriter.write_table
def timed(self, table, *a, **k):
    c = time.process_time()
    r = write_table(self, table, *a, **k)
    meta = table.schema.metadata or {}
    name = meta.get(b"kemp_table", b"samples").decode()  # (the tracks tables: "scenario-tracks")
    acc[name] += time.process_time() - c
    return r
pq.ParquetWriter.write_table = timed
opts = ConversionOptions(map_layout="table", overwrite=True)
config = VectorizeConfig.for_dataset("womd")
convert_womd([warm], out + "-warm", config, opts)
best = None
for _ in range(3):
    acc.clear()
    c = time.process_time()
    n = convert_womd([src], out, config, opts).scenarios
    total = time.process_time() - c
    if best is None or total < best["total"]:
        best = {"total": total, **acc}
pq.ParquetWriter.write_table = write_table
per = {k: 1e3 * v / n for k, v in best.items()}
def cost(table, **kw):
    args = dict(compression="zstd", compression_level=ZSTD_LEVEL, write_statistics=False, write_page_checksum=True,
                use_dictionary=["scenario_id"] if "scenario_id" in table.schema.names else False,
                column_encoding=_float_encodings(table.schema), row_group_size=1 << 30)
    args.update(kw)
    if args["compression"] != "zstd":
        args.pop("compression_level")
    t = float("inf")
    for _ in range(5):
        buf = io.BytesIO()
        c = time.process_time()
        pq.write_table(table, buf, **args)
        t = min(t, time.process_time() - c)
    return {"ms": 1e3 * t / n, "kB": len(buf.getvalue()) / n / 1e3}
maps = pq.read_table(sorted(Path(out, "maps").glob("*.parquet"))[0])
columns = {name: cost(maps.select([name])) for name in maps.schema.names}
xy = maps.column("xy").combine_chunks().flatten().flatten()
flat = pa.table({"xy": pa.FixedSizeListArray.from_arrays(xy, maps.schema.field("xy").type.list_size * 2)})
columns["xy as a flat (40,) list"] = cost(flat, column_encoding={"xy.list.element": "BYTE_STREAM_SPLIT"})
columns["xy, uncompressed"] = cost(maps.select(["xy"]), compression="none")
settings = {"kemp's": {}, "data page version 2.0": {"data_page_version": "2.0"},
            "8 MB pages": {"data_page_size": 8 << 20}, "no page checksums": {"write_page_checksum": False},
            "write batches of 65,536": {"write_batch_size": 65536}}
tables = {sub: pq.read_table(sorted(Path(out, sub).glob("*.parquet"))[0]) for sub in ("samples", "maps", "tracks")}
by_setting: dict = {label: {} for label in settings}
for _ in range(3):  # interleaved rounds, best of all
    for label, kw in settings.items():
        for sub, t in tables.items():
            r = cost(t, **kw)
            if sub not in by_setting[label] or r["ms"] < by_setting[label][sub]["ms"]:
                by_setting[label][sub] = r
# The default layout's samples table (map arrays in every sample): what its nested lists' levels cost, against
# the same values as flat lists (one level: what Parquet would write without the shape in the type).
convert_womd([src], out + "-samples", config, ConversionOptions(overwrite=True))
per_sample = pq.read_table(sorted(Path(out + "-samples", "samples").glob("*.parquet"))[0])
def flattened(table, names):
    cols, fields = [], []
    for field, col in zip(table.schema, table.columns):
        if field.name in names and pa.types.is_fixed_size_list(field.type.value_type):
            values, size = col.combine_chunks(), 1
            while pa.types.is_fixed_size_list(values.type):
                size *= values.type.list_size
                values = values.flatten()
            col = pa.FixedSizeListArray.from_arrays(values, size)
            field = pa.field(field.name, pa.list_(pa.field("element", values.type, nullable=False), size),
                             nullable=False)
        cols.append(col)
        fields.append(field)
    return pa.Table.from_arrays(cols, schema=pa.schema(fields))
arrays = [f.name for f in per_sample.schema if pa.types.is_fixed_size_list(f.type)]
variants = {"as written (nested lists, the shape in the type)": per_sample,
            "the map columns as flat lists": flattened(per_sample, {"map_xy", "map_dir", "map_valid"}),
            "every array column as a flat list": flattened(per_sample, set(arrays))}
flat_samples: dict = {}
for _ in range(3):  # interleaved rounds, best of all
    for label, table in variants.items():
        for codec in ("zstd", "none"):
            key = f"{label}, {codec}"
            r = cost(table, compression=codec, row_group_size=128)
            if key not in flat_samples or r["ms"] < flat_samples[key]["ms"]:
                flat_samples[key] = r
print(json.dumps({"write_table_ms": per, "map_columns": columns, "settings": by_setting,
                  "flat_samples": flat_samples}))
"""

# Where a conversion's CPU time goes, stage by stage, as the pipeline runs (kemp's own functions wrapped with a
# timer), for one format and map layout: with the format's default codec and with none, interleaved, best of
# --repeat + 2 rounds (5 by default).
_STAGES = _KEEP_FREED + r"""
import collections, json, sys, time
import kemp_data.conversion.worker as worker
import kemp_data.womd.adapter as adapter
import kemp_data.shards.writer as writer
import kemp_data.shards.tracks as tracks
from kemp_data.conversion import ConversionOptions, convert_womd
from kemp_data.vectorize.config import VectorizeConfig
warm, out, fmt, layout, src, rounds = sys.argv[2:8]
acc = collections.Counter()
clock = time.process_time
def wrap(owner, name, stage):
    fn = getattr(owner, name)
    def timed(*a, **k):
        c = clock()
        try:
            return fn(*a, **k)
        finally:
            acc[stage] += clock() - c
    setattr(owner, name, timed)
wrap(adapter, "decode_scenario_arrays", "decode")
wrap(adapter, "scene_from_arrays", "Scene")
wrap(worker, "vectorize_scene_table", "vectorize")
wrap(worker, "vectorize_scene", "vectorize")
wrap(writer.ShardWriter, "write", "samples writer")
wrap(writer.ShardWriter, "close", "samples writer")
wrap(tracks.TracksWriter, "write_scene", "tracks table")
wrap(tracks.TracksWriter, "close", "tracks table")
wrap(worker, "finish_shard", "outputs' CRCs, manifest")
config = VectorizeConfig.for_dataset("womd")
codecs = {"default": None, "none": "none"}
convert_womd([warm], out + "-warm", config, ConversionOptions(fmt=fmt, map_layout=layout, overwrite=True))
best = {}
for _ in range(int(rounds)):
    for label, codec in codecs.items():
        acc.clear()
        c = clock()
        n = convert_womd([src], out, config, ConversionOptions(fmt=fmt, map_layout=layout, overwrite=True,
                                                                 compression=codec)).scenarios
        total = clock() - c
        if label not in best or total < best[label]["total"]:
            stages = {k: 1e3 * v / n for k, v in acc.items()}
            stages["framing, CRC of the input, the rest"] = 1e3 * total / n - sum(stages.values())
            best[label] = {"total": total, "ms": {**stages, "total": 1e3 * total / n}}
print(json.dumps({k: v["ms"] for k, v in best.items()}))
"""


def _run(script: str, *args: str, tree: Path = ROOT) -> dict:
    """`script` in a child running `tree`'s code (its argv[1] is the tree, checked first: _revs.CHECK_TREE)."""
    proc = subprocess.run([sys.executable, "-c", CHECK_TREE + script, str(tree), *args], cwd=tree,
                          env=tree_env(tree), capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"benchmark run failed:\n{proc.stderr}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _inputs(workdir: Path, scenarios: int, targets: list[str]) -> tuple[dict[str, Path], Path]:
    from kemp_data.womd.synthetic import write_synthetic_file

    files = {}
    for t in targets:
        k = 4 if t == "all" else int(t)
        p = workdir / f"targets-{k}-{scenarios}.tfrecord"
        if not p.exists():
            write_synthetic_file(p, list(range(1000, 1000 + scenarios)), num_tracks=80, num_map_points=20_000,
                                 num_to_predict=k)
        files[t] = p
    warm = workdir / "warm.tfrecord"
    if not warm.exists():
        write_synthetic_file(warm, [1], num_tracks=80, num_map_points=20_000, num_to_predict=4)
    return files, warm


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenarios", type=int, default=64)
    ap.add_argument("--targets", nargs="+", default=["4", "8", "all"], help="per scenario: a number, or all")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--workdir", type=Path, help="keep the generated input here (default: a temporary folder)")
    ap.add_argument("--json", type=Path, help="also write the results as JSON")
    ap.add_argument("--writers-only", action="store_true", help="only the Parquet writer's breakdown")
    ap.add_argument("--rev", help="only the conversions, of this checkout and of this git revision, interleaved")
    args = ap.parse_args()
    if args.rev:
        _compare(args)
        return

    conv: dict[str, dict] = {}
    reads: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="kemp-map-layout-") as tmp_s:
        tmp = Path(tmp_s)
        workdir = args.workdir or tmp / "input"
        workdir.mkdir(parents=True, exist_ok=True)
        files, warm = _inputs(workdir, args.scenarios, args.targets)
        writers = _run(_WRITERS, str(warm), str(tmp / "writers"), str(files[args.targets[0]]))
        stages = {f"{fmt}/{layout}": _run(_STAGES, str(warm), str(tmp / f"stages-{fmt}-{layout}"), fmt, layout,
                                          str(files[args.targets[0]]), str(args.repeat + 2))
                  for fmt in FORMATS for layout in LAYOUTS}
        keys = [] if args.writers_only else [(t, fmt, layout) for t in args.targets for fmt in FORMATS
                                             for layout in LAYOUTS]
        for _ in range(args.repeat if keys else 0):
            for t, fmt, layout in keys:
                key = f"{t}/{fmt}/{layout}"
                target_sel = "all" if t == "all" else "tracks_to_predict"
                r = _run(_CONVERT, str(warm), str(tmp / key.replace("/", "-")), fmt, layout, target_sel, str(files[t]))
                if key not in conv or r["cpu"] < conv[key]["cpu"]:
                    conv[key] = r
        for _ in range(args.repeat if keys else 0):  # interleaved rounds too: the best of each
            for t, fmt, layout in keys:
                key = f"{t}/{fmt}/{layout}"
                r = _run(_READ, str(tmp / key.replace("/", "-")))
                best = reads.setdefault(key, r)
                for part in r:
                    if r[part]["cpu"] < best[part]["cpu"]:
                        best[part] = r[part]

    _print_writers(writers, args.targets[0])
    _print_stages(stages, args.targets[0], args.repeat + 2)
    if args.json:
        args.json.write_text(json.dumps({"convert": conv, "read": reads, "writers": writers, "stages": stages},
                                        indent=2))
    if args.writers_only:
        return
    print()
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; {args.scenarios} realistic synthetic scenarios per row, 1 worker, best of "
          f"{args.repeat} processes x 3 conversions")
    print()
    print("| targets | samples / scenario | format | map layout | CPU ms / scenario | scenarios / CPU-s | "
          "samples / CPU-s | kB / scenario (samples + maps + tracks) | segments / scenario |")
    print("|---|---:|---|---|---:|---:|---:|---:|---:|")
    for key, r in conv.items():
        t, fmt, layout = key.split("/")
        n = r["scenarios"]
        kb = (r["samples_bytes"] + r["maps_bytes"] + r["tracks_bytes"]) / n / 1e3
        seg = f"{r['segments'] / n:.0f}" if layout == "table" else ""
        print(f"| {t} | {r['samples'] / n:.1f} | {fmt} | {layout} | {1e3 * r['cpu'] / n:.2f} | {n / r['cpu']:.0f} | "
              f"{r['samples'] / r['cpu']:.0f} | {kb:.1f} | {seg} |")
    numeric = [t for t in args.targets if t != "all"]
    if len(numeric) >= 2:
        lo, hi = numeric[0], numeric[-1]
        print()
        print(f"| format | map layout | CPU ms per extra target ({lo} -> {hi} targets) | kB per extra target |")
        print("|---|---|---:|---:|")
        for fmt in FORMATS:
            for layout in LAYOUTS:
                a, b = conv[f"{lo}/{fmt}/{layout}"], conv[f"{hi}/{fmt}/{layout}"]
                dt = (b["samples"] - a["samples"]) / a["scenarios"]  # extra targets per scenario
                ms = 1e3 * (b["cpu"] / b["scenarios"] - a["cpu"] / a["scenarios"]) / dt
                kb = ((b["samples_bytes"] + b["maps_bytes"]) / b["scenarios"]
                      - (a["samples_bytes"] + a["maps_bytes"]) / a["scenarios"]) / dt / 1e3
                print(f"| {fmt} | {layout} | {ms:.3f} | {kb:.1f} |")
    print()
    print("| targets | format | map layout | iter_batches samples / CPU-s (every column) | "
          "ShardDataset samples / CPU-s (kemp-train's columns) |")
    print("|---|---|---|---:|---:|")
    for key, r in reads.items():
        t, fmt, layout = key.split("/")
        it = r["iter_batches"]
        loader = f"{r['loader']['samples'] / r['loader']['cpu']:.0f}" if "loader" in r else "(no torch)"
        print(f"| {t} | {fmt} | {layout} | {it['samples'] / it['cpu']:.0f} | {loader} |")


def _print_writers(w: dict, targets: str) -> None:
    t = w["write_table_ms"]
    print(f"Parquet, map layout table, {targets} targets: CPU ms per scenario: conversion {t['total']:.2f}; "
          f"write_table of the samples {t.get('samples', 0):.2f}, the map table {t.get('maps', 0):.2f}, the tracks "
          f"table {t.get('scenario-tracks', 0):.2f}")
    print()
    print("| map table column, written alone | ms / scenario | kB / scenario |")
    print("|---|---:|---:|")
    for name, r in w["map_columns"].items():
        print(f"| {name} | {r['ms']:.3f} | {r['kB']:.1f} |")
    print()
    print("| Parquet writer settings, each table written alone | samples: ms (kB) / scenario | maps | tracks |")
    print("|---|---:|---:|---:|")
    for label, r in w["settings"].items():
        cells = " | ".join(f"{r[sub]['ms']:.3f} ({r[sub]['kB']:.1f})" for sub in ("samples", "maps", "tracks"))
        print(f"| {label} | {cells} |")
    print()
    print("| the default layout's samples table, written alone (Parquet, kemp's options) | ms / scenario "
          "| kB / scenario |")
    print("|---|---:|---:|")
    for label, r in w.get("flat_samples", {}).items():
        print(f"| {label} | {r['ms']:.3f} | {r['kB']:.1f} |")


def _compare(args: argparse.Namespace) -> None:
    """--rev: the conversion rows of this checkout and of args.rev, interleaved round by round."""
    conv: dict[tuple[str, str], dict] = {}
    with revision_trees(args.rev, "kemp-map-layout-rev-") as (tmp, trees):
        workdir = args.workdir or tmp / "input"
        workdir.mkdir(parents=True, exist_ok=True)
        files, warm = _inputs(workdir, args.scenarios, args.targets)
        for _ in range(args.repeat):
            for t in args.targets:
                for fmt in FORMATS:
                    for layout in LAYOUTS:
                        for name, tree in trees.items():
                            key = (name, f"{t}/{fmt}/{layout}")
                            out = tmp / "out" / f"{name.replace(' ', '-')}-{t}-{fmt}-{layout}"
                            r = _run(_CONVERT, str(warm), str(out), fmt, layout,
                                     "all" if t == "all" else "tracks_to_predict", str(files[t]), tree=tree)
                            best_wall = min(r["wall"], conv[key]["best_wall"]) if key in conv else r["wall"]
                            if key not in conv or r["cpu"] < conv[key]["cpu"]:
                                conv[key] = r
                            conv[key]["best_wall"] = best_wall  # the least wall time of any round
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; {args.scenarios} realistic synthetic scenarios per row, 1 worker, best of "
          f"{args.repeat} processes x 3 conversions, the trees interleaved")
    print()
    print("| targets | format | map layout | tree | CPU ms / scenario | scenarios / CPU-s | wall ms / scenario | "
          "scenarios / s | kB / scenario |")
    print("|---|---|---|---|---:|---:|---:|---:|---:|")
    for (name, key), r in sorted(conv.items(), key=lambda kv: (kv[0][1], kv[0][0] != "this checkout")):
        t, fmt, layout = key.split("/")
        n = r["scenarios"]
        kb = (r["samples_bytes"] + r["maps_bytes"] + r["tracks_bytes"]) / n / 1e3
        print(f"| {t} | {fmt} | {layout} | {name} | {1e3 * r['cpu'] / n:.2f} | {n / r['cpu']:.0f} | "
              f"{1e3 * r['best_wall'] / n:.2f} | {n / r['best_wall']:.0f} | {kb:.1f} |")
    if args.json:
        args.json.write_text(json.dumps({"compare": {f"{k[0]}: {k[1]}": v for k, v in conv.items()}}, indent=2))


def _print_stages(stages: dict, targets: str, rounds: int) -> None:
    names = list(next(iter(stages.values()))["default"])
    print()
    print(f"Where a conversion's CPU time goes ({targets} targets, ms per scenario, best of {rounds}; the format's "
          "default codec, and none):")
    print()
    print("| shards | map layout | codec | " + " | ".join(names) + " |")
    print("|---|---|---|" + "---:|" * len(names))
    for key, by_codec in stages.items():
        fmt, layout = key.split("/")
        for label, ms in by_codec.items():
            print(f"| {fmt} | {layout} | {label} | " + " | ".join(f"{ms.get(n, 0):.3f}" for n in names) + " |")


if __name__ == "__main__":
    main()
