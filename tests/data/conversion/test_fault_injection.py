"""Fault injection: kill -9 a worker, the driver, or the whole process group at random points of a 2-worker
conversion of 16 shards, again and again; each time no process of the run is left, and `--resume` ends with the
bytes of an uninterrupted run (no shard lost, none duplicated, none stale)."""

from __future__ import annotations

import os
import random
import signal
import time
from pathlib import Path

import pytest

from _support.folders import same_folder
from _support.resume_cases import NUM_FILES, resume_conversion, session_processes, start_conversion, workers_of

TRIALS = int(os.environ.get("KEMP_FAULT_TRIALS", "8"))


def _done(out: Path) -> int:
    return len(list(out.glob(".staging-*/done/*.json")))


@pytest.mark.slow
@pytest.mark.parametrize("trial", range(TRIALS))
def test_random_kill_then_resume(trial: int, inputs: Path, uninterrupted: Path, tmp_path: Path) -> None:
    rng = random.Random(1000 + trial)
    target = ["worker", "driver", "group"][trial % 3]
    wait_for = rng.randrange(0, NUM_FILES - 2)  # finished shards before the kill
    out = tmp_path / "out"
    proc = start_conversion(inputs, out)
    t0 = time.monotonic()
    while _done(out) < wait_for and proc.poll() is None and time.monotonic() - t0 < 120:
        time.sleep(0.002)
    time.sleep(rng.uniform(0, 0.05))  # anywhere inside the next shard: reading, writing, renaming, recording
    if proc.poll() is None:
        if target == "group":
            os.killpg(proc.pid, signal.SIGKILL)
        elif target == "driver":
            os.kill(proc.pid, signal.SIGKILL)
        else:
            workers = workers_of(proc.pid)
            os.kill(workers[rng.randrange(len(workers))] if workers else proc.pid, signal.SIGKILL)
    proc.communicate(timeout=120)
    deadline = time.monotonic() + 15
    while session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not session_processes(proc.pid), f"trial {trial} ({target} after {wait_for}): processes left behind"
    if not (out / "manifest.json").exists():  # interrupted (else it finished before the kill)
        res = resume_conversion(inputs, out)
        assert res.returncode == 0, (trial, target, wait_for, res.stderr)
    same_folder(uninterrupted, out)
    assert not list(out.glob(".staging-*")) and not (out / ".kemp-lock").exists()
