"""Benchmark: Argoverse 1 and 2 conversion throughput (sequences/s on one core) beside a pandas groupby baseline.

    python bench/bench_argoverse_convert.py [--av1 400] [--av2 100] [--workdir DIR] [--json FILE]

Generates synthetic data sized like the real files with kemp's own generators and writers
(`kemp_data/av1/synthetic.py`: ~900-row CSVs, a 14,880-lane grid city map XML; `kemp_data/av2/synthetic.py`:
58-track parquets of ~2,500 rows and ~70-lane map JSONs), then measures, one process, one core:
  - kemp's reader: file -> validated arrays, and file -> Scene (AV1 also with the city map)
  - the naive baseline: pandas read + `groupby("TRACK_ID")` loop filling the per-track arrays (the loop
    the official visualizer, LaneGCN-style preprocessors and av2's own loader use), then the same Scene
  - AV1 lane lookup per sequence: the grid index against a numpy scan of every lane box and a Python loop
    over every lane
  - end to end: the whole conversion (read, Scene, vectorize, shards) as `kemp-preprocess` runs it
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def _best(fn, repeat: int = 2) -> float:
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


# ---- the baselines: what a straightforward pandas implementation does ----

def av1_pandas_scene(path: Path):
    """pd.read_csv, step indices from the sorted timestamps, then one groupby loop over the tracks."""
    import pandas as pd

    from kemp_data.av1.adapter import CATEGORY_MAP, CURRENT_INDEX, OBJECT_TYPE_MAP
    from kemp_data.av1.kinematics import derive_velocity_heading
    from kemp_data.scene import MapFeatures, Scene, Tracks

    df = pd.read_csv(path)
    times = np.sort(df["TIMESTAMP"].unique())
    step_of = {t: i for i, t in enumerate(times)}
    groups = list(df.groupby("TRACK_ID"))  # sorted by TRACK_ID, as np.unique
    a, t = len(groups), len(times)
    xy = np.zeros((a, t, 2))
    valid = np.zeros((a, t), bool)
    names, types = [], []
    for i, (tid, g) in enumerate(groups):
        steps = [step_of[x] for x in g["TIMESTAMP"].values]
        xy[i, steps, 0] = g["X"].values
        xy[i, steps, 1] = g["Y"].values
        valid[i, steps] = True
        names.append(tid)
        types.append(g["OBJECT_TYPE"].iloc[0])
    vel, head = derive_velocity_heading(xy, valid, times, CURRENT_INDEX)
    pos = np.zeros((a, t, 3))
    pos[..., :2] = xy
    tracks = Tracks(np.arange(a, dtype=np.int64), np.array([int(OBJECT_TYPE_MAP[x]) for x in types], np.int8), pos,
                    np.zeros((a, t, 3), np.float32), head, vel, valid)
    return Scene("av1", path.stem, times, CURRENT_INDEX, tracks, np.array([types.index("AGENT")], np.int32),
                 np.zeros(1, np.int8), types.index("AV") if "AV" in types else -1, np.zeros(0, np.int64),
                 MapFeatures.empty(), city=str(df["CITY_NAME"].iloc[0]), track_names=tuple(names),
                 track_source_types=tuple(types),
                 track_category=np.array([int(CATEGORY_MAP[x]) for x in types], np.int8))


def av2_pandas_scene(folder: Path):
    """pd.read_parquet, then av2's loader pattern: groupby("track_id"), per-track arrays, then the Scene."""
    import pandas as pd

    from kemp_data.av2.adapter import CURRENT_INDEX, OBJECT_TYPE_MAP
    from kemp_data.av2.map_json import read_map_json
    from kemp_data.scene import Scene, Tracks

    parquet = next(folder.glob("scenario_*.parquet"))
    df = pd.read_parquet(parquet)
    num_ts = int(df["num_timestamps"].iloc[0])
    groups = list(df.groupby("track_id"))
    a = len(groups)
    pos = np.zeros((a, num_ts, 3))
    head = np.zeros((a, num_ts), np.float32)
    vel = np.zeros((a, num_ts, 2), np.float32)
    valid = np.zeros((a, num_ts), bool)
    names, types, cats = [], [], []
    for i, (tid, g) in enumerate(groups):
        ts = g["timestep"].values
        pos[i, ts, 0] = g["position_x"].values
        pos[i, ts, 1] = g["position_y"].values
        head[i, ts] = g["heading"].values
        vel[i, ts, 0] = g["velocity_x"].values
        vel[i, ts, 1] = g["velocity_y"].values
        valid[i, ts] = True
        names.append(tid)
        types.append(g["object_type"].iloc[0])
        cats.append(int(g["object_category"].iloc[0]))
    sid = str(df["scenario_id"].iloc[0])
    start, end = float(df["start_timestamp"].iloc[0]), float(df["end_timestamp"].iloc[0])
    tracks = Tracks(np.arange(a, dtype=np.int64), np.array([int(OBJECT_TYPE_MAP[x]) for x in types], np.int8), pos,
                    np.zeros((a, num_ts, 3), np.float32), head, vel, valid)
    focal = names.index(str(df["focal_track_id"].iloc[0]))
    return Scene("av2", sid, np.linspace(start, end, num_ts) / 1e9, CURRENT_INDEX, tracks,
                 np.array([focal], np.int32), np.zeros(1, np.int8), names.index("AV") if "AV" in names else -1,
                 np.zeros(0, np.int64), read_map_json(folder / f"log_map_archive_{sid}.json"),
                 city=str(df["city"].iloc[0]), track_names=tuple(names), track_source_types=tuple(types),
                 track_category=np.array(cats, np.int8))


def _same_tracks(a, b) -> None:
    for name in ("position", "valid", "heading", "velocity", "object_type"):
        assert np.array_equal(getattr(a.tracks, name), getattr(b.tracks, name)), name
    assert a.track_names == b.track_names and list(a.tracks_to_predict) == list(b.tracks_to_predict)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--av1", type=int, default=400, help="AV1 sequences to generate")
    ap.add_argument("--av2", type=int, default=100, help="AV2 scenarios to generate")
    ap.add_argument("--workdir", type=Path, default=None, help="keep generated data here (default: temp)")
    ap.add_argument("--json", type=Path, default=None, help="also write the results as JSON")
    args = ap.parse_args()

    from kemp_data.av1 import CityMaps, parse_sequence_csv, read_av1_file
    from kemp_data.av1.synthetic import write_city_map, write_synthetic_sequences
    from kemp_data.av1.vector_map import read_vector_map
    from kemp_data.av2 import parse_scenario_parquet, read_av2_scenario
    from kemp_data.av2.synthetic import write_synthetic_split
    from kemp_data.conversion import ConversionOptions, convert_av1, convert_av2

    tmp = Path(tempfile.mkdtemp(prefix="kemp-bench-av-"))
    work = args.workdir or tmp
    av1_dir, map_dir, av2_dir = work / "av1" / "data", work / "av1" / "maps", work / "av2" / "val"
    t = time.perf_counter()
    csvs = sorted(av1_dir.glob("*.csv")) if av1_dir.is_dir() else []
    if len(csvs) != args.av1:
        shutil.rmtree(av1_dir, ignore_errors=True)
        csvs = sorted(write_synthetic_sequences(av1_dir, args.av1, seed=0, city="MIA"))
    xml = map_dir / "pruned_argoverse_MIA_10316_vector_map.xml"
    if not xml.exists():
        write_city_map(map_dir, "MIA")
    scen = sorted(p for p in av2_dir.iterdir()) if av2_dir.is_dir() else []
    if len(scen) != args.av2:
        shutil.rmtree(av2_dir, ignore_errors=True)
        scen = sorted(write_synthetic_split(av2_dir, args.av2, seed=0))
    gen_s = time.perf_counter() - t
    n1, n2 = len(csvs), len(scen)
    rows: list[dict] = []

    def row(dataset: str, step: str, seconds: float, n: int, note: str = "") -> None:
        rows.append({"dataset": dataset, "step": step, "seconds": seconds, "per_s": n / seconds, "note": note})

    # ---- AV1 ----
    _same_tracks(read_av1_file(csvs[0]), av1_pandas_scene(csvs[0]))  # the baseline builds the same scene
    row("av1", "kemp: CSV -> validated arrays", _best(lambda: [parse_sequence_csv(p) for p in csvs]), n1)
    row("av1", "kemp: CSV -> Scene (no map)", _best(lambda: [read_av1_file(p) for p in csvs]), n1)
    row("av1", "baseline: pandas groupby -> Scene", _best(lambda: [av1_pandas_scene(p) for p in csvs], 1), n1)
    t = time.perf_counter()
    vm = read_vector_map(xml)
    load_s = time.perf_counter() - t
    maps = CityMaps(map_dir)
    maps._maps["MIA"] = vm  # reuse the map loaded above
    row("av1", "kemp: CSV -> Scene (with map lanes)", _best(lambda: [read_av1_file(p, maps=maps) for p in csvs]), n1)
    rng = np.random.default_rng(0)
    boxes = [(x - 100, y - 100, x + 130, y + 130) for x, y in rng.uniform(100, 2900, (2000, 2))]
    grid_s = _best(lambda: [vm.query_box(*b) for b in boxes]) / len(boxes)
    b_all = vm.boxes

    def scan(b):
        return np.flatnonzero((b_all[:, 0] <= b[2]) & (b_all[:, 2] >= b[0]) & (b_all[:, 1] <= b[3])
                              & (b_all[:, 3] >= b[1]))

    scan_s = _best(lambda: [scan(b) for b in boxes]) / len(boxes)
    lanes = vm.lanes()
    few = boxes[:50]
    loop_s = _best(lambda: [[ln.id for ln in lanes if ln.centerline[:, 0].min() - 1.9 <= b[2] and
                             ln.centerline[:, 0].max() + 1.9 >= b[0] and ln.centerline[:, 1].min() - 1.9 <= b[3]
                             and ln.centerline[:, 1].max() + 1.9 >= b[1]] for b in few], 1) / len(few)
    assert all(np.array_equal(vm.query_box(*b), scan(b)) for b in boxes[:100])
    # The numba caches, loaded outside the timings.
    convert_av1(csvs[:5], tmp / "warm", options=ConversionOptions(overwrite=True))
    t = time.perf_counter()
    s1 = convert_av1([av1_dir], tmp / "av1-shards", options=ConversionOptions(overwrite=True))
    row("av1", "end to end: kemp-preprocess av1 (no map)", time.perf_counter() - t, n1, f"{s1.samples} samples")
    t = time.perf_counter()
    s1m = convert_av1([av1_dir], tmp / "av1-shards-map", map_dir=map_dir, options=ConversionOptions(overwrite=True))
    row("av1", "end to end: kemp-preprocess av1 --map-dir", time.perf_counter() - t, n1,
        f"incl. {load_s:.1f} s map load")

    # ---- AV2 ----
    _same_tracks(read_av2_scenario(scen[0]), av2_pandas_scene(scen[0]))
    parquets = [next(p.glob("scenario_*.parquet")) for p in scen]
    row("av2", "kemp: parquet -> validated arrays", _best(lambda: [parse_scenario_parquet(p) for p in parquets]), n2)
    row("av2", "kemp: parquet + map JSON -> Scene", _best(lambda: [read_av2_scenario(p) for p in scen]), n2)
    row("av2", "baseline: pandas groupby -> Scene", _best(lambda: [av2_pandas_scene(p) for p in scen], 1), n2,
        "same map parser")
    convert_av2(scen[:3], tmp / "warm2", options=ConversionOptions(overwrite=True))
    t = time.perf_counter()
    s2 = convert_av2([av2_dir], tmp / "av2-shards", options=ConversionOptions(overwrite=True))
    row("av2", "end to end: kemp-preprocess av2", time.perf_counter() - t, n2, f"{s2.samples} samples")

    info = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.processor() or 'cpu'}",
            "python": platform.python_version(), "av1_sequences": n1, "av2_scenarios": n2,
            "av1_mean_csv_kb": round(sum(p.stat().st_size for p in csvs) / n1 / 1e3, 1),
            "av2_mean_parquet_kb": round(sum(p.stat().st_size for p in parquets) / n2 / 1e3, 1),
            "av1_mean_rows": round(sum(len(p.read_text().splitlines()) - 1 for p in csvs) / n1),
            "av2_mean_rows": round(sum(pq.ParquetFile(p).metadata.num_rows for p in parquets) / n2),
            "av1_map_lanes": vm.num_lanes, "generate_s": round(gen_s, 1)}
    print(f"# Argoverse conversion benchmark (one process, one core): {info}")
    print(f"{'dataset':7s} {'step':44s} {'seconds':>8s} {'per s':>8s}  note")
    for r in rows:
        print(f"{r['dataset']:7s} {r['step']:44s} {r['seconds']:8.3f} {r['per_s']:8.1f}  {r['note']}")
    lookup = {"grid_us": grid_s * 1e6, "numpy_scan_us": scan_s * 1e6, "python_loop_us": loop_s * 1e6,
              "map_load_s": load_s}
    print(f"\nAV1 lane lookup per sequence ({vm.num_lanes:,} lanes): grid index {lookup['grid_us']:.0f} us, "
          f"numpy scan of every lane box {lookup['numpy_scan_us']:.0f} us, Python loop over every lane "
          f"{lookup['python_loop_us'] / 1e3:.1f} ms; XML load + index build {load_s:.2f} s (once per city)")
    print(f"shards: AV1 {s1.bytes_written / max(1, s1.samples) / 1e3:.1f} kB/sample without map, "
          f"{s1m.bytes_written / max(1, s1m.samples) / 1e3:.1f} kB/sample with; "
          f"AV2 {s2.bytes_written / max(1, s2.samples) / 1e3:.1f} kB/sample")
    if args.json:
        args.json.write_text(json.dumps({"info": info, "rows": rows, "lookup": lookup}, indent=2))
    shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
