"""The benchmark scripts behind docs/benchmarks.md's speed-limit tables run and print what the docs quote
(tiny sizes here; the recorded numbers come from their default sizes)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from kemp_data.cores import usable_cores

from _support.paths import REPO_ROOT, shared_data_dir


def run_bench(name: str, *args: str) -> str:
    proc = subprocess.run([sys.executable, str(REPO_ROOT / "bench" / name), *args], capture_output=True,
                          text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_bench_limits(tmp_path: Path) -> None:
    out = run_bench("bench_limits.py", "--mb", "4", "--rounds", "1", "--json", str(tmp_path / "l.json"))
    for row in ("memcpy (numpy.copyto)", "CRC-32C, one call", "page-cache read"):
        assert f"| {row}" in out
    rates = json.loads((tmp_path / "l.json").read_text())["gb_per_s"]
    assert len(rates) == 5 and all(v[0] > 0 for v in rates.values())
    assert "two processes at once" in out and "| CRC-32C, one call | " in out
    two = json.loads((tmp_path / "l.json").read_text())["two_at_once"]
    assert set(two) == {"memcpy", "crc"}
    assert all(len(r["alone"]) == 1 and len(r["each_of_two"]) == 2 and min(r["each_of_two"]) > 0 for r in two.values())


def test_bench_womd_gt_read(tmp_path: Path) -> None:
    real = shared_data_dir() / "womd" / "motion_data_one_scenario.tfrecord"
    if not real.is_file():
        pytest.skip(f"{real}: the shared data's real WOMD scenario is not here")
    out = run_bench("bench_womd_gt_read.py", "--real", str(real), "--copies", "3", "--synthetic", "2", "--rounds", "1",
                    "--json",
                    str(tmp_path / "g.json"))
    assert "| real scenario x 3 (3 MB) | ground-truth read (kemp-score) |" in out
    results = json.loads((tmp_path / "g.json").read_text())["results"]
    assert results["synthetic realistic x 2"]["scenarios"] == 2


def test_bench_parquet_read(tmp_path: Path) -> None:
    out = run_bench("bench_parquet_read.py", "--scenarios", "300", "--rounds", "1", "--workdir", str(tmp_path),
                    "--json", str(tmp_path / "p.json"))
    for row in ("| `iter_batches` | True (pyarrow's default) |", "| `iter_batches` | False (`open_parquet`) |",
                "| `read_predictions` | True (pyarrow's default) |", "| `read_predictions` | False (`open_parquet`) |"):
        assert row in out
    runs = json.loads((tmp_path / "p.json").read_text())["runs"]
    assert runs["iter_batches pre_buffer=False"][0]["after_mb"] < runs["iter_batches pre_buffer=True"][0]["after_mb"]
    units = {r[0]["units"] for k, r in runs.items() if k.startswith("read_predictions")}
    assert len(units) == 1 and units.pop() > 300  # both settings read every object


@pytest.mark.slow  # two cold numba compiles
def test_bench_sorting(tmp_path: Path) -> None:
    out = run_bench("bench_sorting.py", "--rounds", "1", "--json", str(tmp_path / "k.json"))
    for name in ("kth_smallest", "np.partition", "stable_argsort", "np.argsort (mergesort)"):
        assert f"| `{name}` |" in out
    results = json.loads((tmp_path / "k.json").read_text())
    assert {kind: set(rows) for kind, rows in results.items()} == {
        "selection": {"kth_smallest", "np.partition"}, "stable argsort": {"stable_argsort", "np.argsort (mergesort)"}}
    for rows in results.values():
        for runs in rows.values():
            assert runs[0]["compile_s"] > 0 and all(v > 0 for v in runs[0]["run_us"].values())


@pytest.mark.slow  # two cold caches: every kernel of preprocess and of score compiled
def test_bench_startup_compile_profile() -> None:
    out = run_bench("bench_startup.py", "--compile-profile", "40")
    preprocess, score = out.split("\nscore: ")
    assert "| `kemp_data.womd._wire._decode` |" in preprocess  # the wire decoder, the largest
    assert "| `kemp_data.vectorize._kernels.nearest_segments` |" in preprocess
    assert "| `kemp_metrics.womd._kernels.evaluate_units` |" in score and "_kernels.nearest" not in score
    assert "mergesort" not in out and "partition" not in out  # replaced by kemp_data.sorting
    decoder = next(line for line in preprocess.splitlines() if line.startswith("| `kemp_data.womd._wire._decode` |"))
    exclusive, inclusive, typing, lowering = (float(x) for x in decoder.split("|")[2:6])
    assert 0 < typing + lowering <= inclusive * 1.05 and exclusive <= inclusive  # numba's pass timings, per kernel
    for line in out.splitlines():
        if line.startswith("| `"):
            exclusive, inclusive = (float(v) for v in line.split(" | ")[1:3])
            assert 0 < exclusive <= inclusive + 1e-9


@pytest.mark.slow  # ~30 child processes, each importing torch
def test_bench_loader(tmp_path: Path) -> None:
    out = run_bench("bench_loader.py", "--workdir", str(tmp_path), "--scenarios", "4", "--targets", "2",
                    "--epochs", "1", "--rounds", "1", "--json", str(tmp_path / "d.json"))
    assert "| arrow | model | cold |" in out and "| + shuffle buffer: a first epoch |" in out
    report = json.loads((tmp_path / "d.json").read_text())
    assert report["samples_per_epoch"] == 8 and len(report["rows"]) == 12
    assert all(row["this checkout"]["per_cpu_s"] > 0 for row in report["rows"])


@pytest.mark.slow  # ~20 child processes converting and reading realistic scenarios
def test_bench_map_layout(tmp_path: Path) -> None:
    out = run_bench("bench_map_layout.py", "--workdir", str(tmp_path), "--scenarios", "2", "--targets", "2", "3",
                    "--repeat", "1", "--json", str(tmp_path / "m.json"))
    assert "| 3 | 3.0 | arrow | table |" in out and "| parquet | table |" in out
    assert "| xy as a flat (40,) list |" in out and "| no page checksums |" in out
    flat = json.loads((tmp_path / "m.json").read_text())["writers"]["flat_samples"]
    assert set(flat) == {f"{v}, {c}" for v in ("as written (nested lists, the shape in the type)",
                                                "the map columns as flat lists", "every array column as a flat list")
                         for c in ("zstd", "none")}
    assert all(r["ms"] > 0 and r["kB"] > 0 for r in flat.values())
    report = json.loads((tmp_path / "m.json").read_text())
    assert set(report["convert"]) == {f"{t}/{f}/{m}" for t in ("2", "3") for f in ("parquet", "arrow")
                                      for m in ("samples", "table")}
    for key, r in report["convert"].items():
        assert r["scenarios"] == 2 and r["samples"] == 2 * int(key.split("/")[0])
        assert (r["maps_bytes"] > 0) == key.endswith("/table")
    assert all(r["iter_batches"]["samples"] == report["convert"][k]["samples"] for k, r in report["read"].items())
    assert "| arrow | table | none |" in out
    assert set(report["stages"]) == {f"{f}/{m}" for f in ("parquet", "arrow") for m in ("samples", "table")}
    for by_codec in report["stages"].values():
        assert set(by_codec) == {"default", "none"}
        for ms in by_codec.values():
            parts = {k: v for k, v in ms.items() if k != "total"}
            assert {"decode", "Scene", "vectorize", "samples writer", "tracks table"} <= set(parts)
            assert all(ms[k] > 0 for k in ("decode", "vectorize", "samples writer", "total"))
            assert sum(parts.values()) == pytest.approx(ms["total"])


@pytest.mark.slow  # a git worktree whose kernels compile once, and 8 child processes
def test_bench_map_layout_against_a_revision(tmp_path: Path) -> None:
    out = run_bench("bench_map_layout.py", "--workdir", str(tmp_path), "--scenarios", "2", "--targets", "2",
                    "--repeat", "1", "--rev", "HEAD", "--json", str(tmp_path / "r.json"))
    assert "| 2 | arrow | table | this checkout |" in out and "| 2 | parquet | samples | HEAD |" in out
    rows = json.loads((tmp_path / "r.json").read_text())["compare"]
    assert len(rows) == 8 and all(r["scenarios"] == 2 and r["samples"] == 4 for r in rows.values())
    assert all(0 < r["best_wall"] <= r["wall"] for r in rows.values())


def test_bench_womd_score_read_floor(tmp_path: Path) -> None:
    """The plain read that bench_womd_score.py prints beside each size (the floor of any scorer of raw files)."""
    sys.path.insert(0, str(REPO_ROOT / "bench"))
    try:
        import bench_womd_score
    finally:
        sys.path.remove(str(REPO_ROOT / "bench"))
    files = []
    for i, size in enumerate((3 << 20, 5 << 20)):
        p = tmp_path / f"f{i}"
        p.write_bytes(b"\x01" * size)
        files.append(str(p))
    r = bench_womd_score.read_only(2, files)
    assert r["bytes"] == 8 << 20 and r["wall_s"] > 0
    assert r["gb_per_s"] == pytest.approx(r["bytes"] / r["wall_s"] / 1e9)


ORPHAN = """
import os, sys, time
if os.fork() == 0:  # a child that outlives its parent (as a fork server and its workers may), busy for 0.4 s
    end = time.process_time() + 0.4
    while time.process_time() < end:
        pass
    os._exit(0)
time.sleep(0.2)  # long enough to be sampled
os._exit(0)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_CHILD_SUBREAPER is Linux's")
def test_bench_womd_score_counts_the_cpu_of_processes_that_outlive_the_command() -> None:
    """kemp-score's workers are the children of a fork server that exits after kemp-score: the measured CPU
    time still includes theirs (the bench is the subreaper of what its commands leave behind)."""
    probe = (f"import sys; sys.path.insert(0, {str(REPO_ROOT / 'bench')!r}); import bench_womd_score as b; "
             f"b.become_subreaper(); r = b.run_measured([sys.executable, '-c', {ORPHAN!r}]); "
             f"print(r['cpu_s'], [p['role'] for p in r['processes']][:1])")
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    cpu, roles = proc.stdout.split(" ", 1)
    assert float(cpu) >= 0.4
    assert roles.strip() == "['main']"  # the per-process samples (kemp-score's: main, fork server, workers)


@pytest.mark.slow  # generates a raw file, scores it 5 times, and a worktree compiles its kernels once
def test_bench_womd_score_interleaved_and_against_a_revision(tmp_path: Path) -> None:
    small = ["--workdir", str(tmp_path / "w"), "--files", "1", "--tracks", "10", "--map-points", "200",
             "--repeat", "2"]
    out = run_bench("bench_womd_score.py", *small, "--official-venv", str(tmp_path / "none"), "--json",
                    str(tmp_path / "s.json"))
    assert "| 294 | " in out and "official | not run: no official venv" in out
    (row,) = json.loads((tmp_path / "s.json").read_text())["rows"]
    for path in ("kemp_library", "kemp_cli"):
        assert len(row[path]["walls_s"]) == 2 and row[path]["wall_s"] == min(row[path]["walls_s"])
    out = run_bench("bench_womd_score.py", *small, "--rev", "HEAD", "--json", str(tmp_path / "r.json"))
    assert "| this checkout |" in out and "| HEAD |" in out
    rev = json.loads((tmp_path / "r.json").read_text())
    walls = rev["walls_s"]
    assert set(walls) == {"this checkout", "HEAD"} and all(len(w) == 2 for w in walls.values())
    assert all(peaks["main"] > 0 for peaks in rev["peak_rss_mb"].values())


@pytest.mark.slow  # a worktree, and evaluate_units compiled twice on empty caches
def test_bench_kernel_revisions_against_a_revision() -> None:
    out = run_bench("bench_kernel_revisions.py", "--rev", "HEAD", "--rounds", "1", "--threads", "1", "2",
                    "--kernel", "evaluate_units")
    rows = [line.split(" | ") for line in out.splitlines() if line.startswith("| evaluate_units |")]
    assert [(r[1], r[2]) for r in rows] == [("1", "this checkout"), ("1", "HEAD"), ("2", "this checkout"),
                                           ("2", "HEAD")]
    for r in rows:
        assert float(r[3].split()[0].replace(",", "")) > 0 and float(r[5]) > 0  # units/s, compile s
    assert len({r[7] for r in rows}) == 1  # the same checksum: the same values on 1 and 2 threads, both trees


@pytest.mark.slow  # each command once on an empty numba cache
def test_bench_startup_timeline(tmp_path: Path) -> None:
    out = run_bench("bench_startup.py", "--timeline", "--json", str(tmp_path / "t.json"))
    assert "| command (0." in out and "| `kemp_data.womd._wire._decode` |" in out
    results = json.loads((tmp_path / "t.json").read_text())
    assert set(results) == {"kemp-preprocess womd", "kemp-score", "kemp-preprocess av2"}
    for name, r in results.items():
        procs = {p["process"]: p for p in r["processes"]}
        first = [c["kernel"] for c in procs["command"]["compiles"]][0]
        assert (first == "kemp_data.womd._wire._decode") == (name != "kemp-preprocess av2"), (name, first)
        if usable_cores() >= 2:  # each has its helper
            assert procs["compile-ahead helper"]["compiles"], name
        for p in procs.values():
            assert all(0 <= c["from_s"] <= c["to_s"] <= r["wall_s"] + 1 for c in p["compiles"])


@pytest.mark.slow  # each command cold and warm, and kemp-compile on an empty cache
def test_bench_startup_rounds(tmp_path: Path) -> None:
    out = run_bench("bench_startup.py", "--rounds", "1", "--json", str(tmp_path / "s.json"))
    rows = json.loads((tmp_path / "s.json").read_text())
    assert {"kemp-preprocess, cold cache", "kemp-score, warm cache", "kemp-compile, cold cache",
            "kemp-preprocess, after kemp-compile", "kemp-score, after kemp-compile",
            "kemp-preprocess av2, cold cache", "kemp-preprocess av2, after kemp-compile"} <= set(rows)
    assert all(len(v) == 1 and v[0] > 0 for v in rows.values())
    assert "| kemp-compile, cold cache" in out and "first cached kernel" in out
