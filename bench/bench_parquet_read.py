"""Benchmark: streaming a Parquet file with pyarrow's default pre-buffering and without (kemp_data.io.parquet).

    python bench/bench_parquet_read.py [--scenarios 44100] [--rounds 3] [--workdir DIR] [--json FILE]

Writes a WOMD predictions file as users write them (one row per mode: scenario_id, track_id, score, x and y
lists of 16 points; 4.5 objects per scenario, 6 modes, row groups of 200,000 rows, zstd: what
`bench_womd_score.py` writes), then, each in a fresh process, the two settings interleaved round by round:

  - ``iter_batches`` over x and y (batches of 65,536 rows, as the predictions reader streams them): the most
    Arrow memory live at once (`pa.total_allocated_bytes`, sampled at every batch), what is still live after
    the last batch, and the seconds;
  - `read_predictions` (kemp-score's reader) with its files opened either way: the process's peak RSS
    (VmHWM) above what it had after its imports, and the seconds.

``pre_buffer=True`` is `pq.ParquetFile`'s default; kemp opens every file with `open_parquet`
(``pre_buffer=False``). Median of --rounds.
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

import numpy as np

MODES, POINTS, OBJECTS_PER_SCENARIO = 6, 16, 4.5

CHILD = r"""
import json, sys, time
import pyarrow as pa
import pyarrow.parquet as pq
import kemp_metrics.io.womd.predictions as P

def hwm_mb():
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")) / 1024

path, what, pre_buffer = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
if what == "iter_batches":
    before = pa.total_allocated_bytes()
    t = time.perf_counter()
    pf = pq.ParquetFile(path, pre_buffer=pre_buffer)
    most = 0
    for batch in pf.iter_batches(batch_size=65_536, columns=["x", "y"]):
        most = max(most, pa.total_allocated_bytes() - before)
        del batch
    seconds = time.perf_counter() - t
    out = {"most_mb": most / 1e6, "after_mb": (pa.total_allocated_bytes() - before) / 1e6, "s": seconds}
else:
    P.open_parquet = lambda source, **kw: pq.ParquetFile(source, pre_buffer=pre_buffer, **kw)
    base = hwm_mb()
    t = time.perf_counter()
    preds = P.read_predictions(path)
    out = {"peak_above_imports_mb": hwm_mb() - base, "s": time.perf_counter() - t, "units": preds.num_units}
print(json.dumps(out))
"""


def write_predictions(path: Path, num_scenarios: int) -> int:
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(0)
    per = rng.poisson(OBJECTS_PER_SCENARIO - 1, num_scenarios) + 1
    units = int(per.sum())
    sid = np.repeat(np.arange(num_scenarios, dtype=np.int32), per)
    tid = np.concatenate([np.arange(n, dtype=np.int64) for n in per])
    traj = rng.normal(0, 30, (units * MODES, POINTS, 2)).astype(np.float32)
    offsets = pa.array(np.arange(0, POINTS * units * MODES + 1, POINTS, dtype=np.int32))
    table = pa.table({
        "scenario_id": pa.DictionaryArray.from_arrays(pa.array(np.repeat(sid, MODES)),
                                                      pa.array([f"{i:016x}" for i in range(num_scenarios)])),
        "track_id": pa.array(np.repeat(tid, MODES)),
        "score": pa.array(rng.random(units * MODES).astype(np.float32)),
        "x": pa.ListArray.from_arrays(offsets, pa.array(traj[..., 0].ravel())),
        "y": pa.ListArray.from_arrays(offsets, pa.array(traj[..., 1].ravel())),
        "mode": pa.array(np.tile(np.arange(MODES, dtype=np.int8), units)),
    })
    pq.write_table(table, path, row_group_size=200_000, compression="zstd")
    return units


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", type=int, default=44_100)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--workdir", type=Path, default=Path.home() / ".cache" / "kemp" / "bench-parquet-read")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    args.workdir.mkdir(parents=True, exist_ok=True)
    path = args.workdir / f"predictions-{args.scenarios}.parquet"
    if not path.exists():
        tmp = path.with_name(path.name + ".tmp")
        write_predictions(tmp, args.scenarios)
        os.replace(tmp, path)
    runs: dict[tuple[str, str], list[dict]] = {}
    for _ in range(max(1, args.rounds)):
        for what in ("iter_batches", "read_predictions"):
            for pre in ("1", "0"):
                proc = subprocess.run([sys.executable, "-c", CHILD, str(path), what, pre], capture_output=True,
                                      text=True, check=False)
                if proc.returncode:
                    raise SystemExit(f"{what} (pre_buffer={pre}) failed: {proc.stderr[-2000:]}")
                runs.setdefault((what, pre), []).append(json.loads(proc.stdout))

    def med(key: tuple[str, str], field: str) -> float:
        return statistics.median(r[field] for r in runs[key])

    rows = sorted(runs)
    print(f"{path.name}: {path.stat().st_size / 1e6:.0f} MB, {args.scenarios:,} scenarios; median of "
          f"{args.rounds} rounds, interleaved; {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}")
    print("| step | pre_buffer | Arrow memory live at most (MB) | live after the last batch (MB) | "
          "peak RSS above the imports (MB) | s |")
    print("|---|---|---:|---:|---:|---:|")
    for what, pre in sorted(rows, key=lambda k: (k[0], k[1] == "0")):
        key = (what, pre)
        setting = "True (pyarrow's default)" if pre == "1" else "False (`open_parquet`)"
        if what == "iter_batches":
            cells = [f"{med(key, 'most_mb'):.0f}", f"{med(key, 'after_mb'):.0f}", ""]
        else:
            cells = ["", "", f"{med(key, 'peak_above_imports_mb'):.0f}"]
        print(" | ".join(["", f"`{what}`", setting, *cells, f"{med(key, 's'):.2f}", ""]).strip())
    if args.json:
        args.json.write_text(json.dumps({"file_mb": path.stat().st_size / 1e6, "scenarios": args.scenarios,
                                         "runs": {f"{w} pre_buffer={p == '1'}": r for (w, p), r in runs.items()}},
                                        indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
