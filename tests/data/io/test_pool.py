"""kemp_data.io.pool: the one worker-process pool (conversion and scoring)."""

from __future__ import annotations

import os
import time

import pytest

from kemp_data.io.pool import WorkerProcesses, start_context


def _pid() -> int:
    return os.getpid()


def _sleep(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


@pytest.mark.parametrize("start", ["forkserver", "spawn"])
def test_workers_run_tasks_and_report_their_pids(start):
    with WorkerProcesses(2, context=start_context(start), warm=True) as pool:
        pids = {pool.submit(_pid).result(timeout=60) for _ in range(8)}
        deadline = time.monotonic() + 30
        while len(pool.pids()) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pids <= pool.pids() and len(pool.pids()) == 2
        assert os.getpid() not in pool.pids()


def test_terminate_stops_running_tasks():
    pool = WorkerProcesses(2, context=start_context("spawn"), warm=True)
    futures = [pool.submit(_sleep, 60) for _ in range(2)]
    deadline = time.monotonic() + 30
    while len(pool.pids()) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    pids = pool.pids()
    pool.close(abort=True)  # without the terminate, this would wait for the tasks and their results would come
    for f in futures:
        with pytest.raises(Exception):  # noqa: B017 - BrokenProcessPool or CancelledError, either way not a result
            f.result(timeout=5)
    for pid in pids:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
        else:
            pytest.fail(f"worker {pid} still runs after terminate")


def test_initializer_runs_in_each_worker(tmp_path):
    with WorkerProcesses(2, context=start_context("spawn"), initializer=_touch, initargs=(str(tmp_path),),
                         warm=True) as pool:
        assert pool.submit(_pid).result(timeout=60) > 0
    assert len(list(tmp_path.iterdir())) == 2


def _touch(folder: str) -> None:
    open(os.path.join(folder, str(os.getpid())), "w").close()


SIGINT_IN_WORKERS = """
import signal, sys
from kemp_data.io.pool import WorkerProcesses, start_context

if __name__ == "__main__":
    # Python's own handler, whatever this test was started with (a background job of a shell ignores SIGINT)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    with WorkerProcesses(2, context=start_context(sys.argv[1]), warm=True) as pool:
        seen = {pool.submit(signal.getsignal, signal.SIGINT).result(timeout=60) for _ in range(4)}
    print(seen == {signal.SIG_IGN}, signal.getsignal(signal.SIGINT) is signal.default_int_handler)
"""


@pytest.mark.parametrize("start", ["forkserver", "spawn"])
def test_workers_and_their_fork_server_leave_ctrl_c_to_the_caller(start, tmp_path):
    """The workers ignore SIGINT (the fork server was started ignoring it, a spawned worker inherits it), so a
    Ctrl-C reaches the caller alone, which closes the pool: no worker prints a KeyboardInterrupt of its own.
    The caller's own handler is back once the workers are started."""
    import subprocess
    import sys

    script = tmp_path / "sigint.py"  # a file: spawned workers import the main module by its path
    script.write_text(SIGINT_IN_WORKERS)
    proc = subprocess.run([sys.executable, str(script), start], capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "True True"
