"""kemp-score's decode workers: how many a run uses, their fork server started early, and what it preloads."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from kemp_metrics.io.sources import decode_workers

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc to find the fork server")


def _child(script: str, *args: str, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run([sys.executable, "-c", script, *args], capture_output=True, text=True, timeout=300,
                          check=False, env=env)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def test_decode_workers_counts_one_per_raw_file_at_most(tmp_path):
    small = []
    for i in range(3):
        small.append(tmp_path / f"f{i}.tfrecord")
        small[-1].write_bytes(b"x")
    assert decode_workers(small, 2) == 2
    assert decode_workers(small, 8) == 3  # no more workers than files
    assert decode_workers(small[:1], 8) == 1  # one file: read here
    assert decode_workers(small, 1) == 1
    assert decode_workers([], 4) == 1
    assert decode_workers(small, None) == 1  # the default for small inputs: no processes to start


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is a Linux call")
def test_the_default_is_one_worker_per_core_the_process_may_use(tmp_path):
    """Under taskset (or a container's CPU share) the default counts the cores the process may run on, not the
    machine's: a process pinned to one core starts no worker processes."""
    large = []
    for i in range(4):
        large.append(tmp_path / f"f{i}.tfrecord")
        with large[-1].open("wb") as f:
            f.truncate(100 * 2**20)  # sparse: the size counts, not the bytes on disk
    script = ("import sys; from pathlib import Path; from kemp_metrics.io.sources import decode_workers; "
              "print(decode_workers([Path(p) for p in sys.argv[1:]], None))")
    files = [str(p) for p in large]
    assert _child(script, *files) == str(min(len(os.sched_getaffinity(0)), len(files)))
    one = min(os.sched_getaffinity(0))
    pinned = f"import os; os.sched_setaffinity(0, {{{one}}}); " + script  # what taskset -c does, from inside
    assert _child(pinned, *files) == "1"


LIGHT = """
import sys
import kemp_metrics.score.workers
print(sorted(m for m in ("numba", "pyarrow", "numpy", "kemp_data.womd", "kemp_metrics.score.womd") if m in sys.modules))
"""


def test_the_early_start_imports_no_numba_and_no_arrow():
    """What makes starting early cheap: kemp-score imports this module first thing, before numba (~0.25 s)."""
    assert _child(LIGHT) == "[]"


START_EARLY = """
import os, sys, time
from kemp_metrics.score.workers import start_early

def server_running():
    pid = os.getpid()
    tasks = os.listdir(f"/proc/{pid}/task")
    children = [c for t in tasks for c in open(f"/proc/{pid}/task/{t}/children").read().split()]
    commands = []
    for c in children:
        try:
            commands.append(open(f"/proc/{c}/cmdline").read().replace(chr(0), " "))
        except FileNotFoundError:
            pass
    return any("multiprocessing.forkserver" in c for c in commands)

workers = None if sys.argv[1] == "default" else int(sys.argv[1])
started = start_early(sys.argv[2:], workers)
deadline = time.monotonic() + (30 if started else 0.5)  # a child shows the server's command line once it has exec'd
found = server_running()
while not found and time.monotonic() < deadline:
    time.sleep(0.02)
    found = server_running()
print(started, found)
"""


@linux_only
def test_start_early_starts_the_fork_server_only_where_the_run_will_use_workers(synthetic_raw, synthetic_shards,
                                                                                 tmp_path):
    raw = [str(p) for p in synthetic_raw]
    assert _child(START_EARLY, "2", *raw) == "True True"
    assert _child(START_EARLY, "2", str(synthetic_raw[0].parent)) == "True True"  # a folder of raw files
    assert _child(START_EARLY, "2", raw[0]) == "False False"  # one file: decoded in the command's process
    assert _child(START_EARLY, "1", *raw) == "False False"  # --workers 1
    assert _child(START_EARLY, "default", *raw) == "False False"  # small files: no workers by default
    assert _child(START_EARLY, "2", str(synthetic_shards)) == "False False"  # shards: read in the command
    # paths that do not resolve start nothing and raise nothing: the run reports them in its own words
    assert _child(START_EARLY, "2", str(tmp_path / "missing"), raw[0]) == "False False"


SERVER_KERNELS = """
import numba.np.ufunc.parallel as parallel
from kemp_data.womd import _wire
import kemp_metrics.score.worker_kernels as preload

# numba's threading layer (a private flag of numba's) must not start in a process that forks: a forked child of a
# process whose OpenMP pool ran aborts in its first parallel region.
print(preload.LOADED, parallel._is_initialized, len(_wire._decode.overloads))
"""

WARM = "from kemp_metrics.score.warmup import warm_scoring; warm_scoring('numba', evaluate=False)"


@pytest.fixture(scope="module")
def warm_cache(tmp_path_factory) -> dict[str, str]:
    """An environment whose numba cache holds the workers' kernels (compiled here, in a folder of its own)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path_factory.mktemp("numba-cache"))}
    _child(WARM, env=env)
    return env


def test_the_servers_preload_loads_the_workers_kernels_without_numbas_threads(tmp_path, warm_cache):
    cold = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "empty-cache")}
    assert _child(SERVER_KERNELS, env=cold) == "False False 0"  # cold cache: nothing loaded, nothing compiled
    assert _child(SERVER_KERNELS, env=warm_cache) == "True False 1"  # the decoder's tracks-only variant, cached


FORKED = """
from kemp_metrics.io.womd.ground_truth import womd_workers
from kemp_metrics.score.workers import PRELOAD, start_server_now

if __name__ == "__main__":
    start_server_now()
    with womd_workers(2, PRELOAD) as pool:
        probe = "len(__import__('kemp_data.womd._wire', fromlist=['_decode'])._decode.overloads)"
        print([pool.submit(eval, probe).result() for _ in range(2)])
        server = "__import__('kemp_metrics.score.worker_kernels', fromlist=['in_fork_server']).in_fork_server()"
        print(pool.submit(eval, server).result(), eval(server))  # forked from the server (its command line), here
"""


def test_workers_forked_from_the_server_start_with_its_kernels(tmp_path, warm_cache):
    """A worker's first task finds the wire decoder loaded: the server loaded it once, before forking."""
    script = tmp_path / "forked.py"
    script.write_text(FORKED)
    proc = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=300, check=False,
                          env=warm_cache)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines() == ["[1, 1]", "True False"]


def test_few_raw_files_are_cut_into_spans_so_that_the_workers_finish_together(synthetic_raw, synthetic_shards,
                                                                               tmp_path):
    from kemp_data.io.tfrecord import index_tfrecord
    from kemp_metrics.io.womd.ground_truth import TASKS_PER_WORKER, _tasks
    from kemp_metrics.io.womd.sources import resolve_ground_truth

    sources = resolve_ground_truth([synthetic_raw[0], synthetic_shards, synthetic_raw[1]])
    tasks = list(_tasks(sources, workers=2))
    # 2 files for 2 workers: each file in ceil(4 * 2 / 2) = 4 spans (one record each here), the shards whole
    assert [(t[0].kind, t[1] is None) for t in tasks] == [("womd-tfrecord", False)] * 4 + [("shards", True)] + [
        ("womd-tfrecord", False)] * 4
    for path in synthetic_raw:  # the spans of a file cover its records once, in order
        spans = [span for src, span in tasks if src.path == path]
        assert [s.first_record for s in spans] == [0, 1, 2, 3] and all(s.records == 1 for s in spans)
        assert [s.start for s in spans] == index_tfrecord(path)
    assert len(list(_tasks(resolve_ground_truth(synthetic_raw), workers=1))) == 4  # 1 worker: 2 spans of each file
    enough = []
    for i in range(TASKS_PER_WORKER):
        enough.append(tmp_path / f"copy-{i}.tfrecord")
        enough[-1].write_bytes(synthetic_raw[0].read_bytes())
    assert [span for _, span in _tasks(resolve_ground_truth(enough), workers=1)] == [None] * TASKS_PER_WORKER
    damaged = tmp_path / "damaged.tfrecord"
    damaged.write_bytes(synthetic_raw[0].read_bytes()[:-3])  # truncated: its framing is read whole, by the reader
    assert [span for _, span in _tasks(resolve_ground_truth([damaged, synthetic_raw[1]]), workers=2)][0] is None
