"""Every command that writes a file, on a real full disk: one line naming the file and the cause, exit 1, no
temporary file left, and an existing output left as it was. kemp-train also resumes from its last complete
checkpoint to the weights of an uninterrupted run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from _support.paths import REPO_ROOT
from _support.strict import fill, require_module, small_disk

pytestmark = pytest.mark.slow  # real tmpfs disks, training runs: the fast tier (-m "not slow") leaves it out

FIXTURES = REPO_ROOT / "fixtures" / "womd"
BIN = Path(sys.executable).parent
FULL = "cannot write it: no space left on the output device; nothing was written"
EXPORT = ["--account-name", "me@lab.org", "--method-name", "m", "--author", "A", "--affiliation", "L",
          "--uses-lidar-data", "no", "--uses-camera-data", "no", "--uses-public-model-pretraining", "no",
          "--num-model-parameters", "1K"]


def run(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / str(args[0])), *map(str, args[1:])], capture_output=True, text=True,
                          timeout=300, check=False)


@pytest.fixture(scope="module")
def work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("full-disk")
    assert run("kemp-preprocess", "womd", FIXTURES, "--out", root / "shards", "-q").returncode == 0
    assert run("kemp-predict", "--baseline", "constant-velocity", root / "shards", "--out",
               root / "cv.parquet").returncode == 0
    return root


COMMANDS = {
    "predict": lambda w, o: ["kemp-predict", "--baseline", "constant-velocity", w / "shards", "--out", o],
    "score-json": lambda w, o: ["kemp-score", w / "cv.parquet", "-g", w / "shards", "-q", "--json", o],
    "score-per-agent": lambda w, o: ["kemp-score", w / "cv.parquet", "-g", w / "shards", "-q", "--per-agent", o],
    "score-pr-curves": lambda w, o: ["kemp-score", w / "cv.parquet", "-g", w / "shards", "-q", "--pr-curves", o],
    "viz": lambda w, o: ["kemp-viz", w / "shards", "--out", o],
    "export-womd": lambda w, o: ["kemp-export-womd", w / "cv.parquet", "--out", o, *EXPORT],
}
SUFFIX = {"score-json": ".json", "score-pr-curves": ".png", "viz": ".png", "export-womd": ".tar.gz"}


@pytest.mark.parametrize("name", list(COMMANDS))
def test_full_disk_is_one_line_naming_the_file(work: Path, tmp_path: Path, name: str) -> None:
    with small_disk(tmp_path / "disk", "64k") as disk:
        out = disk / f"out{SUFFIX.get(name, '.parquet')}"
        fill(disk)
        proc = run(*COMMANDS[name](work, out))
        assert proc.returncode == 1, (proc.stdout, proc.stderr)
        assert proc.stderr.strip() == f"error: {out}: {FULL}", proc.stderr
        assert sorted(p.name for p in disk.iterdir()) == ["filler"]


def test_full_disk_keeps_the_existing_output(work: Path, tmp_path: Path) -> None:
    with small_disk(tmp_path / "disk", "64k") as disk:
        out = disk / "p.parquet"
        out.write_bytes(b"earlier predictions")
        fill(disk)
        proc = run(*COMMANDS["predict"](work, out), "--overwrite")
        assert proc.returncode == 1 and proc.stderr.strip() == f"error: {out}: {FULL}", proc.stderr
        assert out.read_bytes() == b"earlier predictions"
        assert sorted(p.name for p in disk.iterdir()) == ["filler", "p.parquet"]


def _weights(checkpoint: Path) -> dict:
    import torch

    return torch.load(checkpoint, map_location="cpu", weights_only=False)["model"]


def test_train_on_a_full_disk_resumes_from_the_last_complete_checkpoint(work: Path, tmp_path: Path) -> None:
    require_module("torch", "kemp-train needs the model extra (torch)")
    config = tmp_path / "cfg.json"
    config.write_text(json.dumps({"training": {"checkpoint_every": 2, "log_every": 1}}))
    args = ["kemp-train", work / "shards", "--config", config, "--max-steps", "6", "--batch-size", "4", "-q"]
    assert run(*args, "--out", tmp_path / "whole").returncode == 0
    size = (tmp_path / "whole" / "last.pt").stat().st_size
    with small_disk(tmp_path / "disk", f"{size * 3 // 2 // 1024}k") as disk:  # one checkpoint fits, two do not
        proc = run(*args, "--out", disk / "run")
        assert proc.returncode == 1
        assert proc.stderr.strip() == (f"error: {disk}/run/checkpoints/step-00000004.pt: {FULL}; make space and run "
                                       f"again with --resume to continue {disk}/run from step 2 (its last complete "
                                       f"checkpoint)"), proc.stderr
        names = sorted(str(p.relative_to(disk)) for p in disk.rglob("*"))
        assert names == ["run", "run/checkpoints", "run/checkpoints/step-00000002.pt", "run/config.json",
                         "run/last.pt", "run/log.jsonl"]
        for line in (disk / "run" / "log.jsonl").read_text().splitlines():  # no torn line
            json.loads(line)
        subprocess.run(["mount", "-o", f"remount,size={size * 4 // 1024}k", str(disk)], check=True)
        proc = run("kemp-train", work / "shards", "--out", disk / "run", "--resume", "-q")
        assert proc.returncode == 0, proc.stderr
        got, want = _weights(disk / "run" / "last.pt"), _weights(tmp_path / "whole" / "last.pt")
        assert got.keys() == want.keys()
        assert all(bool((got[k] == want[k]).all()) for k in want)


def test_train_whose_first_checkpoint_failed_starts_again(work: Path, tmp_path: Path) -> None:
    """No checkpoint was completed: --resume starts the same run again from step 0 in the same directory."""
    require_module("torch", "kemp-train needs the model extra (torch)")
    args = ["kemp-train", work / "shards", "--max-steps", "2", "--batch-size", "4", "-q"]
    with small_disk(tmp_path / "disk", "256k") as disk:
        proc = run(*args, "--out", disk / "run")
        assert proc.returncode == 1
        assert proc.stderr.strip().endswith(f"{FULL}; no checkpoint was completed: make space and run again with "
                                            f"--resume to start {disk}/run from step 0"), proc.stderr
        assert not list((disk / "run").rglob(".*"))
        proc = run(*args, "--out", disk / "run")
        assert proc.returncode == 1 and "already holds a run (config.json); resume it (--resume)" in proc.stderr
        subprocess.run(["mount", "-o", "remount,size=8m", str(disk)], check=True)
        proc = run(*args, "--out", disk / "run", "--resume")
        assert proc.returncode == 0, proc.stderr
        assert (disk / "run" / "last.pt").stat().st_nlink == 2  # a hard link to checkpoints/step-00000002.pt
        assert os.path.samefile(disk / "run" / "last.pt", disk / "run" / "checkpoints" / "step-00000002.pt")
