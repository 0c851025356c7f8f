"""The command line reads as one tool (docs/cli.md, "Conventions"): the same option spells the same thing in
every command and subcommand, `--json -` is stdout alone, -q prints nothing but errors, -v adds the traceback,
--version everywhere, progress bars only on a terminal unless asked, --overwrite or refusal."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from importlib.metadata import entry_points, version
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from _support.paths import WOMD_FIXTURES_DIR

KEMP_VERSION = version("kemp")

# Each convention's one spelling: (the parameter's name in kemp's commands, its option strings).
SPELLINGS = {
    "quiet": ["--quiet", "-q"],
    "json_path": ["--json"],
    "progress": ["--progress"],
    "overwrite": ["--overwrite"],
    "workers": ["--workers", "-j"],
    "threads": ["--threads"],
}
OUT_NAMES = {"out", "out_dir", "run_dir"}  # the destinations -o/--out is read into
EXPORT = ["--account-name", "me@lab.org", "--method-name", "m", "--author", "A", "--affiliation", "L",
          "--uses-lidar-data", "no", "--uses-camera-data", "no", "--uses-public-model-pretraining", "no",
          "--num-model-parameters", "1K"]


def _commands() -> list[tuple[str, click.Command]]:
    """Every console script of kemp and every subcommand of its groups, as (`prog sub`, command)."""
    found = []
    for ep in entry_points(group="console_scripts"):
        if not ep.name.startswith("kemp-"):
            continue
        cmd = ep.load()
        found.append((ep.name, cmd))
        if isinstance(cmd, click.Group):
            found += [(f"{ep.name} {name}", sub) for name, sub in sorted(cmd.commands.items())]
    return found


COMMANDS = _commands()
NAMES = [name for name, _ in COMMANDS]


def test_every_kemp_script_is_found() -> None:
    scripts = {name for name in NAMES if " " not in name}
    assert scripts == {"kemp-preprocess", "kemp-score", "kemp-export-womd", "kemp-train", "kemp-predict", "kemp-viz",
                       "kemp-demo", "kemp-shards", "kemp-compile"}
    assert {"kemp-preprocess womd", "kemp-preprocess av1", "kemp-preprocess av2", "kemp-shards info"} <= set(NAMES)


@pytest.mark.parametrize(("name", "cmd"), COMMANDS, ids=NAMES)
def test_one_spelling_per_option(name: str, cmd: click.Command) -> None:
    visible = [p for p in cmd.params if isinstance(p, click.Option) and not p.hidden]
    for param in visible:
        if param.name in SPELLINGS:
            assert param.opts == SPELLINGS[param.name], f"{name}: {param.name} is spelled {param.opts}"
        if "--out" in param.opts or "-o" in param.opts:
            assert param.opts == ["--out", "-o"] and param.name in OUT_NAMES, f"{name}: {param.opts} -> {param.name}"
        for short, meaning in (("-q", "quiet"), ("-v", "verbose"), ("-j", "workers"), ("-o", "--out")):
            if short in param.opts:
                assert meaning in (param.name or "") or meaning in param.opts, f"{name}: {short} means {param.name}"
    if not isinstance(cmd, click.Group):
        names = {p.name for p in visible}
        assert {"quiet", "verbose"} <= names, f"{name} lacks -q/-v"


@pytest.mark.parametrize(("name", "cmd"), COMMANDS, ids=NAMES)
def test_version_everywhere(name: str, cmd: click.Command) -> None:
    prog, *sub = name.split(" ")
    script = next(ep for ep in entry_points(group="console_scripts") if ep.name == prog).load()
    result = CliRunner().invoke(script, [*sub, "--version"], prog_name=prog)
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == f"{prog} (kemp) {KEMP_VERSION}" or \
        result.stdout.strip() == f"{name} (kemp) {KEMP_VERSION}", result.stdout


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def run(*args: str | Path, timeout: float = 300, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """A real process: stdout and stderr are pipes, not terminals, as in a script or a pipeline."""
    return subprocess.run([_bin(str(args[0])), *map(str, args[1:])], capture_output=True, text=True, timeout=timeout,
                          check=False, cwd=cwd)


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("conventions")
    proc = run("kemp-preprocess", "womd", WOMD_FIXTURES_DIR, "--out", root / "shards")
    assert proc.returncode == 0, proc.stderr
    proc = run("kemp-predict", "--baseline", "constant-velocity", root / "shards", "--out", root / "cv.parquet")
    assert proc.returncode == 0, proc.stderr
    return root


def _only_json(proc: subprocess.CompletedProcess[str]) -> dict:
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)  # stdout is the JSON document and nothing else


def test_json_dash_is_stdout_alone(work: Path, tmp_path: Path) -> None:
    shards = tmp_path / "shards"
    summary = _only_json(run("kemp-preprocess", "womd", WOMD_FIXTURES_DIR, "--out", shards, "--json", "-",
                             cwd=tmp_path))
    assert summary["samples"] > 0 and summary["out_dir"] == str(shards) and not (tmp_path / "-").exists()
    preds = _only_json(run("kemp-predict", "--baseline", "constant-velocity", shards, "--out", tmp_path / "p.parquet",
                           "--json", "-"))
    assert preds["samples"] == summary["samples"]
    exported = _only_json(run("kemp-export-womd", work / "cv.parquet", "--out", tmp_path / "s.tar.gz", *EXPORT,
                              "--json", "-"))
    assert exported["num_scenarios"] > 0 and exported["path"] == str(tmp_path / "s.tar.gz")
    scored = _only_json(run("kemp-score", work / "cv.parquet", "-g", work / "shards", "--json", "-"))
    assert scored["dataset"] == "womd" and scored["metrics"][0]["min_ade"] > 0


def test_json_file_and_summary_together(tmp_path: Path) -> None:
    proc = run("kemp-preprocess", "womd", WOMD_FIXTURES_DIR, "--out", tmp_path / "s", "--json", tmp_path / "s.json")
    assert proc.returncode == 0 and "scenario" in proc.stdout, proc.stderr
    assert json.loads((tmp_path / "s.json").read_text())["samples"] > 0


def test_quiet_prints_nothing(work: Path, tmp_path: Path) -> None:
    for args in (["kemp-preprocess", "womd", WOMD_FIXTURES_DIR, "--out", tmp_path / "s", "-q"],
                 ["kemp-predict", "--baseline", "constant-velocity", work / "shards", "--out", tmp_path / "p.parquet",
                  "-q"],
                 ["kemp-score", work / "cv.parquet", "-g", work / "shards", "-q"],
                 ["kemp-export-womd", work / "cv.parquet", "--out", tmp_path / "s.tar.gz", *EXPORT, "-q"],
                 ["kemp-viz", work / "shards", "--out", tmp_path / "v.png", "-q"],
                 ["kemp-shards", "info", work / "shards", "-q"]):
        proc = run(*args)
        assert (proc.returncode, proc.stdout, proc.stderr) == (0, "", ""), args


def test_quiet_still_prints_the_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.tfrecord"
    bad.write_bytes(b"\x00" * 40)
    proc = run("kemp-preprocess", "womd", bad, "--out", tmp_path / "s", "-q")
    assert proc.returncode == 1 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: ") and str(bad) in proc.stderr


def test_verbose_adds_the_traceback_after_the_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.tfrecord"
    bad.write_bytes(b"\x00" * 40)
    plain = run("kemp-preprocess", "womd", bad, "--out", tmp_path / "a")
    loud = run("kemp-preprocess", "womd", bad, "--out", tmp_path / "b", "-v")
    assert plain.returncode == loud.returncode == 1
    assert "Traceback" not in plain.stderr and len(plain.stderr.strip().splitlines()) == 1
    first, *rest = loud.stderr.strip().splitlines()
    assert first == plain.stderr.strip() and any(line.startswith("Traceback") for line in rest)


def test_progress_only_on_a_terminal_unless_asked(work: Path, tmp_path: Path) -> None:
    piped = run("kemp-predict", "--baseline", "constant-velocity", work / "shards", "--out", tmp_path / "a.parquet")
    asked = run("kemp-predict", "--baseline", "constant-velocity", work / "shards", "--out", tmp_path / "b.parquet",
                "--progress")
    assert piped.returncode == asked.returncode == 0
    assert "predicting" not in piped.stderr and "predicting" in asked.stderr
    grid = run("kemp-viz", work / "shards", "--grid", "4", "--out", tmp_path / "g.png", "--progress")
    assert grid.returncode == 0 and re.search(r"drawing.*4/4", grid.stderr), grid.stderr
    export = run("kemp-export-womd", work / "cv.parquet", "--out", tmp_path / "s.tar.gz", *EXPORT, "--progress")
    assert export.returncode == 0 and "writing" in export.stderr


def test_viz_refuses_an_existing_picture_without_overwrite(work: Path, tmp_path: Path) -> None:
    out = tmp_path / "v.png"
    out.write_bytes(b"mine")
    refused = run("kemp-viz", work / "shards", "--out", out)
    assert refused.returncode == 1 and refused.stderr.strip() == f"error: {out}: exists; pass --overwrite to replace it"
    assert out.read_bytes() == b"mine"
    assert run("kemp-viz", work / "shards", "--out", out, "--overwrite").returncode == 0
    assert out.read_bytes().startswith(b"\x89PNG")


def test_train_names_its_loader_workers_apart(tmp_path: Path) -> None:
    proc = run("kemp-train", WOMD_FIXTURES_DIR, "--out", tmp_path / "run", "--workers", "2")
    assert proc.returncode == 2 and "--loader-workers" in proc.stderr
    assert not (tmp_path / "run").exists()


def test_fewer_shards_than_workers_is_said(tmp_path: Path) -> None:
    proc = run("kemp-preprocess", "womd", WOMD_FIXTURES_DIR, "--out", tmp_path / "s", "--workers", "2",
               "--records-per-shard", "0", "--format", "npz")
    assert proc.returncode == 0, proc.stderr
    assert "note:" not in proc.stderr  # two files, two shards, two workers
    one = WOMD_FIXTURES_DIR / "synthetic.tfrecord-00000-of-00002"
    proc = run("kemp-preprocess", "womd", one, "--out", tmp_path / "t", "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    assert "note: 1 shard(s) for 2 workers" in proc.stderr and "--records-per-shard" in proc.stderr


def test_train_shows_a_bar_with_the_loss_and_rate_when_asked(work: Path, tmp_path: Path) -> None:
    args = ["kemp-train", work / "shards", "--max-steps", "3", "--batch-size", "4", "--variant", "MLP"]
    asked = run(*args, "--out", tmp_path / "a", "--progress")
    assert asked.returncode == 0, asked.stderr
    assert "training" in asked.stderr and "loss=" in asked.stderr and "samples_s=" in asked.stderr
    assert "loss=" not in asked.stdout and "step       3" in asked.stdout  # the log lines stay on stdout
    piped = run(*args, "--out", tmp_path / "b")
    assert piped.returncode == 0 and "loss=" not in piped.stderr and "step       3" in piped.stdout
