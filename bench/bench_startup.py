"""Benchmark: what a command pays before its work starts, with numba's on-disk cache cold and warm.

    python bench/bench_startup.py [--rounds 3] [--json FILE]
    python bench/bench_startup.py --rev REV [--rounds 3]   # this checkout against REV, side by side
    python bench/bench_startup.py --compile-profile N | --timeline

Runs the main job's two commands on the bundled fixtures (`kemp-preprocess womd fixtures/womd` and
`kemp-score` of a constant-velocity predictions file) and `kemp-preprocess av2` on 4 synthetic AV2 scenarios,
each as a whole process, timed by wall clock (and `kemp-compile` on an empty cache, then each command on what
it left):

  - cold: NUMBA_CACHE_DIR is a new empty folder, so every numba kernel the command uses is compiled (a user's
    first run after installing kemp);
  - warm: the same folder again, now holding the cache the cold run wrote (every later run);
  - and, for scale, `python -c "import kemp_cli.preprocess"` (the imports alone).

The fixtures are tiny (4 scenarios), so the warm figures are almost all start-up: imports, loading the cached
kernels, and the pool. Prints one row per command with the median and range over the rounds.

Then, with the cache warm, where one process's start-up goes (`kemp-preprocess womd` of the fixtures and
`kemp-score` of them against the shards, each in-process with `--workers 1`, in a fresh interpreter, timed
step by step): `import numba`; the rest of the command's imports; the first call of a cached kernel (numba's
one-time set-up of its compilation target, which loads its implementation modules, plus one cache load); the
command itself (the other kernels' cache loads, pyarrow's first table, which imports pandas to ask whether its
input is a pandas object, and the work). And the modules imported in all, by package, and the kernels loaded.

With --compile-profile N, only what a cold cache compiles: each command's steps in one process on an empty
cache, every kernel's compile timed (numba's compile events), the N longest printed, with numba's own timing
of the two largest passes of each (type inference, native lowering; summed over a kernel's signatures).

With --timeline, each command once as a whole process on an empty cache, with its compile-ahead helper
(kemp_cli._warm): when each process compiled which kernel (numba's compile events, logged by a
sitecustomize module put first on PYTHONPATH, which imports numba at each process's start), to show how the
two cores share the compiling and where one waits on the other.

With --rev, only `kemp-preprocess womd` of the fixtures and `kemp-score` of them (the raw files as ground
truth), cold and warm, for this checkout and for the git revision REV (a temporary worktree), each run as
`python -c` from inside its tree, the two alternating round by round so that the machine's drift hits both
alike.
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
from pathlib import Path

from _revs import CHECK_TREE, REPO, revision_trees, tree_env

FIXTURES = REPO / "fixtures" / "womd"
BIN = Path(sys.executable).parent


def _timed(args: list[str], env: dict[str, str], cwd: Path | None = None) -> float:
    start = time.perf_counter()
    proc = subprocess.run(args, env=env, capture_output=True, text=True, check=False, cwd=cwd)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    return seconds


BREAKDOWN = r"""
import collections, json, sys, time
t0 = time.perf_counter()
import numba
t1 = time.perf_counter()
from numba.core.registry import CPUDispatcher
import numpy as np
if sys.argv[1] == "preprocess":
    from kemp_cli.preprocess import main
else:
    from kemp_cli.score import main
from kemp_data.scene import _non_decreasing
t2 = time.perf_counter()
_non_decreasing(np.zeros(2, np.int64))
t3 = time.perf_counter()
try:
    main(sys.argv[2:])
except SystemExit as e:
    assert not e.code, e.code
t4 = time.perf_counter()
import gc
kernels = [d for d in gc.get_objects() if isinstance(d, CPUDispatcher) and d.signatures
           and d.py_func.__module__.startswith("kemp")]
by = collections.Counter(m.split(".")[0] for m in sys.modules)
print(json.dumps({"import numba": t1 - t0, "the command's other imports": t2 - t1,
                  "first cached kernel (numba's set-up + 1 load)": t3 - t2, "the command": t4 - t3,
                  "modules": len(sys.modules), "by_package": by.most_common(6),
                  "kernels": len(kernels), "signatures": sum(len(d.signatures) for d in kernels)}))
"""


def breakdown(work: Path, shards: Path, preds: Path, env: dict[str, str], rounds: int) -> None:
    """One process's start-up, step by step, warm cache (the median over the rounds)."""
    cases = {"kemp-preprocess womd": ["preprocess", "womd", str(FIXTURES), "-q", "--workers", "1", "--out"],
             "kemp-score": ["score", str(preds), "-g", str(shards), "-q", "--workers", "1"]}
    for name, argv in cases.items():
        runs = []
        for r in range(rounds):
            extra = [str(work / f"b{r}")] if name.startswith("kemp-preprocess") else []
            out = subprocess.run([sys.executable, "-c", BREAKDOWN, *argv, *extra], env=env, capture_output=True,
                                 text=True, check=True).stdout
            runs.append(json.loads(out.strip().splitlines()[-1]))
        steps = [k for k, v in runs[0].items() if isinstance(v, float)]
        print(f"\n{name}, one process, warm cache ({runs[0]['modules']} modules imported, most from "
              f"{', '.join(f'{p} {n}' for p, n in runs[0]['by_package'])}; {runs[0]['kernels']} kemp kernels, "
              f"{runs[0]['signatures']} signatures loaded)")
        print(f"| {'step':<48} | median s |")
        print(f"|{'-' * 50}|---|")
        for k in steps:
            print(f"| {k:<48} | {statistics.median(r[k] for r in runs):8.3f} |")


# What a cold cache compiles, kernel by kernel: numba's "numba:compile" events (each a dispatcher compiling one
# signature: typing, lowering and LLVM), timed by a listener; exclusive = without the callees it compiled.
COMPILES = r"""
import json, sys, time
from pathlib import Path
from numba.core import event
records, stack = [], []
class Listener(event.Listener):
    def on_start(self, ev):
        stack.append((time.perf_counter(), []))
    def on_end(self, ev):
        start, callees = stack.pop()
        incl = time.perf_counter() - start
        fn = getattr(ev.data["dispatcher"], "py_func", None)
        name = f"{fn.__module__}.{fn.__qualname__}" if fn is not None else str(ev.data["dispatcher"])
        records.append({"kernel": name, "inclusive_s": incl, "exclusive_s": incl - sum(callees)})
        if stack:
            stack[-1][1].append(incl)
event.register("numba:compile", Listener())
work = Path(sys.argv[2])
t = time.perf_counter()
if sys.argv[1] == "preprocess":
    from kemp_data.conversion import convert_womd
    convert_womd(sorted(Path(sys.argv[3]).iterdir()), work / "shards")
else:
    from kemp_cli._warm import TASKS
    from kemp_data.womd import decode_scenario
    from kemp_data.womd.synthetic import warm_up_payload
    decode_scenario(warm_up_payload(1), "numba", tracks_only=True)
    for step in TASKS["score"](work):  # its steps (here their kernels compile as they are called)
        step()
total = time.perf_counter() - t
# numba's own timing of its compiler passes (each compile's metadata): type inference (which includes compiling
# the callees it resolves) and native lowering (LLVM IR, LLVM's optimization and machine code), per kernel
from numba.core.registry import CPUDispatcher
passes = {}
for name, module in list(sys.modules.items()):
    for value in list(vars(module).values()) if name.startswith("kemp") else ():
        if isinstance(value, CPUDispatcher) and value.py_func.__module__ == name:
            for cres in value.overloads.values():
                times = cres.metadata.get("pipeline_times", {}).get("nopython", {})
                rec = passes.setdefault(f"{name}.{value.py_func.__qualname__}", {"typing_s": 0.0, "lowering_s": 0.0})
                rec["typing_s"] += sum(v.run for k, v in times.items() if k.endswith("type_inference"))
                rec["lowering_s"] += sum(v.run for k, v in times.items() if k.endswith("lowering"))  # parfor too
print(json.dumps({"total_s": total, "compiles": records, "passes": passes}))
"""


def compile_profile(top: int) -> None:
    """Each command's steps in one fresh process on an empty cache (kemp-preprocess womd of the fixtures, with
    the wire decoder; kemp-score's: the decoder's tracks-only variant, then what _warm's "score" task runs),
    every kernel compiled, the longest first."""
    for command in ("preprocess", "score"):
        with tempfile.TemporaryDirectory(prefix="kemp-compiles-") as tmp:
            env = {**os.environ, "NUMBA_CACHE_DIR": str(Path(tmp) / "cache")}
            out = subprocess.run([sys.executable, "-c", COMPILES, command, tmp, str(FIXTURES)], env=env,
                                 capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        compiles = sorted(r["compiles"], key=lambda c: -c["exclusive_s"])
        kemp = sum(c["exclusive_s"] for c in compiles if c["kernel"].startswith("kemp"))
        print(f"\n{command}: {r['total_s']:.2f} s in all (imports and work included), {len(compiles)} compiles, "
              f"{sum(c['exclusive_s'] for c in compiles):.2f} s of them ({kemp:.2f} s in kemp's own kernels, the "
              "rest numpy functions numba compiles for them)")
        print("| kernel | exclusive s | inclusive s (with the callees it compiled) | type inference s (callees "
              "included) | native lowering s (LLVM included) |")
        print("|---|---:|---:|---:|---:|")
        for c in compiles[:top]:
            p = r["passes"].get(c["kernel"])
            split = f"{p['typing_s']:.2f} | {p['lowering_s']:.2f}" if p else " | "
            print(f"| `{c['kernel']}` | {c['exclusive_s']:.2f} | {c['inclusive_s']:.2f} | {split} |")


# Logs every numba compile of the process it starts in (each process of a command started with it first on
# PYTHONPATH): pid, wall time, start or end, the kernel; and the process's start with its command line.
TIMELINE_SITE = r"""
import os, sys, time
_log = os.environ.get("KEMP_BENCH_TIMELINE")
if _log:
    _t0 = time.time()
    from numba.core import event as _event
    _out = open(_log, "a", buffering=1)
    _out.write(f"{os.getpid()} {_t0:.4f} process {' '.join(sys.orig_argv[1:]) or sys.executable}\n")

    def _name(ev):
        fn = getattr(ev.data["dispatcher"], "py_func", None)
        return f"{fn.__module__}.{fn.__qualname__}" if fn is not None else "?"

    class _Listener(_event.Listener):
        def on_start(self, ev):
            _out.write(f"{os.getpid()} {time.time():.4f} start {_name(ev)}\n")

        def on_end(self, ev):
            _out.write(f"{os.getpid()} {time.time():.4f} end {_name(ev)}\n")

    _event.register("numba:compile", _Listener())
"""


def _write_av2(folder: Path, env: dict[str, str]) -> None:
    """4 synthetic AV2 scenarios in folder, written by a child (this bench imports no kemp module itself)."""
    _timed([sys.executable, "-c", "import sys; from kemp_data.av2.synthetic import write_synthetic_split; "
            "write_synthetic_split(sys.argv[1], 4)", str(folder)], env)


def _timeline_rows(log: Path, t0: float) -> list[dict]:
    """The log's processes, each with its top-level compiles (a kernel and the callees it compiled)."""
    procs: dict[str, dict] = {}
    for line in log.read_text().splitlines():
        pid, when, kind, rest = (line.split(" ", 3) + [""])[:4]
        proc = procs.setdefault(pid, {"argv": "", "start_s": None, "compiles": [], "stack": []})
        t = float(when) - t0
        if kind == "process":
            proc["argv"], proc["start_s"] = rest, t
        elif kind == "start":
            proc["stack"].append((rest, t))
        elif kind == "end" and proc["stack"]:
            name, begun = proc["stack"].pop()
            if not proc["stack"]:
                proc["compiles"].append({"kernel": name, "from_s": begun, "to_s": t})
    rows = []
    for pid, proc in procs.items():
        argv = proc["argv"]
        role = ("compile-ahead helper" if "kemp_cli._warm" in argv else
                "fork server" if "forkserver" in argv else
                "command" if argv.split(" ")[0].endswith(("kemp-preprocess", "kemp-score")) else f"pid {pid}")
        rows.append({"process": role, "start_s": proc["start_s"], "compiles": proc["compiles"]})
    return [r for r in rows if r["compiles"] or r["process"] in ("command", "compile-ahead helper")]


def timeline(json_path: Path | None) -> None:
    """Each command once on an empty cache, as a whole process: when each of its processes compiled what."""
    results = {}
    with tempfile.TemporaryDirectory(prefix="kemp-timeline-") as tmp:
        work = Path(tmp)
        site = work / "site"
        site.mkdir()
        (site / "sitecustomize.py").write_text(TIMELINE_SITE)
        setup = {**os.environ, "NUMBA_CACHE_DIR": str(work / "setup-cache")}
        shards, preds = work / "shards", work / "cv.parquet"
        _timed([str(BIN / "kemp-preprocess"), "womd", str(FIXTURES), "--out", str(shards), "-q"], setup)
        _timed([str(BIN / "kemp-predict"), "--baseline", "constant-velocity", str(shards), "--out", str(preds), "-q"],
               setup)
        av2 = work / "av2"
        _write_av2(av2, setup)
        commands = {"kemp-preprocess womd": [str(BIN / "kemp-preprocess"), "womd", str(FIXTURES), "--out",
                                             str(work / "out"), "-q"],
                    "kemp-score": [str(BIN / "kemp-score"), str(preds), "-g", str(FIXTURES), "-q"],
                    "kemp-preprocess av2": [str(BIN / "kemp-preprocess"), "av2", str(av2), "--out",
                                            str(work / "out-av2"), "-q"]}
        for name, args in commands.items():
            log = work / f"{name.replace(' ', '-')}.log"
            env = {**os.environ, "NUMBA_CACHE_DIR": str(work / f"cache-{name.replace(' ', '-')}"),
                   "KEMP_BENCH_TIMELINE": str(log),
                   "PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))}
            t0 = time.time()
            wall = _timed(args, env)
            results[name] = {"wall_s": wall, "processes": _timeline_rows(log, t0)}
    print(f"cold cache, the fixtures (AV2: 4 synthetic scenarios); {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} CPUs, Python {platform.python_version()}")
    for name, r in results.items():
        print(f"\n{name}: {r['wall_s']:.2f} s whole process")
        print("| process (started at s) | kernel compiled (with its callees) | from s | to s | s |")
        print("|---|---|---:|---:|---:|")
        for proc in r["processes"]:
            for c in proc["compiles"]:
                print(f"| {proc['process']} ({proc['start_s']:.2f}) | `{c['kernel']}` | {c['from_s']:.2f} | "
                      f"{c['to_s']:.2f} | {c['to_s'] - c['from_s']:.2f} |")
        for proc in r["processes"]:
            busy = sum(c["to_s"] - c["from_s"] for c in proc["compiles"])
            last = max((c["to_s"] for c in proc["compiles"]), default=0.0)
            print(f"{proc['process']}: {len(proc['compiles'])} compiles, {busy:.2f} s, the last ending at {last:.2f} s")
    if json_path is not None:
        json_path.write_text(json.dumps(results, indent=2) + "\n")


def compare_rev(rev: str, rounds: int) -> None:
    """kemp-preprocess and kemp-score (raw ground truth) of the fixtures, cold and warm, and kemp-compile on an
    empty cache where both trees have it, this checkout against `rev`, interleaved."""
    # As its console script runs it: the command object called, its arguments in sys.argv (a call of `main`, as
    # click's CliRunner makes, would leave out what the script's call does, e.g. kemp_cli._exit's fast exit).
    code = CHECK_TREE + ("import importlib; command = importlib.import_module(sys.argv[2]).main; "
                         "sys.argv = sys.argv[2:]; command()")
    with revision_trees(rev, "kemp-startup-rev-") as (work, trees):
        preds = work / "cv.parquet"  # kemp-score's input, made once with a cache of its own
        setup = {**os.environ, "NUMBA_CACHE_DIR": str(work / "setup-cache")}
        _timed([str(BIN / "kemp-preprocess"), "womd", str(FIXTURES), "--out", str(work / "setup-shards"), "-q"], setup)
        _timed([str(BIN / "kemp-predict"), "--baseline", "constant-velocity", str(work / "setup-shards"), "--out",
                str(preds), "-q"], setup)
        states = {"kemp-preprocess": ("cold", "warm"), "kemp-score": ("cold", "warm")}
        if all((tree / "kemp_cli" / "compile.py").is_file() for tree in trees.values()):
            states["kemp-compile"] = ("cold",)
        rows: dict[str, list[float]] = {f"{command}, {name}, {state}": [] for command in states
                                        for name in trees for state in states[command]}
        for r in range(rounds):
            for name, tree in trees.items():
                for command in states:
                    env = tree_env(tree, NUMBA_CACHE_DIR=str(work / f"cache-{r}-{command}-{name}"))
                    for state in states[command]:
                        out = work / f"out-{r}-{state}-{name.replace(' ', '_')}"
                        args = (["kemp_cli.preprocess", "womd", str(tree / "fixtures" / "womd"), "--out", str(out)]
                                if command == "kemp-preprocess" else
                                ["kemp_cli.score", str(preds), "-g", str(tree / "fixtures" / "womd")]
                                if command == "kemp-score" else ["kemp_cli.compile"])
                        rows[f"{command}, {name}, {state}"].append(
                            _timed([sys.executable, "-c", code, str(tree), *args, "-q"], env, cwd=tree))
    print(f"kemp-preprocess womd and kemp-score of the fixtures{', kemp-compile' if 'kemp-compile' in states else ''}, "
          f"{rounds} rounds interleaved; "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"| {'command, tree, numba cache':<48} | median s | range s |")
    print(f"|{'-' * 50}|---|---|")
    for name, values in rows.items():
        print(f"| {name:<48} | {statistics.median(values):8.2f} | {min(values):.2f}-{max(values):.2f} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--json", type=Path, default=None, help="also write every measurement here")
    parser.add_argument("--rev", help="compare kemp-preprocess's start-up with this git revision's, side by side")
    parser.add_argument("--compile-profile", type=int, metavar="N", default=0,
                        help="only what a cold cache compiles, per command: the N longest compiles")
    parser.add_argument("--timeline", action="store_true",
                        help="only each command's cold run: when each of its processes compiled which kernel")
    args = parser.parse_args()
    if args.timeline:
        timeline(args.json)
        return
    if args.compile_profile:
        compile_profile(args.compile_profile)
        return
    if args.rev:
        compare_rev(args.rev, args.rounds)
        return

    with tempfile.TemporaryDirectory(prefix="kemp-startup-") as tmp:
        work = Path(tmp)
        base = {**os.environ, "PYTHONDONTWRITEBYTECODE": "0"}
        shards, preds = work / "shards", work / "cv.parquet"

        def preprocess(i: int) -> list[str]:
            return [str(BIN / "kemp-preprocess"), "womd", str(FIXTURES), "--out", str(work / f"s{i}"), "-q"]

        score = [str(BIN / "kemp-score"), str(preds), "-g", str(shards), "-q"]
        # The inputs of kemp-score, made once with a cache of their own; and 4 synthetic AV2 scenarios.
        setup = {**base, "NUMBA_CACHE_DIR": str(work / "setup-cache")}
        av2 = work / "av2"
        _write_av2(av2, setup)

        def preprocess_av2(i: int) -> list[str]:
            return [str(BIN / "kemp-preprocess"), "av2", str(av2), "--out", str(work / f"a{i}"), "-q"]

        _timed([str(BIN / "kemp-preprocess"), "womd", str(FIXTURES), "--out", str(shards), "-q"], setup)
        _timed([str(BIN / "kemp-predict"), "--baseline", "constant-velocity", str(shards), "--out", str(preds), "-q"],
               setup)

        rows: dict[str, list[float]] = {k: [] for k in (
            "import kemp_cli.preprocess", "kemp-preprocess, cold cache", "kemp-preprocess, warm cache",
            "kemp-score, cold cache", "kemp-score, warm cache", "kemp-preprocess av2, cold cache",
            "kemp-preprocess av2, warm cache", "kemp-compile, cold cache", "kemp-preprocess, after kemp-compile",
            "kemp-score, after kemp-compile", "kemp-preprocess av2, after kemp-compile")}
        for r in range(args.rounds):
            rows["import kemp_cli.preprocess"].append(
                _timed([sys.executable, "-c", "import kemp_cli.preprocess"], base))
            for name, cmd in (("kemp-preprocess", preprocess), ("kemp-score", lambda i: score),
                              ("kemp-preprocess av2", preprocess_av2)):
                env = {**base, "NUMBA_CACHE_DIR": str(work / f"cache-{name.replace(' ', '-')}-{r}")}
                rows[f"{name}, cold cache"].append(_timed(cmd(2 * r), env))
                rows[f"{name}, warm cache"].append(_timed(cmd(2 * r + 1), env))
            env = {**base, "NUMBA_CACHE_DIR": str(work / f"cache-compile-{r}")}  # kemp-compile, then the commands
            rows["kemp-compile, cold cache"].append(_timed([str(BIN / "kemp-compile"), "-q"], env))
            rows["kemp-preprocess, after kemp-compile"].append(_timed(preprocess(1000 + r), env))
            rows["kemp-score, after kemp-compile"].append(_timed(score, env))
            rows["kemp-preprocess av2, after kemp-compile"].append(_timed(preprocess_av2(1000 + r), env))

    print(f"start-up, {args.rounds} rounds; {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}")
    print(f"| {'command (whole process, 4 fixture or AV2 scenarios)':<48} | median s | range s |")
    print(f"|{'-' * 50}|---|---|")
    for name, values in rows.items():
        print(f"| {name:<48} | {statistics.median(values):8.2f} | {min(values):.2f}-{max(values):.2f} |")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    with tempfile.TemporaryDirectory(prefix="kemp-startup-") as tmp:
        work = Path(tmp)
        env = {**os.environ, "NUMBA_CACHE_DIR": str(work / "cache")}
        shards, preds = work / "shards", work / "cv.parquet"
        _timed([str(BIN / "kemp-preprocess"), "womd", str(FIXTURES), "--out", str(shards), "-q"], env)
        _timed([str(BIN / "kemp-predict"), "--baseline", "constant-velocity", str(shards), "--out", str(preds), "-q"],
               env)
        _timed([str(BIN / "kemp-score"), str(preds), "-g", str(shards), "-q"], env)  # every kernel cached
        breakdown(work, shards, preds, env, args.rounds)


if __name__ == "__main__":
    main()
