"""Benchmark: `kemp-preprocess womd` at scale: throughput vs workers, the Ray path, memory over a long run.

    python bench/bench_womd_parallel.py [--files 12] [--per-file 16] [--long-files 120] [--big-copies 3]
                                        [--workers 1 2] [--no-ray] [--workdir DIR] [--json FILE]

Generates realistic synthetic WOMD files (80 tracks x 91 steps, ~20,000 map points, 4 targets per scenario;
`kemp_data.womd.synthetic`); the main set is `--long-files` hard links to them under new names (distinct
inputs, as long a run as wanted). Each configuration runs the real CLI in a fresh process twice: timed
alone (the wall times), then while a sampler reads the resident memory (VmRSS) and CPU time of every
process of its tree from /proc every 100 ms (the sampler's own CPU would slow a run that uses every core):

  - the main set with 1, 2, ... local worker processes (whole files as tasks);
  - one large file (the generated files concatenated): whole with 1 worker, and cut into shards of record
    spans (`--records-per-shard`) with 1 and 2 workers;
  - the main set on Ray on this machine (a local instance started by the command: its start-up included);
  - memory over each run: peak RSS of any worker in the first and in the last third of the run.

Every run's shards are checked byte for byte against the one-worker run. CPU time is that of the whole
process tree, so CPU-seconds per scenario is the per-core cost including the parallel overheads (process
start-up, numba cache loading, Ray's daemons). Linux only (/proc). Prints a table; --json
writes the numbers.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGE = os.sysconf("SC_PAGE_SIZE")
TICK = os.sysconf("SC_CLK_TCK")


def _generate(workdir: Path, files: int, per_file: int, name: str = "bench") -> list[Path]:
    from kemp_data.womd.synthetic import write_synthetic_file

    paths = []
    for i in range(files):
        p = workdir / f"{name}.tfrecord-{i:05d}-of-{files:05d}"
        if not p.exists():
            write_synthetic_file(p, list(range(5000 + i * per_file, 5000 + (i + 1) * per_file)), num_tracks=80,
                                 num_map_points=20_000, num_to_predict=4)
        paths.append(p)
    return paths


def _tree(root: int) -> dict[int, tuple[str, int, float, int]]:
    """pid -> (command line, RSS bytes, CPU seconds so far, parent pid) for `root` and all its descendants."""
    children: dict[int, list[int]] = {}
    info: dict[int, tuple[str, int, float, int]] = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                stat = f.read()
            fields = stat.rsplit(")", 1)[1].split()
            ppid = int(fields[1])
            rss = int(fields[21]) * PAGE
            cpu = (int(fields[11]) + int(fields[12])) / TICK
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(d))
        info[int(d)] = (cmd, rss, cpu, ppid)
    out, todo = {}, [root]
    while todo:
        pid = todo.pop()
        if pid in info:
            out[pid] = info[pid]
        todo.extend(children.get(pid, []))
    return out


class Sampler(threading.Thread):
    """Samples RSS and CPU time of a process tree; keeps (time, pid, role, rss) rows and each pid's last CPU."""

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True)
        self.pid, self.rows, self.stop = pid, [], threading.Event()
        self.cpu: dict[int, float] = {}
        self.t0 = time.perf_counter()

    def run(self) -> None:
        while not self.stop.is_set():
            now = time.perf_counter() - self.t0
            tree = _tree(self.pid)
            for pid, (cmd, rss, cpu, ppid) in tree.items():
                self.cpu[pid] = max(cpu, self.cpu.get(pid, 0.0))
                parent_cmd = tree.get(ppid, ("",))[0]
                if pid == self.pid:
                    role = "driver"
                elif cmd.startswith("ray::") or ("forkserver" in parent_cmd and ppid != self.pid):
                    role = "worker"  # a Ray worker process, or a child of the fork server (a pool worker)
                else:
                    role = "other"  # the fork server, the resource tracker, Ray's daemons
                self.rows.append((now, pid, role, rss))
            time.sleep(0.1)


def _run(files: list[Path], out: Path, *args: str) -> dict:
    """One configuration, twice: timed alone (wall time), then again under the /proc sampler (CPU, memory).
    The sampler costs CPU itself, which would slow a run that uses every core."""
    cmd = [sys.executable, "-m", "kemp_cli.preprocess", "womd", *map(str, files), "--out", str(out), "--overwrite",
           "-q", *args]
    t = time.perf_counter()
    subprocess.run(cmd, check=True, capture_output=True)
    timed = time.perf_counter() - t
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sampler = Sampler(proc.pid)
    sampler.start()
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t
    sampler.stop.set()
    sampler.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {stderr}")
    # CPU of every process of the tree as last sampled from /proc (the final <= 100 ms of each is missed):
    # getrusage would miss the workers, which the fork server reaps, not us.
    cpu = sum(sampler.cpu.values())
    scenarios = json.loads((out / "manifest.json").read_text())["totals"]["scenarios"]
    by_pid: dict[int, tuple[str, int]] = {}
    total_by_time: dict[float, int] = {}
    for now, pid, role, rss in sampler.rows:
        by_pid[pid] = (role, max(rss, by_pid.get(pid, (role, 0))[1]))
        total_by_time[now] = total_by_time.get(now, 0) + rss
    workers = [rss for role, rss in by_pid.values() if role == "worker" and by_pid]
    return {"wall_s": timed, "wall_sampled_s": wall, "cpu_s": cpu, "scenarios": scenarios, "rows": sampler.rows,
            "driver_peak_mb": by_pid.get(proc.pid, ("", 0))[1] / 2**20,
            "worker_peak_mb": max(workers) / 2**20 if workers else 0.0,
            "tree_peak_mb": max(total_by_time.values()) / 2**20 if total_by_time else 0.0, "stdout": stdout}


def _same(a: Path, b: Path) -> bool:
    names = sorted(p.name for p in a.iterdir() if not p.name.startswith("."))
    return names == sorted(p.name for p in b.iterdir() if not p.name.startswith(".")) and all(
        filecmp.cmp(a / n, b / n, shallow=False) for n in names)


def _thirds(rows: list, pid_role: str = "worker") -> tuple[float, float]:
    """Peak RSS (MB) of any worker in the first and in the last third of the run."""
    times = [r[0] for r in rows if r[2] == pid_role]
    if not times:
        return 0.0, 0.0
    t0, t1 = min(times), max(times)
    third = (t1 - t0) / 3
    first = [r[3] for r in rows if r[2] == pid_role and r[0] <= t0 + third]
    last = [r[3] for r in rows if r[2] == pid_role and r[0] >= t1 - third]
    return max(first) / 2**20, max(last) / 2**20


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--files", type=int, default=12)
    ap.add_argument("--per-file", type=int, default=16)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--long-files", type=int, default=360,
                    help="files of the main set (hard links to the generated files, under new names)")
    ap.add_argument("--big-copies", type=int, default=3, help="copies of the generated files in the one big file")
    ap.add_argument("--workdir", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()

    tmp = args.workdir or Path(tempfile.mkdtemp(prefix="kemp-bench-par-"))
    tmp.mkdir(parents=True, exist_ok=True)
    files = _generate(tmp, args.files, args.per_file)
    raw = sum(f.stat().st_size for f in files)
    subprocess.run([sys.executable, "-m", "kemp_cli.preprocess", "womd", str(files[0]), "--out", str(tmp / "warm"),
                    "--overwrite", "-q"], check=True)  # numba caches compiled before any timing

    load = os.getloadavg()
    print(f"# machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python "
          f"{platform.python_version()}; load average before: {load[0]:.2f}")
    print(f"# data: {len(files)} generated files x {args.per_file} scenarios = {len(files) * args.per_file} "
          f"scenarios, {raw / 1e6:.0f} MB\n")
    print("| run | wall s | scenarios/s | speed-up | CPU-s per scenario (whole tree) | peak RSS per worker MB "
          "| peak RSS all processes MB | output = 1 worker |")
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    results: dict[str, dict] = {}

    def row(name: str, r: dict, base: float | None, same: bool | str) -> None:
        rate = r["scenarios"] / r["wall_s"]
        speed = f"{rate / base:.2f}x" if base else "1.00x"
        worker = r["worker_peak_mb"] or r["driver_peak_mb"]
        print(f"| {name} | {r['wall_s']:.2f} | {rate:.1f} | {speed} | {r['cpu_s'] / r['scenarios'] * 1000:.1f} ms "
              f"| {worker:.0f} | {r['tree_peak_mb']:.0f} | {same} |", flush=True)
        results[name] = {k: v for k, v in r.items() if k not in ("rows", "stdout")}

    # The main set: hard links to the generated files under new names, distinct inputs of realistic content,
    # as long a run as asked for without generating (or storing) more data.
    long_dir = tmp / "long"
    long_dir.mkdir(exist_ok=True)
    long_files = []
    for i in range(args.long_files):
        link = long_dir / f"long.tfrecord-{i:05d}-of-{args.long_files:05d}"
        if not link.exists():
            os.link(files[i % len(files)], link)
        long_files.append(link)
    long_bytes = sum(f.stat().st_size for f in long_files)

    base_rate = None
    thirds = {}
    for w in args.workers:
        out = tmp / f"out-w{w}"
        r = _run(long_files, out, "--workers", str(w))
        same = True if w == args.workers[0] else _same(tmp / f"out-w{args.workers[0]}", out)
        row(f"{args.long_files} files, local, {w} worker(s)", r, base_rate, same)
        thirds[w] = (*_thirds(r["rows"]), r)
        if base_rate is None:
            base_rate = r["scenarios"] / r["wall_s"]

    # One large file (the generated files concatenated: TFRecords concatenate), shared through record spans.
    big = tmp / "big.tfrecord"
    if not big.exists():
        with open(big, "wb") as f:
            for src in files * args.big_copies:
                f.write(src.read_bytes())
    r1 = _run([big], tmp / "big-w1", "--workers", "1")
    row("one file, 1 worker", r1, None, True)
    cut = ("--records-per-shard", str(args.per_file * 4))
    r1c = _run([big], tmp / "big-w1-cut", "--workers", "1", *cut)
    row(f"one file cut into shards of {cut[1]} records, 1 worker", r1c, r1["scenarios"] / r1["wall_s"], True)
    r2 = _run([big], tmp / "big-w2-cut", "--workers", "2", *cut)
    row(f"one file cut into shards of {cut[1]} records, 2 workers", r2, r1["scenarios"] / r1["wall_s"],
        _same(tmp / "big-w1-cut", tmp / "big-w2-cut"))

    if not args.no_ray:
        try:
            import ray  # noqa: F401
        except ImportError:
            print("| Ray | skipped: Ray is not installed (pip install 'kemp[ray]') |")
        else:
            r = _run(long_files, tmp / "out-ray", "--workers", "2", "--executor", "ray")
            row(f"{args.long_files} files, Ray (local instance, 2 CPUs; its start-up included)", r, base_rate,
                _same(tmp / f"out-w{args.workers[0]}", tmp / "out-ray"))

    print(f"\nmain set: {len(long_files)} files, {thirds[args.workers[0]][2]['scenarios']} scenarios, "
          f"{long_bytes / 1e9:.2f} GB")
    for w, (first, last, r) in thirds.items():
        print(f"memory over the run with {w} worker(s) ({r['wall_s']:.0f} s): peak worker RSS {first:.0f} MB in the "
              f"first third, {last:.0f} MB in the last third; driver peak {r['driver_peak_mb']:.0f} MB")
        results[f"thirds_w{w}_mb"] = {"first": first, "last": last}

    one = results.get(f"{args.long_files} files, local, 1 worker(s)")
    two = results.get(f"{args.long_files} files, local, 2 worker(s)")
    if one:
        per_core = one["scenarios"] / one["cpu_s"]
        # Efficiency from CPU per scenario (1 worker / 2 workers): wall-time ratios on a shared VM swing with
        # other load and with the write-back of the output, CPU time much less.
        eff = (one["cpu_s"] / one["scenarios"]) / (two["cpu_s"] / two["scenarios"]) if two else 1.0
        womd_scenarios, womd_bytes = 574_000, 730e9
        secs = womd_scenarios / (64 * per_core * min(eff, 1.0))
        print(f"\nestimate for full WOMD ({womd_scenarios:,} scenarios, ~730 GB) on a 64-core machine with 64 "
              f"workers: {per_core:.0f} scenarios per CPU-second (1 worker, whole process) x 64 x {min(eff, 1.0):.2f} "
              f"(2-worker CPU efficiency here) = {secs / 60:.1f} min if CPU-bound; that needs "
              f"{womd_bytes / secs / 1e9:.1f} GB/s of input, so with less read bandwidth the disk or network is the "
              f"limit (at 1 GB/s: {womd_bytes / 1e9 / 60:.1f} min; at 3 GB/s: {womd_bytes / 3e9 / 60:.1f} min)")
        results["estimate_64_core_min"] = secs / 60
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    if args.workdir is None:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
