"""Benchmark: WOMD parsing and conversion throughput, shard size and peak memory, side by side.

    python bench/bench_womd_convert.py [--scenarios 64] [--files 2] [--workdir DIR] [--json FILE] [--real FILE]

Generates realistic synthetic scenarios (80 tracks x 91 steps, ~20,000 map points at 0.5 m in ~210 features,
~1 MB each, like the real WOMD scenario: 83 tracks, 20,000 points, 254 features, 0.95 MB) with kemp's own
generator, then measures on the same files, one process, one core, as CPU seconds of this
process (the per-core cost; wall time is shown too, but other processes on the machine disturb it):
  - framing only: TFRecord read + both CRC-32C checks (MB/s)
  - protobuf parse: `Scenario.FromString` (upb) of every record, no field access (MB/s): the yardstick; every
    row also gives its throughput as a multiple of this one ("x parse")
  - kemp numba decode: wire bytes -> Scene arrays (MB/s, scenarios/s), and -> validated Scene
  - naive extraction: protobuf parse + per-field attribute access into lists, as MTR/ScenarioNet do
  - end to end: kemp-preprocess (numba decoder with Parquet shards and with `--format arrow`, interleaved; the
    protobuf decoder), scenarios/s and samples/s
  - end to end on the real WOMD scenario of shared/data repeated --scenarios times (Parquet and Arrow shards)
  - where the end-to-end time goes, per scenario (framing, decode, Scene, vectorize, shard, tracks table), for
    Parquet and for Arrow shards
  - bytes on disk per sample, shard bytes / raw TFRecord bytes (Parquet and Arrow shards, tracks included)
  - peak RSS of a conversion of 1, 2 and 4 files in a fresh process (memory flat in the number of files)
  - the load average at the start and end of the timed part (other processes share the cores)
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
REAL_SCENARIO = ROOT.parent / "shared" / "data" / "womd" / "motion_data_one_scenario.tfrecord"


def _generate(workdir: Path, scenarios: int, files: int) -> list[Path]:
    from kemp_data.womd.synthetic import write_synthetic_file

    paths = []
    per = max(1, scenarios // files)
    for i in range(files):
        p = workdir / f"bench.tfrecord-{i:05d}-of-{files:05d}"
        if not p.exists():
            write_synthetic_file(p, list(range(1000 + i * per, 1000 + (i + 1) * per)), num_tracks=80,
                                 num_map_points=20_000, num_to_predict=4)
        paths.append(p)
    return paths


def _timeit(fn, repeat: int = 3) -> tuple[float, float]:
    """(Best wall seconds, best CPU seconds of this process) over `repeat` runs, each minimum on its own. CPU
    time is the per-core cost and is far less disturbed than wall time when other processes share the
    machine (it still rises when a process on the sibling hyperthread competes for the core)."""
    wall, cpu = float("inf"), float("inf")
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = min(wall, time.perf_counter() - t), min(cpu, time.process_time() - c)
    return wall, cpu


def _breakdown(files: list[Path], out: Path, fmt: str, repeat: int = 2) -> dict[str, float]:
    """CPU ms per scenario of each step of a conversion to `fmt` shards, run as the pipeline runs them (one
    scene at a time, one shard and one tracks table per file); the best of `repeat` runs."""
    from kemp_data.io.tfrecord import ReadStats, read_tfrecord
    from kemp_data.shards.manifest import samples_file, tracks_file
    from kemp_data.shards.tracks import TracksWriter
    from kemp_data.shards.writer import ShardWriter
    from kemp_data.vectorize.config import VectorizeConfig
    from kemp_data.vectorize.sample import vectorize_scene
    from kemp_data.womd._wire import decode_scenario_arrays
    from kemp_data.womd.adapter import looks_like_tf_example, scene_from_arrays

    config = VectorizeConfig.for_dataset("womd")
    clock = time.process_time
    out.mkdir(parents=True, exist_ok=True)
    best: dict[str, float] = {}
    for _ in range(repeat):
        acc = dict.fromkeys(("framing", "decode", "Scene", "vectorize", "shard", "tracks table"), 0.0)
        n = 0
        start = clock()
        for i, f in enumerate(files):
            name, tname = samples_file(i, len(files), fmt), tracks_file(i, len(files), fmt)
            (out / name).parent.mkdir(exist_ok=True)
            (out / tname).parent.mkdir(exist_ok=True)
            with ShardWriter(out / name, config, fmt) as shard, TracksWriter(out / tname) as tw:
                records = iter(read_tfrecord(f, stats=ReadStats()))
                while True:
                    c0 = clock()
                    rec = next(records, None)
                    c1 = clock()
                    acc["framing"] += c1 - c0
                    if rec is None:
                        break
                    looks_like_tf_example(rec.payload)
                    arrays = decode_scenario_arrays(rec.payload)
                    c2 = clock()
                    scene = scene_from_arrays(arrays)
                    c3 = clock()
                    batch, _ = vectorize_scene(scene, config)
                    c4 = clock()
                    shard.write(batch)
                    c5 = clock()
                    tw.write_scene(scene)
                    c6 = clock()
                    acc["decode"] += c2 - c1
                    acc["Scene"] += c3 - c2
                    acc["vectorize"] += c4 - c3
                    acc["shard"] += c5 - c4
                    acc["tracks table"] += c6 - c5
                    n += 1
                c7 = clock()
            acc["tracks table"] += clock() - c7  # closing: the tracks table's last flush (and the shard's footer)
        acc["total"] = clock() - start
        per = {k: 1e3 * v / n for k, v in acc.items()}
        if not best or per["total"] < best["total"]:
            best = per
    return best


def _real_rows(real: Path, n: int, workdir: Path, tmp: Path) -> dict[str, tuple[float, float, int, int]]:
    """End to end on a real scenario repeated n times (both shard formats, interleaved, best of 3): name ->
    (wall s, CPU s, samples, scenarios). Empty where the file is absent."""
    from kemp_data.conversion import ConversionOptions, convert_womd
    from kemp_data.io.tfrecord import encode_record, read_tfrecord

    if not real.exists():
        print(f"(no real scenario at {real}: its rows are left out)")
        return {}
    payload = next(iter(read_tfrecord(real))).payload
    path = workdir / f"real-x{n}.tfrecord"
    if not path.exists():
        path.write_bytes(encode_record(payload) * n)
    best: dict[str, tuple[float, float, int, int]] = {}
    for _ in range(3):
        for fmt in ("parquet", "arrow"):
            t, c = time.perf_counter(), time.process_time()
            summary = convert_womd([path], tmp / "real", options=ConversionOptions(overwrite=True, fmt=fmt))
            wall, cpu = time.perf_counter() - t, time.process_time() - c
            name = f"end to end, real scenario x{n}, {fmt}"
            if name not in best or cpu < best[name][1]:
                best[name] = (wall, cpu, summary.samples, summary.scenarios)
    return best


def _naive_extract(msg) -> dict:
    tracks = []
    for tr in msg.tracks:
        tracks.append([[s.center_x, s.center_y, s.center_z, s.length, s.width, s.height, s.heading,
                        s.velocity_x, s.velocity_y, s.valid] for s in tr.states])
    polylines = []
    for f in msg.map_features:
        kind = f.WhichOneof("feature_data")
        data = getattr(f, kind)
        if kind in ("lane", "road_line", "road_edge"):
            polylines.append([[p.x, p.y, p.z] for p in data.polyline])
        elif kind == "stop_sign":
            polylines.append([[data.position.x, data.position.y, data.position.z]])
        else:
            polylines.append([[p.x, p.y, p.z] for p in data.polygon])
    lights = [[(ls.lane, ls.state, ls.stop_point.x, ls.stop_point.y) for ls in d.lane_states]
              for d in msg.dynamic_map_states]
    return {"tracks": tracks, "polylines": polylines, "lights": lights}


def _peak_rss_convert(files: list[Path], out: Path) -> tuple[float, float]:
    """Run a conversion in a fresh process; return (peak RSS MB, seconds)."""
    # VmHWM of the new process image: ru_maxrss would include the parent's RSS inherited through fork.
    code = (
        "import time; from kemp_data.conversion import ConversionOptions, convert_womd; t=time.perf_counter(); "
        f"convert_womd({[str(f) for f in files]!r}, {str(out)!r}, options=ConversionOptions(overwrite=True)); "
        "dt=time.perf_counter()-t; "
        "hwm=[ln for ln in open('/proc/self/status') if ln.startswith('VmHWM')][0].split()[1]; "
        "print(int(hwm) / 1024, dt)"
    )
    res = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    rss, secs = res.stdout.split()
    return float(rss), float(secs)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenarios", type=int, default=64)
    ap.add_argument("--files", type=int, default=2)
    ap.add_argument("--workdir", type=Path, default=None, help="keep generated data here (default: temp)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    ap.add_argument("--real", type=Path, default=REAL_SCENARIO,
                    help="a real WOMD file: its first scenario, repeated --scenarios times, is converted too "
                         "(skipped where absent; default: the shared sample)")
    args = ap.parse_args()

    from kemp_data.conversion import ConversionOptions, convert_womd
    from kemp_data.io.tfrecord import read_tfrecord
    from kemp_data.womd._wire import decode_scenario_arrays
    from kemp_data.womd.adapter import decode_scenario
    from kemp_data.womd.proto import parse_scenario

    tmp = Path(tempfile.mkdtemp(prefix="kemp-bench-"))
    workdir = args.workdir or tmp
    workdir.mkdir(parents=True, exist_ok=True)
    t = time.perf_counter()
    files = _generate(workdir, args.scenarios, args.files)
    gen_s = time.perf_counter() - t
    raw_bytes = sum(f.stat().st_size for f in files)
    payloads = [r.payload for f in files for r in read_tfrecord(f)]
    n = len(payloads)
    mb = raw_bytes / 1e6
    decode_scenario(payloads[0])  # compile / load the numba cache outside the timings

    rows = []
    load_start = os.getloadavg()

    def row(name: str, timing: tuple[float, float], scenarios: int = n, extra: str = "") -> None:
        seconds, cpu = timing
        rows.append({"step": name, "seconds": seconds, "cpu_seconds": cpu, "MB_per_s": mb / seconds,
                     "MB_per_cpu_s": mb / cpu, "scenarios_per_s": scenarios / seconds,
                     "scenarios_per_cpu_s": scenarios / cpu, "note": extra})

    # The fast steps are timed in interleaved rounds, so that a burst of load from other processes hits them
    # alike and their ratios to the bare parse stay meaningful.
    fast = {
        "framing + CRC only": lambda: [None for f in files for _ in read_tfrecord(f)],
        "protobuf parse (upb), no field access": lambda: [parse_scenario(p) for p in payloads],
        "kemp numba decode -> arrays": lambda: [decode_scenario_arrays(p) for p in payloads],
        "kemp numba decode -> Scene (validated)": lambda: [decode_scenario(p) for p in payloads],
    }
    best = {name: (float("inf"), float("inf")) for name in fast}
    for _ in range(5):
        for name, fn in fast.items():
            wall, cpu = _timeit(fn, repeat=1)
            best[name] = (min(best[name][0], wall), min(best[name][1], cpu))
    for name in fast:
        row(name, best[name])
    parse_rate = rows[1]["scenarios_per_cpu_s"]
    row("naive: protobuf parse + attribute access", _timeit(lambda: [_naive_extract(parse_scenario(p))
                                                                       for p in payloads], repeat=1))
    row("protobuf decode -> Scene", _timeit(lambda: [decode_scenario(p, "protobuf") for p in payloads], repeat=1))

    out = tmp / "shards"
    # Load the numba caches outside the timings.
    convert_womd(files[:1], tmp / "warmup", options=ConversionOptions(overwrite=True))
    results = {}
    # (decoder, shard format): the numba decoder with the default Parquet shards and with --format arrow, timed
    # in interleaved rounds (same data, same load), then the protobuf decoder once.
    variants = {("numba", "parquet"): "end to end, kemp-preprocess --decoder numba",
                ("numba", "arrow"): "end to end, kemp-preprocess --format arrow",
                ("protobuf", "parquet"): "end to end, kemp-preprocess --decoder protobuf"}
    timing = {v: (float("inf"), float("inf")) for v in variants}
    for rounds in ([[("numba", "parquet"), ("numba", "arrow")]] * 3, [[("protobuf", "parquet")]]):
        for variant_round in rounds:
            for decoder, fmt in variant_round:
                t, c = time.perf_counter(), time.process_time()
                summary = convert_womd(files, out, options=ConversionOptions(overwrite=True, fmt=fmt), decoder=decoder)
                wall, cpu = time.perf_counter() - t, time.process_time() - c
                best_wall, best_cpu = timing[(decoder, fmt)]
                timing[(decoder, fmt)] = (min(best_wall, wall), min(best_cpu, cpu))
                results[(decoder, fmt)] = summary
                if decoder == "numba":  # the yardstick again, right after: a fair ratio under changing load
                    parse_cpu = _timeit(fast["protobuf parse (upb), no field access"], repeat=1)[1]
                    parse_rate = max(parse_rate, n / parse_cpu)
    for variant, name in variants.items():
        wall, cpu = timing[variant]
        row(name, (wall, cpu), extra=f"{results[variant].samples / cpu:.0f} samples per CPU-s")
    real = _real_rows(args.real, args.scenarios, workdir, tmp)
    for name, (wall, cpu, samples, k) in real.items():
        rows.append({"step": name, "seconds": wall, "cpu_seconds": cpu, "MB_per_s": float("nan"),
                     "MB_per_cpu_s": float("nan"), "scenarios_per_s": k / wall, "scenarios_per_cpu_s": k / cpu,
                     "note": f"{samples / cpu:.0f} samples per CPU-s"})
    breakdown = {fmt: _breakdown(files, tmp / f"breakdown-{fmt}", fmt, repeat=3) for fmt in ("parquet", "arrow")}
    load_end = os.getloadavg()
    parse_row = rows[1]  # its best CPU time over all rounds, those between the end-to-end runs included
    parse_row["cpu_seconds"] = n / parse_rate
    parse_row["MB_per_cpu_s"], parse_row["scenarios_per_cpu_s"] = mb * parse_rate / n, parse_rate
    for r in rows:
        r["x_parse"] = r["scenarios_per_cpu_s"] / parse_rate
    sizes = {}
    for fmt in ("parquet", "arrow"):
        s = results[("numba", fmt)]
        sizes[fmt] = {"raw_tfrecord_bytes": raw_bytes, "shard_bytes": s.bytes_written, "samples": s.samples,
                      "bytes_per_sample": s.bytes_written / max(1, s.samples),
                      "shard_to_raw": s.bytes_written / raw_bytes}
    size = sizes["parquet"]

    mem = []
    for k in (1, 2, 4):
        subset = (files * 4)[:k] if k <= len(files) else None
        if subset is None:  # more files than generated: copy the files under new names
            subset = []
            for j in range(k):
                p = workdir / f"memcopy-{j:05d}.tfrecord"
                if not p.exists():
                    shutil.copy(files[j % len(files)], p)
                subset.append(p)
        rss, secs = _peak_rss_convert(subset, tmp / f"mem{k}")  # secs: wall time, for the table
        mem.append({"files": k, "peak_rss_mb": rss, "seconds": secs})

    info = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or 'cpu'}",
            "python": platform.python_version(), "scenarios": n, "files": len(files),
            "raw_mb": round(mb, 1), "mean_scenario_kb": round(raw_bytes / n / 1e3, 1), "generate_s": round(gen_s, 1)}
    info["load_average_start"] = [round(v, 2) for v in load_start]
    info["load_average_end"] = [round(v, 2) for v in load_end]
    print(f"# WOMD conversion benchmark: {info}")
    print(f"load average (1, 5, 15 min) at start {load_start[0]:.2f} {load_start[1]:.2f} {load_start[2]:.2f}, "
          f"at end {load_end[0]:.2f} {load_end[1]:.2f} {load_end[2]:.2f} (other processes share these "
          f"{os.cpu_count()} cores)")
    print(f"{'step':48s} {'wall s':>8s} {'CPU s':>8s} {'MB/CPU-s':>9s} {'scen/s':>8s} {'scen/CPU-s':>10s} "
          f"{'x parse':>8s}  note")
    for r in rows:
        print(f"{r['step']:48s} {r['seconds']:8.3f} {r['cpu_seconds']:8.3f} {r['MB_per_cpu_s']:9.1f} "
              f"{r['scenarios_per_s']:8.1f} {r['scenarios_per_cpu_s']:10.1f} {r['x_parse']:8.2f}  {r['note']}")
    e2e = next(r for r in rows if r["step"].endswith("--decoder numba"))
    dec = next(r for r in rows if r["step"] == "kemp numba decode -> arrays")
    print(f"\nend to end / bare protobuf parse = {e2e['x_parse']:.2f}; numba decode / bare protobuf parse = "
          f"{dec['x_parse']:.2f} (throughput ratios, per CPU-second)")
    for fmt, steps in breakdown.items():
        print(f"where the end-to-end CPU time goes with {fmt} shards, ms per scenario (pipeline order, best of 3): "
              + ", ".join(f"{k} {v:.2f}" for k, v in steps.items()))
    print()
    for fmt, sz in sizes.items():
        print(f"shards ({fmt} + tracks tables): {sz['shard_bytes']:,} bytes for {sz['samples']} samples = "
              f"{sz['bytes_per_sample'] / 1e3:.1f} kB/sample; shard/raw = {sz['shard_to_raw']:.3f}")
    print("peak RSS of a fresh conversion process:")
    for m in mem:
        print(f"  {m['files']} file(s): {m['peak_rss_mb']:.0f} MB ({m['seconds']:.1f} s)")
    if args.json:
        args.json.write_text(json.dumps({"info": info, "rows": rows, "size": size, "memory": mem,
                                         "sizes": sizes,
                                         "breakdown_ms_per_scenario": breakdown}, indent=2))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
