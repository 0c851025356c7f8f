"""Benchmark: scoring WOMD predictions, whole process, kemp-score vs the usual official path, side by side.

    python bench/bench_womd_score.py [--workdir DIR] [--files 4,15,38,150] [--official-max-files N] [--json FILE]
    python bench/bench_womd_score.py --rev REV [--files 7] [--repeat 5]   # kemp-score: this checkout against REV

Generates a synthetic validation-sized set (reused from --workdir if already there): 150 raw Scenario
TFRecord files of 294 scenarios (44,100 scenarios, like WOMD validation's 150 shards), 80 tracks x 91 steps
each, 1..8 tracks_to_predict (about 190,000 objects in all), with small maps (--map-points) so that the
set fits on disk; and for every size, the same predictions (6 modes per object) as a Parquet file and as a
leaderboard .tar.gz. Sizes are prefixes of the file list. For each size it also times a plain read of the raw
files (no parsing): the floor of any scorer of them, the disk's rate where they do not fit in the page cache.

Then, for each size, each path runs in a fresh process (wall time, peak RSS), its input files read once
just before so that every path starts with them in the page cache:
  - kemp library: `score_womd(parquet, raw files)` in `python -c`, timed inside too;
  - kemp CLI: `kemp-score parquet --ground-truth FILES --json out.json`;
  - kemp CLI on the submission (the same input files as the official path);
  - official: tools/official_womd/score_official.py in the official venv (tf.data + official protos + the
    op, one global op call), only up to the size whose projected peak memory fits in this machine.
Peak memory: the RSS of the largest process of the tree (wait4 and the samples) and the sampled sum of the
tree's PSS (kemp's decode workers and their fork server included; PSS, so that the pages the workers share
with the fork server they were forked from count once); CPU: user + system time of the whole tree (this process is
the tree's subreaper on Linux, so descendants the command leaves to exit after it, such as the fork server
and, through it, the workers, are waited for and counted too). Each measurement is the fastest of
--repeat runs, the paths interleaved round by round (this host's speed drifts within minutes). The kemp and
official numbers are compared (max |difference| per metric).

With --rev REV, only kemp-score on the first size, this checkout against the git revision REV (a temporary
worktree), each tree's own code, interleaved: the best, median and range of --repeat runs each.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
from _revs import CHECK_TREE, revision_trees, tree_env

ROOT = Path(__file__).resolve().parents[1]
PER_FILE = 294  # scenarios per file: 44,100 in 150 files, like WOMD validation
NUM_FILES = 150
NUM_BASES = 256
MODES = 6
OBJECTS_PER_SCENARIO = 190_000 / 44_000
OFFICIAL_VENV = ROOT / ".cache" / "womd-official-venv"


# ------------------------------------------------------------------------------------------------
# Data
# ------------------------------------------------------------------------------------------------
def _scenario_id(i: int) -> str:
    return f"{i:016x}"  # 16 hex characters, like WOMD ids


def generate(workdir: Path, num_files: int, tracks: int, map_points: int) -> None:
    """The first num_files raw files (+ the base scenarios' GT futures), cached in workdir."""
    from kemp_data.io.tfrecord import write_tfrecord
    from kemp_data.shards.tracks import ScenarioTracks
    from kemp_data.womd import decode_scenario
    from kemp_data.womd.synthetic import make_scenario

    params = {"per_file": PER_FILE, "num_files": NUM_FILES, "tracks": tracks, "map_points": map_points,
              "bases": NUM_BASES, "version": 2}
    raw = workdir / "raw"
    meta_path = workdir / "params.json"
    if not (meta_path.exists() and json.loads(meta_path.read_text()) == params):
        for old in workdir.glob("*"):
            shutil.rmtree(old) if old.is_dir() else old.unlink()
    raw.mkdir(parents=True, exist_ok=True)
    paths = [raw / f"validation.tfrecord-{f:05d}-of-{NUM_FILES:05d}" for f in range(num_files)]
    if all(p.exists() for p in paths):
        return
    t = time.perf_counter()
    rng = np.random.default_rng(0)
    # 1..8 targets per scenario, about 4.3 on average (190,000 objects in 44,000 scenarios).
    targets = 1 + rng.binomial(7, (OBJECTS_PER_SCENARIO - 1) / 7, size=NUM_BASES)
    base_of = rng.integers(0, NUM_BASES, size=NUM_FILES * PER_FILE)
    bases, futures = [], {}
    for b in range(NUM_BASES):
        sc = make_scenario(10_000 + b, num_tracks=tracks, num_map_points=map_points,
                           scenario_id=f"base{b:012d}", num_to_predict=int(targets[b]))
        payload = sc.SerializeToString()
        st = ScenarioTracks.from_scene(decode_scenario(payload))
        rows = st.tracks_to_predict
        futures[b] = (st.track_id[rows].astype(np.int64), st.states[rows][:, 15::5, :2].astype(np.float32))
        bases.append(payload)
    for f, path in enumerate(paths):
        if path.exists():
            continue

        def records(f: int = f):
            for i in range(f * PER_FILE, (f + 1) * PER_FILE):
                b = int(base_of[i])
                # Same-length id swap in the serialized bytes: field 5 (tag 0x2a), 16 bytes.
                yield bases[b].replace(b"\x2a\x10" + f"base{b:012d}".encode(),
                                       b"\x2a\x10" + _scenario_id(i).encode(), 1)

        tmp = path.with_name(path.name + ".tmp")
        write_tfrecord(tmp, records(), overwrite=True)
        os.replace(tmp, path)
    np.savez(workdir / "futures.npz", base_of=base_of,
             **{f"{k}_{b}": v for b, arrs in futures.items() for k, v in zip(("ids", "xy"), arrs, strict=True)})
    meta_path.write_text(json.dumps(params))
    print(f"generated {num_files} files ({num_files * PER_FILE} scenarios) in {time.perf_counter() - t:.0f} s",
          flush=True)


def write_predictions(workdir: Path, num_scenarios: int, seed: int = 1) -> tuple[Path, int]:
    """The predictions of the first num_scenarios scenarios as Parquet (16 points, 6 modes per object)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = workdir / f"preds-{num_scenarios}.parquet"
    z = np.load(workdir / "futures.npz")
    base_of = z["base_of"][:num_scenarios]
    ids = [z[f"ids_{b}"] for b in range(NUM_BASES)]
    xy = [z[f"xy_{b}"] for b in range(NUM_BASES)]
    counts = np.array([len(ids[b]) for b in base_of])
    if path.exists():
        return path, int(counts.sum())
    rng = np.random.default_rng(seed)
    sid = np.repeat(np.arange(num_scenarios), counts)
    tid = np.concatenate([ids[b] for b in base_of])
    fut = np.concatenate([xy[b] for b in base_of])  # (U, 16, 2)
    u = len(tid)
    # Mode 0 near the GT, the others wider; errors grow with time like a model's.
    scale = np.r_[0.3, np.full(MODES - 1, 2.0)][None, :, None, None]
    noise = rng.normal(0, 1, (u, MODES, 16, 2)).cumsum(axis=2) * scale / 4
    traj = (fut[:, None] + noise).astype(np.float32)  # (U, K, 16, 2)
    scores = np.sort(rng.random((u, MODES)).astype(np.float32), axis=1)[:, ::-1]
    n = u * MODES
    offsets = pa.array(np.arange(0, 16 * n + 1, 16, dtype=np.int32))
    table = pa.table({
        "scenario_id": pa.DictionaryArray.from_arrays(
            pa.array(np.repeat(sid, MODES).astype(np.int32)),
            pa.array([_scenario_id(i) for i in range(num_scenarios)])),
        "track_id": pa.array(np.repeat(tid, MODES)),
        "score": pa.array(scores.ravel()),
        "x": pa.ListArray.from_arrays(offsets, pa.array(traj[..., 0].ravel())),
        "y": pa.ListArray.from_arrays(offsets, pa.array(traj[..., 1].ravel())),
        "mode": pa.array(np.tile(np.arange(MODES, dtype=np.int8), u)),
    })
    pq.write_table(table, path, row_group_size=200_000, compression="zstd")
    return path, u


def write_submission(workdir: Path, parquet: Path, num_scenarios: int) -> Path:
    from kemp_metrics.io.womd.predictions import read_predictions
    from kemp_metrics.io.womd.submission import SubmissionMetadata
    from kemp_metrics.io.womd.submission import write_submission as write

    out = workdir / f"submission-{num_scenarios}.tar.gz"
    if not out.exists():
        meta = SubmissionMetadata(account_name="bench@example.org", unique_method_name="bench",
                                  authors=("kemp",), affiliation="kemp", uses_lidar_data=False,
                                  uses_camera_data=False, uses_public_model_pretraining=False,
                                  num_model_parameters="0")
        write(read_predictions(parquet), out, meta)
    return out


# ------------------------------------------------------------------------------------------------
# Measuring a process
# ------------------------------------------------------------------------------------------------
SUBREAPER = {"on": False}


def become_subreaper() -> bool:
    """Linux: orphaned descendants of the commands are re-parented to this process (PR_SET_CHILD_SUBREAPER), so
    that `run_measured` waits for them and counts their CPU time (main calls it once)."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        SUBREAPER["on"] = libc.prctl(36, 1, 0, 0, 0) == 0  # PR_SET_CHILD_SUBREAPER
    return SUBREAPER["on"]


def _reap_orphans() -> None:
    """Wait for every descendant re-parented to this process (a command's fork server exits once it is gone)."""
    while True:
        try:
            os.waitpid(-1, 0)
        except ChildProcessError:
            return


def _kb(path: str, field: str) -> int:
    with open(path) as f:
        for line in f:
            if line.startswith(field):
                return int(line.split()[1])
    return 0


_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def _sample_processes(root: int, seen: dict[int, dict], t0: float) -> None:
    """Each process of the tree under `root`: its role, when it was first seen (s after t0) and its CPU so far
    (user + system, sampled: the last ~50 ms of each is missed; the exact total is `run_measured`'s cpu_s)."""
    stack = [root]
    while stack:
        p = stack.pop()
        try:
            fields = open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()
            cmd = open(f"/proc/{p}/cmdline").read().replace("\0", " ")
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    stack.extend(int(c) for c in f.read().split())
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        ppid = int(fields[1])
        parent_role = seen.get(ppid, {}).get("role")
        role = ("main" if p == root else "worker" if parent_role == "fork server" or "multiprocessing.spawn" in cmd
                else "fork server" if "multiprocessing.forkserver" in cmd
                else "resource tracker" if "resource_tracker" in cmd else "other")
        rec = seen.setdefault(p, {"role": role, "started_s": time.perf_counter() - t0, "peak_rss_mb": 0.0})
        rec["cpu_s"] = (int(fields[11]) + int(fields[12])) / _TCK
        rec["peak_rss_mb"] = max(rec["peak_rss_mb"], _kb(f"/proc/{p}/status", "VmHWM:") / 1024)  # as last sampled


def _tree_memory_mb(pid: int) -> tuple[float, float]:
    """(the memory of the tree under pid: its processes' summed PSS, so that the pages a fork server shares
    with its workers count once; its largest process's RSS), MB."""
    total, largest, stack = 0, 0, [pid]
    while stack:
        p = stack.pop()
        try:
            largest = max(largest, _kb(f"/proc/{p}/status", "VmRSS:"))
            total += _kb(f"/proc/{p}/smaps_rollup", "Pss:")
            for task in os.listdir(f"/proc/{p}/task"):
                with open(f"/proc/{p}/task/{task}/children") as f:
                    stack.extend(int(c) for c in f.read().split())
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
    return total / 1024, largest / 1024


def run_measured(cmd: list[str], env: dict | None = None, timeout_s: float = 1800, cwd: Path | None = None) -> dict:
    """Run cmd: wall seconds, the exact peak RSS of the largest process of its tree (wait4), and the peak of
    the summed PSS of the tree sampled every 50 ms (kemp's decode workers run beside the main process)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True, cwd=cwd)
    peak = {"tree": 0.0, "largest": 0.0}
    processes: dict[int, dict] = {}
    done = threading.Event()

    def sample() -> None:
        while not done.wait(0.05):
            tree, largest = _tree_memory_mb(proc.pid)
            peak["tree"], peak["largest"] = max(peak["tree"], tree), max(peak["largest"], largest)
            _sample_processes(proc.pid, processes, t)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    chunks = {"out": [], "err": []}

    def drain(stream, key: str) -> None:
        for line in stream:
            chunks[key].append(line)

    readers = [threading.Thread(target=drain, args=(proc.stdout, "out"), daemon=True),
               threading.Thread(target=drain, args=(proc.stderr, "err"), daemon=True)]
    for r in readers:
        r.start()
    deadline = time.monotonic() + timeout_s
    status, usage = None, None
    while status is None:
        pid, st, ru = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            status, usage = st, ru
            break
        if time.monotonic() > deadline:
            proc.kill()
            os.wait4(proc.pid, 0)
            done.set()
            return {"error": f"timed out after {timeout_s} s"}
        time.sleep(0.02)
    wall = time.perf_counter() - t
    proc.returncode = os.waitstatus_to_exitcode(status)
    done.set()
    for r in readers:
        r.join()
    sampler.join()
    if SUBREAPER["on"]:
        _reap_orphans()
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    else:
        cpu = usage.ru_utime + usage.ru_stime
    peak_mb = max(usage.ru_maxrss / 1024, peak["largest"])
    return {"wall_s": wall, "cpu_s": cpu, "returncode": proc.returncode,
            "stdout": "".join(chunks["out"]), "stderr": "".join(chunks["err"])[-4000:],
            "peak_rss_mb": peak_mb, "tree_pss_mb": max(peak["tree"], peak_mb),
            "processes": sorted(processes.values(), key=lambda r: r["started_s"]),
            "load_before": os.getloadavg()[0]}


Path_ = tuple[list[str], list[str], dict | None, Path | None]  # a command, its inputs, environment, working folder


def best_of(repeat: int, paths: dict[str, Path_]) -> dict[str, dict]:
    """For each path (name: (command, its inputs, its environment, its working folder)), the fastest of
    ``repeat`` runs, the paths interleaved round by round so that this host's drift hits them alike (inputs
    warmed before each run); the peak RSS is the largest of all runs, and every run's wall time is kept."""
    runs: dict[str, list[dict]] = {name: [] for name in paths}
    for _ in range(max(1, repeat)):
        for name, (cmd, inputs, env, cwd) in paths.items():
            warm(inputs)
            runs[name].append(_check(run_measured(cmd, env=env, cwd=cwd), name))
    out = {}
    for name, rs in runs.items():
        best = dict(min(rs, key=lambda r: r["wall_s"]))
        best["peak_rss_mb"] = max(r["peak_rss_mb"] for r in rs)
        best["tree_pss_mb"] = max(r["tree_pss_mb"] for r in rs)
        best["runs"] = len(rs)
        best["walls_s"] = [r["wall_s"] for r in rs]
        best["role_peak_rss_mb"] = {role: max((p["peak_rss_mb"] for r in rs for p in r["processes"]
                                               if p["role"] == role), default=None) for role in ("main", "worker")}
        out[name] = best
    return out


LIBRARY_CHILD = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from kemp_metrics.score.womd import score_womd
t1 = time.perf_counter()
result = score_womd(sys.argv[1], sys.argv[2:], workers=None)
t2 = time.perf_counter()
vec = {k: v.tolist() for k, v in result.metrics.official_vectors().items()}
print(json.dumps({"import_s": t1 - t0, "score_womd_s": t2 - t1, "units": result.evaluation.num_units,
                  "vectors": vec, "self_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "workers_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024}))
"""

def warm(paths: list[str]) -> None:
    """Read the inputs once, so every path starts with them in the page cache (no path pays the disk)."""
    for p in paths:
        with open(p, "rb") as f:
            while f.read(16 * 2**20):
                pass


def read_only(repeat: int, paths: list[str]) -> dict:
    """The floor of any scorer of raw files: the fastest of ``repeat`` plain reads of them (16 MB chunks, one
    process, no parsing; the first also warms the page cache, as `warm` does before the other paths). Where the
    files fit in the page cache this is its rate; where they do not (the validation-size set on a small
    machine) it is the disk's."""
    best = float("inf")
    size = sum(os.path.getsize(p) for p in paths)
    for _ in range(max(1, repeat)):
        t = time.perf_counter()
        warm(paths)
        best = min(best, time.perf_counter() - t)
    return {"wall_s": best, "gb_per_s": size / best / 1e9, "bytes": size}


def _check(rec: dict, what: str) -> dict:
    if "error" in rec or rec.get("returncode"):
        raise SystemExit(f"{what} failed: {rec.get('error') or rec['stderr']}")
    return rec


# kemp-score as its console script runs it, from inside a tree (bench/_revs.py): argv[1] the tree, the rest its
# arguments.
REV_CHILD = CHECK_TREE + ("from kemp_cli.score import main as command; sys.argv = ['kemp-score', *sys.argv[2:]]; "
                          "command()")


def compare_rev(args: argparse.Namespace, nf: int) -> None:
    """--rev: kemp-score of this checkout and of the revision on the first size, interleaved round by round
    (each tree's own code; a first, untimed run each compiles or loads its kernels)."""
    raw = sorted((args.workdir / "raw").glob("validation.tfrecord-*"))
    files = [str(p) for p in raw[:nf]]
    parquet, units = write_predictions(args.workdir, nf * PER_FILE)
    with revision_trees(args.rev, "kemp-score-rev-") as (work, trees):
        def cmd(tree: Path) -> Path_:
            argv = [str(parquet), "-q", "--json", str(work / "out.json"), "-g", *files]
            return [sys.executable, "-c", REV_CHILD, str(tree), *argv], [*files, str(parquet)], tree_env(tree), tree

        paths = {name: cmd(tree) for name, tree in trees.items()}
        best_of(1, paths)  # the first run of each tree (a new worktree compiles its kernels)
        best = best_of(args.repeat, paths)
    print(f"kemp-score of {nf * PER_FILE:,} scenarios ({units:,} objects), {args.repeat} rounds interleaved; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print("| tree | best s | median s | range s | peak RSS, main process (MB) | peak RSS, largest worker (MB) |")
    print("|---|---:|---:|---:|---:|---:|")
    memory = {name: rec["role_peak_rss_mb"] for name, rec in best.items()}
    for name, rec in best.items():
        walls, mb = rec["walls_s"], memory[name]
        print(f"| {name} | {min(walls):.2f} | {statistics.median(walls):.2f} | {min(walls):.2f}-{max(walls):.2f} | "
              f"{_mb(mb['main'])} | {_mb(mb['worker'])} |")
    if args.json:
        args.json.write_text(json.dumps({"rev": args.rev, "scenarios": nf * PER_FILE,
                                         "walls_s": {name: rec["walls_s"] for name, rec in best.items()},
                                         "peak_rss_mb": memory}, indent=2))


def _mb(value: float | None) -> str:
    return "" if value is None else f"{value:.0f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workdir", type=Path, default=ROOT / ".cache" / "bench_womd_score")
    ap.add_argument("--files", default="4,15,38,150",
                    help="sizes as numbers of raw files of 294 scenarios (150 = 44,100 scenarios)")
    ap.add_argument("--tracks", type=int, default=80)
    ap.add_argument("--map-points", type=int, default=1000)
    ap.add_argument("--official-max-files", type=int, default=None,
                    help="largest size (files) for the official path [default: what fits in memory]")
    ap.add_argument("--official-venv", type=Path, default=Path(os.environ.get("KEMP_WOMD_OFFICIAL_VENV",
                                                                              OFFICIAL_VENV)))
    ap.add_argument("--repeat", type=int, default=2, help="runs per measurement; the fastest is kept")
    ap.add_argument("--json", type=Path, help="write all measurements here")
    ap.add_argument("--rev", help="only kemp-score, of this checkout and of this git revision, interleaved, on the "
                                  "first size")
    args = ap.parse_args(argv)
    become_subreaper()  # the CPU time of every process a command starts, its fork server's workers included
    sizes = sorted(int(s) for s in args.files.split(","))
    args.workdir.mkdir(parents=True, exist_ok=True)
    if os.getloadavg()[0] > 0.5:
        print(f"warning: load average {os.getloadavg()[0]:.1f} before the start: other jobs share the CPUs, "
              f"timings will be noisy", flush=True)
    t_start = time.perf_counter()
    generate(args.workdir, sizes[-1] if not args.rev else sizes[0], args.tracks, args.map_points)
    if args.rev:
        compare_rev(args, sizes[0])
        return 0
    raw = sorted((args.workdir / "raw").glob("validation.tfrecord-*"))
    official_python = args.official_venv / "bin" / "python"
    have_official = official_python.exists()
    mem_total_mb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**20
    kemp_score = str(Path(sys.executable).with_name("kemp-score"))
    rows, official_mb_per_scenario = [], None
    for nf in sizes:
        files = [str(p) for p in raw[:nf]]
        ns = nf * PER_FILE
        parquet, units = write_predictions(args.workdir, ns)
        row = {"files": nf, "scenarios": ns, "objects": units, "trajectories": units * MODES}
        row["read_only"] = read_only(args.repeat, files)
        keys = ("wall_s", "cpu_s", "peak_rss_mb", "tree_pss_mb", "load_before", "runs", "walls_s", "processes")
        out_json = args.workdir / "kemp.json"
        inputs = [*files, str(parquet)]
        paths: dict[str, Path_] = {
            "kemp library": ([sys.executable, "-c", LIBRARY_CHILD, str(parquet), *files], inputs, None, None),
            "kemp-score": ([kemp_score, str(parquet), "-q", "--json", str(out_json), "-g", *files], inputs, None,
                           None)}
        fits = official_mb_per_scenario is None or official_mb_per_scenario * ns < 0.7 * mem_total_mb
        run_official = have_official and fits and (args.official_max_files is None or nf <= args.official_max_files)
        out = args.workdir / "official.json"
        if run_official:
            sub = write_submission(args.workdir, parquet, ns)
            paths["kemp-score on the submission"] = ([kemp_score, str(sub), "-q", "-g", *files], [*files, str(sub)],
                                                     None, None)
            paths["official"] = ([str(official_python), str(ROOT / "tools/official_womd/score_official.py"),
                                  "--submission", str(sub), "--output", str(out), *files], [*files, str(sub)],
                                 {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}, None)
        best = best_of(args.repeat, paths)
        rec = best["kemp library"]
        row["kemp_library"] = {**{k: rec[k] for k in keys}, **json.loads(rec["stdout"])}
        row["kemp_cli"] = {k: best["kemp-score"][k] for k in keys}
        if run_official:
            row["kemp_cli_submission"] = {k: best["kemp-score on the submission"][k] for k in keys}
            rec = best["official"]
            official = json.loads(out.read_text())
            row["official"] = {k: rec[k] for k in keys}
            row["official"]["phases_s"] = official["timings_s"]
            official_mb_per_scenario = rec["peak_rss_mb"] / ns
            mine = row["kemp_library"]["vectors"]
            row["max_abs_diff"] = {k: float(np.max(np.abs(np.array(mine[k]) - np.array(official[k]))))
                                   for k in mine}
            row["speedup_library"] = rec["wall_s"] / row["kemp_library"]["wall_s"]
            row["speedup_cli"] = rec["wall_s"] / row["kemp_cli"]["wall_s"]
            row["speedup_cli_submission"] = rec["wall_s"] / row["kemp_cli_submission"]["wall_s"]
        else:
            row["official"] = None
            row["official_skipped"] = ("no official venv" if not have_official else
                                       f"projected peak {official_mb_per_scenario * ns / 1024:.0f} GB "
                                       f"> 70% of {mem_total_mb / 1024:.0f} GB" if not fits else "--official-max-files")
        rows.append(row)
        print(_row_line(row), flush=True)
    print()
    print(format_table(rows))
    info = {"machine": machine(), "rows": rows, "total_s": time.perf_counter() - t_start,
            "params": {"tracks": args.tracks, "map_points": args.map_points, "per_file": PER_FILE,
                       "modes": MODES}}
    print(f"\nmachine: {info['machine']['cpu']}, {info['machine']['cores']} cores, "
          f"{info['machine']['memory_gb']:.0f} GB; whole benchmark {info['total_s']:.0f} s")
    if args.json:
        args.json.write_text(json.dumps(info, indent=2))
    return 0


def machine() -> dict:
    cpu = platform.processor()
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        cpu = next((ln.split(":", 1)[1].strip() for ln in lscpu.splitlines() if ln.startswith("Model name")), cpu)
    except OSError:
        pass
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "memory_gb": os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30}


def _row_line(row: dict) -> str:
    lib, cli = row["kemp_library"], row["kemp_cli"]
    s = (f"{row['scenarios']:>6} scenarios {row['objects']:>7} objects: kemp library {lib['wall_s']:.1f} s "
         f"({lib['tree_pss_mb']:.0f} MB), kemp-score {cli['wall_s']:.1f} s ({cli['tree_pss_mb']:.0f} MB)")
    if row["official"]:
        o = row["official"]
        s += (f", official {o['wall_s']:.1f} s ({o['peak_rss_mb']:.0f} MB) -> x{row['speedup_cli']:.1f}; "
              f"max diff {max(row['max_abs_diff'].values()):.1e}")
    else:
        s += f", official not run ({row['official_skipped']})"
    return s + "\n  kemp-score's processes (started at s, CPU s, sampled): " + processes_line(cli)


def processes_line(rec: dict) -> str:
    """The processes of one run: role (started at, CPU)."""
    return ", ".join(f"{p['role']} ({p['started_s']:.2f}, {p['cpu_s']:.2f})" for p in rec.get("processes", []))


def format_table(rows: list[dict]) -> str:
    head = ("| scenarios | objects | path | wall (s) | CPU (s) | peak RSS, largest process (MB) "
            "| peak memory, all processes (MB, PSS) | speed-up vs official (wall) |")
    lines = [head, "|" + "---|" * 8]

    def add(row: dict, name: str, rec: dict | None, speedup: float | None) -> None:
        if rec is None:
            return
        lines.append(f"| {row['scenarios']:,} | {row['objects']:,} | {name} | {rec['wall_s']:.1f} | "
                     f"{rec['cpu_s']:.1f} | {rec['peak_rss_mb']:.0f} | {rec['tree_pss_mb']:.0f} | "
                     f"{'' if speedup is None else f'{speedup:.1f}x'} |")

    for row in rows:
        r = row["read_only"]
        lines.append(f"| {row['scenarios']:,} | {row['objects']:,} | read the raw files only "
                     f"({r['bytes'] / 1e9:.1f} GB at {r['gb_per_s']:.2f} GB/s) | {r['wall_s']:.1f} | | | | |")
        add(row, "kemp library (Parquet)", row["kemp_library"], row.get("speedup_library"))
        add(row, "kemp-score CLI (Parquet)", row["kemp_cli"], row.get("speedup_cli"))
        add(row, "kemp-score CLI (submission .tar.gz)", row.get("kemp_cli_submission"),
            row.get("speedup_cli_submission"))
        if row["official"]:
            add(row, "official (tf.data + protos + op)", row["official"], None)
        else:
            lines.append(f"| {row['scenarios']:,} | {row['objects']:,} | official | not run: "
                         f"{row['official_skipped']} | | | | |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
