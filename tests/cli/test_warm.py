"""A first run on a cold numba cache: one note, and a helper process that compiles, meanwhile, every kernel the
command needs after the wire decoder (kemp_cli._warm); nothing at all on a warm cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numba
import numpy as np
import pytest

from _support.paths import REPO_ROOT

FIXTURES = REPO_ROOT / "fixtures" / "womd"
NOTE = "kemp: first run with this numba cache: compiling kemp's kernels"

# Runs one command in-process, recording every kernel numba compiles (not loads) meanwhile.
RECORDING = r"""
import importlib, json, sys
from numba.core import event

compiled = []

class Listener(event.Listener):
    def on_start(self, ev):
        compiled.append(ev.data["dispatcher"].py_func.__module__ + "." + ev.data["dispatcher"].py_func.__qualname__)

    def on_end(self, ev):
        pass

event.register("numba:compile", Listener())
module, args = sys.argv[1], sys.argv[2:]
try:
    importlib.import_module(module).main(args)
except SystemExit as exc:
    assert not exc.code, exc.code
print(json.dumps(compiled))
"""


def run(args: list[str], cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    return subprocess.run([sys.executable, *args], env=env, capture_output=True, text=True, timeout=600, check=False)


def compiled_by(module: str, args: list[str], cache: Path) -> list[str]:
    proc = run(["-c", RECORDING, module, *args], cache)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.slow  # cold compiles of both commands' kernels, twice
def test_the_helper_compiles_all_but_the_decoder(tmp_path: Path) -> None:
    """After the helper of each task has run on an empty cache, the command itself compiles the wire decoder
    (and its callees) and nothing else: the helper's synthetic run takes the command's very signatures."""
    cache = tmp_path / "cache"
    for task in ("preprocess", "score"):
        helper = run(["-m", "kemp_cli._warm", task], cache)
        assert helper.returncode == 0, helper.stderr
    shards = tmp_path / "shards"
    made = compiled_by("kemp_cli.preprocess", ["womd", str(FIXTURES), "--out", str(shards), "-q"], cache)
    assert made and {name.rsplit(".", 1)[0] for name in made} == {"kemp_data.womd._wire"}, made
    preds = tmp_path / "cv.parquet"
    proc = subprocess.run([str(Path(sys.executable).with_name("kemp-predict")), "--baseline", "constant-velocity",
                           str(shards), "--out", str(preds), "-q"], capture_output=True, text=True, check=False,
                          env={**os.environ, "NUMBA_CACHE_DIR": str(cache)})
    assert proc.returncode == 0, proc.stderr
    fresh = tmp_path / "cache-score"
    assert run(["-m", "kemp_cli._warm", "score"], fresh).returncode == 0
    made = compiled_by("kemp_cli.score", [str(preds), "-g", str(FIXTURES), "-q"], fresh)
    assert made and {name.rsplit(".", 1)[0] for name in made} == {"kemp_data.womd._wire"}, made


@pytest.mark.slow  # cold compiles of the Argoverse conversions' kernels, twice
def test_the_argoverse_helpers_take_the_commands_types(tmp_path: Path) -> None:
    """The helper of kemp-preprocess av1 (with a city map) and of av2, run on an empty cache, leaves the command
    nothing to compile."""
    from kemp_data.av1.synthetic import write_city_map, write_synthetic_sequences
    from kemp_data.av2.synthetic import write_synthetic_split

    write_city_map(tmp_path / "maps")
    write_synthetic_sequences(tmp_path / "av1", 2)
    write_synthetic_split(tmp_path / "av2", 2)
    for dataset, extra in (("av1", ["--map-dir", str(tmp_path / "maps")]), ("av2", [])):
        cache = tmp_path / f"cache-{dataset}"
        helper = run(["-m", "kemp_cli._warm", f"preprocess-{dataset}"], cache)
        assert helper.returncode == 0, helper.stderr
        assert compiled_by("kemp_cli.preprocess", [dataset, str(tmp_path / dataset), "--out",
                                                   str(tmp_path / f"{dataset}-shards"), "-q", *extra], cache) == []


@pytest.mark.slow  # cold compiles of kemp-preprocess
def test_a_cold_cache_says_so_once_where_progress_is_shown(tmp_path: Path) -> None:
    """Like the progress bar: on a terminal or with --progress (captured here, so --progress), never with -q;
    nothing on a warm cache; the same shards whether the helper ran or not."""
    def preprocess(out: str, cache: str, *flags: str) -> subprocess.CompletedProcess:
        proc = run(["-m", "kemp_cli.preprocess", "womd", str(FIXTURES), "--out", str(tmp_path / out), *flags],
                   tmp_path / cache)
        assert proc.returncode == 0, proc.stderr
        return proc

    cold = preprocess("a", "cache", "--progress")
    assert cold.stderr.count(NOTE) == 1 and NOTE not in cold.stdout
    assert NOTE not in preprocess("b", "cache", "--progress").stderr  # warm
    assert NOTE not in preprocess("c", "cache-2").stderr  # not a terminal, no --progress
    quiet = preprocess("d", "cache-3", "-q")
    assert quiet.stderr == "" and quiet.stdout == ""
    from kemp_data.shards.reader import read_all

    first = read_all(tmp_path / "a")
    for name in ("b", "c", "d"):
        again = read_all(tmp_path / name)
        assert all(np.array_equal(first[k], again[k]) for k in first)


def test_the_helper_is_stopped_when_the_command_ends(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The command never waits for its helper: done or failed, a helper still running is stopped (no process
    left behind); a helper wherever the kernels after the decoder are to compile, none where only the decoder
    is, on one core, or when switched off."""
    import kemp_cli._warm as warm

    cold = [(True, True)]
    monkeypatch.setattr(warm, "is_cold", lambda task: cold[0])
    started: list[subprocess.Popen] = []
    real = subprocess.Popen

    def spy(*args, **kwargs):
        started.append(real([sys.executable, "-c", "import time; time.sleep(60)"], **kwargs))
        return started[-1]

    monkeypatch.setattr(subprocess, "Popen", spy)
    notes: list[str] = []
    with pytest.raises(RuntimeError, match="boom"), warm.compile_ahead("preprocess", notes.append):
        raise RuntimeError("boom")
    assert len(started) == 1 and started[0].poll() is not None and notes[0].startswith(NOTE)
    with warm.compile_ahead("score", None):
        pass
    assert len(started) == 2 and started[1].poll() is not None and len(notes) == 1  # no note without `note`
    with pytest.raises(ValueError, match="unknown warm-up task"), warm.compile_ahead("nope", notes.append):
        pass
    for state, cores, switch in (((True, False), 2, "1"), ((True, True), 1, "1"), ((True, True), 2, "0")):
        cold[0] = state
        monkeypatch.setattr(warm, "usable_cores", lambda cores=cores: cores)
        monkeypatch.setenv(warm.ENV_SWITCH, switch)
        with warm.compile_ahead("preprocess", notes.append):
            pass
    assert len(started) == 2 and len(notes) == 4  # the note each time, never a helper
    monkeypatch.setattr(warm, "usable_cores", lambda: 2)
    monkeypatch.setenv(warm.ENV_SWITCH, "1")
    cold[0] = (False, True)
    with warm.compile_ahead("preprocess", notes.append):
        pass
    with warm.compile_ahead("preprocess-av2", notes.append):
        pass
    assert len(started) == 4 and all(p.poll() is not None for p in started) and len(notes) == 6
    cold[0] = (False, False)
    with warm.compile_ahead("preprocess", notes.append):
        pass
    assert len(started) == 4 and len(notes) == 6  # warm: nothing


def test_the_argoverse_conversions_run_no_decoder(tmp_path: Path) -> None:
    """On an empty cache the WOMD tasks' decoder is cold; the Argoverse conversions' tasks never count it."""
    script = ("import json, kemp_cli._warm as w; "
              "print(json.dumps([w.is_cold(t) for t in ('preprocess', 'score', 'preprocess-av1', 'preprocess-av2')]))")
    proc = run(["-c", script], tmp_path / "cache")
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout) == [[True, True], [True, True], [False, True], [False, True]]


def test_a_stopped_helper_removes_its_folder(tmp_path: Path) -> None:
    """SIGTERM (the command ending first) ends the helper through its cleanup: no kemp-warm-* folder is left."""
    import signal
    import time

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "TMPDIR": str(tmp_path / "tmp")}
    (tmp_path / "tmp").mkdir()
    helper = subprocess.Popen([sys.executable, "-m", "kemp_cli._warm", "preprocess"], env=env,
                              stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not list((tmp_path / "tmp").glob("kemp-warm-*")) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert list((tmp_path / "tmp").glob("kemp-warm-*")), "the helper never made its folder"
    helper.send_signal(signal.SIGTERM)
    _, err = helper.communicate(timeout=60)
    assert helper.returncode == 0, err
    left = [str(p) for p in (tmp_path / "tmp").rglob("*")]
    assert not left, (left, err)


def test_a_killed_helper_leaves_nothing_either(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """SIGKILL (the command's last resort, for a helper inside one long compile) runs no cleanup of the helper's:
    the command made the folder the helper works in and removes it once the helper has ended."""
    import signal
    import tempfile
    import time

    import kemp_cli._warm as warm

    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(warm, "is_cold", lambda task: (True, True))
    monkeypatch.setattr(warm, "usable_cores", lambda: 2)
    monkeypatch.delenv(warm.ENV_SWITCH, raising=False)
    started: list[subprocess.Popen] = []
    real = subprocess.Popen

    def spy(*args, **kwargs):
        started.append(real(*args, **kwargs))
        return started[-1]

    monkeypatch.setattr(subprocess, "Popen", spy)
    with warm.compile_ahead("preprocess", None):
        (helper,) = started
        deadline = time.monotonic() + 60
        while not list((tmp_path / "tmp").glob("kemp-warm-*/kemp-warm-*")) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert list((tmp_path / "tmp").glob("kemp-warm-*/kemp-warm-*")), "the helper never made its folder"
        helper.send_signal(signal.SIGKILL)
        helper.wait(timeout=60)
    assert helper.returncode == -signal.SIGKILL
    assert not list((tmp_path / "tmp").rglob("*"))


# Kernels of this test only (no on-disk cache: each test process compiles them itself).
@numba.njit
def _inner(x):
    return x + 1


@numba.njit
def _outer(x):
    return _inner(x) * 2


@numba.njit
def _last(x):
    return x - 1


def test_kernels_run_as_python_functions_and_top_level_calls_are_recorded() -> None:
    """Inside `_kernels_in_python` nothing compiles; a call from a kernel to a kernel is part of the outer call,
    calls from other threads are recorded too; on leaving, even by an error, the kernels are numba's again."""
    import kemp_cli._warm as warm

    kernels = [_inner, _outer, _last]
    classes = [type(k) for k in kernels]
    calls: list = []
    with pytest.raises(RuntimeError, match="boom"), warm._kernels_in_python(kernels, calls):
        assert _outer(3) == 8 and _last(np.int64(5)) == 4
        thread = threading.Thread(target=_inner, args=(1.5,))
        thread.start()
        thread.join()
        raise RuntimeError("boom")
    assert [(c[0], c[1]) for c in calls] == [(_outer, (3,)), (_last, (np.int64(5),)), (_inner, (1.5,))]
    assert all(not k.signatures for k in kernels)  # none compiled
    assert [type(k) for k in kernels] == classes
    assert _outer(3) == 8 and _outer.signatures  # numba's again: compiled now


def test_compile_order_is_the_first_steps_calls_reversed_then_the_later_steps_new_ones(monkeypatch) -> None:
    """One call per kernel and argument types: the first step's last call first (the command, done with its
    decoder, needs them first first), then what only the later steps call, in their order."""
    import kemp_cli._warm as warm

    monkeypatch.setattr(warm, "_kemp_kernels", lambda: [_inner, _outer, _last])

    def first():
        _inner(1), _outer(2), _inner(3), _last(4.0)

    def second():
        _outer(5), _last(6), _last(7)

    order = warm.compile_order([first, second])
    assert [(c[0], c[1]) for c in order] == [(_last, (4.0,)), (_inner, (3,)), (_outer, (2,)), (_last, (6,))]
    assert not _last.signatures  # recorded, not compiled: `_compile` calls them later


@pytest.mark.slow  # every kernel of the main job compiled on an empty cache
def test_kemp_compile_leaves_the_commands_nothing_to_compile(tmp_path: Path) -> None:
    """`kemp-compile` on an empty cache, then kemp-preprocess womd (both map layouts), av1 and av2 and kemp-score
    (WOMD; AV1 with the DAC; AV2's single-agent task, with the DAC, and multi-world task) compile nothing; a second
    kemp-compile loads every kernel and compiles none."""
    cache = tmp_path / "cache"
    script = str(Path(sys.executable).with_name("kemp-compile"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    first = subprocess.run([script, "-q", "--json", str(tmp_path / "first.json")], env=env, capture_output=True,
                           text=True, timeout=600, check=False)
    assert first.returncode == 0 and first.stdout == "" and first.stderr == "", first.stderr
    report = json.loads((tmp_path / "first.json").read_text())
    names = {k["kernel"] for k in report["kernels"]}
    assert {"kemp_data.womd._wire._decode", "kemp_metrics.womd._kernels.evaluate_units",
            "kemp_data.vectorize._kernels.signals"} <= names
    assert report["compiled"] == sum(k["compiled"] for k in report["kernels"]) > 0
    shards = tmp_path / "shards"
    assert compiled_by("kemp_cli.preprocess", ["womd", str(FIXTURES), "--out", str(shards), "-q"], cache) == []
    assert compiled_by("kemp_cli.preprocess", ["womd", str(FIXTURES), "--out", str(tmp_path / "table"),
                                               "--map-layout", "table", "-q"], cache) == []
    preds = tmp_path / "cv.parquet"
    proc = subprocess.run([str(Path(sys.executable).with_name("kemp-predict")), "--baseline", "constant-velocity",
                           str(shards), "--out", str(preds), "-q"], capture_output=True, text=True, check=False,
                          env=env)
    assert proc.returncode == 0, proc.stderr
    assert compiled_by("kemp_cli.score", [str(preds), "-g", str(FIXTURES), "-q"], cache) == []
    _argoverse_commands_compile_nothing(tmp_path, cache)
    again = subprocess.run([script, "--json", "-", "-j", "1"], env=env, capture_output=True, text=True, timeout=600,
                           check=False)
    assert again.returncode == 0, again.stderr
    second = json.loads(again.stdout)
    assert second["compiled"] == 0 and second["loaded"] == len(second["kernels"]) >= len(names)
    assert second["workers"] == 1


def _argoverse_commands_compile_nothing(tmp_path: Path, cache: Path) -> None:
    from kemp_data.av1.synthetic import write_city_map, write_drivable_raster, write_synthetic_sequences
    from kemp_data.av2.synthetic import write_synthetic_split

    maps = tmp_path / "maps"
    write_city_map(maps)
    write_drivable_raster(maps, np.ones((64, 64)))
    write_synthetic_sequences(tmp_path / "av1", 2)
    write_synthetic_split(tmp_path / "av2", 2)
    predict = str(Path(sys.executable).with_name("kemp-predict"))
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    for dataset, extra, scoring in (("av1", ["--map-dir", str(maps)], [["--map-dir", str(maps)]]),
                                    ("av2", [], [[], ["--dac"], ["--task", "multi", "--allow-missing"]])):
        raw, shards = tmp_path / dataset, tmp_path / f"{dataset}-shards"
        assert compiled_by("kemp_cli.preprocess", [dataset, str(raw), "--out", str(shards), "-q", *extra],
                           cache) == [], dataset
        preds = tmp_path / f"{dataset}.parquet"
        proc = subprocess.run([predict, "--baseline", "constant-velocity", str(shards), "--out", str(preds), "-q"],
                              capture_output=True, text=True, check=False, env=env)
        assert proc.returncode == 0, proc.stderr
        for options in scoring:
            assert compiled_by("kemp_cli.score", [str(preds), "--dataset", dataset, "-g", str(raw), "-q",
                                                  *options], cache) == [], (dataset, options)


def _kemp_compile_workers(pid: int, count: int, timeout: float = 120) -> list[int]:
    """The spawned worker processes of the kemp-compile process `pid`, once `count` of them run."""
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        workers = [int(c) for c in children
                   if "spawn_main" in Path(f"/proc/{c}/cmdline").read_bytes().decode(errors="replace")]
        if len(workers) >= count:
            return workers
        time.sleep(0.05)
    raise AssertionError("kemp-compile started no workers")


@pytest.mark.slow  # kemp-compile on an empty cache, a worker killed mid-way
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the workers in /proc")
def test_kemp_compile_says_so_in_one_line_when_a_worker_dies(tmp_path: Path) -> None:
    """A worker killed (the OOM killer, kill -9) sends nothing: kemp-compile notices, stops the other, says so in
    one line and exits 1, leaving no process and no temporary folder behind."""
    import signal

    (tmp_path / "tmp").mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "TMPDIR": str(tmp_path / "tmp")}
    proc = subprocess.Popen([str(Path(sys.executable).with_name("kemp-compile")), "-j", "2"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers = _kemp_compile_workers(proc.pid, 2)
    os.kill(workers[1], signal.SIGKILL)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 1, err
    assert err.strip().count("\n") == 0 and "died (killed by signal 9" in err, err
    assert out == ""
    assert all(not Path(f"/proc/{w}").exists() or "zombie" in Path(f"/proc/{w}/status").read_text()
               for w in workers)
    assert not list((tmp_path / "tmp").rglob("*"))  # the killed worker's folder too (kemp-compile removes it)


# Put first on PYTHONPATH: in every process (kemp-compile's spawned workers too), compiling the vectorizer's
# `signals` kernel raises, as a numba typing or lowering error would.
BREAK_SIGNALS = """
from numba.core import event

class _Break(event.Listener):
    def on_start(self, ev):
        if ev.data["dispatcher"].py_func.__qualname__ == "signals":
            raise RuntimeError("injected failure\\nsecond line")

    def on_end(self, ev):
        pass

event.register("numba:compile", _Break())
"""


@pytest.mark.slow  # kemp-compile on an empty cache until one kernel fails
def test_kemp_compile_says_so_in_one_line_when_a_kernel_fails(tmp_path: Path) -> None:
    """A worker whose kernel fails to compile reports it: one line naming the kernel and the error, exit 1, the
    other worker stopped, no temporary folder left; -v adds the worker's traceback."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(BREAK_SIGNALS)
    (tmp_path / "tmp").mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "TMPDIR": str(tmp_path / "tmp"),
           "PYTHONPATH": os.pathsep.join(filter(None, [str(site), os.environ.get("PYTHONPATH")]))}
    script = str(Path(sys.executable).with_name("kemp-compile"))
    proc = subprocess.run([script, "-j", "2"], env=env, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "kemp_data.vectorize._kernels.signals: RuntimeError: injected failure" in proc.stderr, proc.stderr
    assert proc.stdout == ""
    assert not list((tmp_path / "tmp").rglob("*"))
    verbose = subprocess.run([script, "-j", "1", "-v"], env=env, capture_output=True, text=True, timeout=600,
                             check=False)
    assert verbose.returncode == 1 and "Traceback" in verbose.stderr and "in process 0 of 1" in verbose.stderr


@pytest.mark.slow  # kemp-compile on an empty cache, stopped mid-way
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the workers in /proc")
def test_kemp_compile_stopped_by_sigterm_leaves_nothing_behind(tmp_path: Path) -> None:
    """SIGTERM (a scheduler's stop) is an interrupt: exit 130, the workers stopped, their folders removed."""
    import signal

    (tmp_path / "tmp").mkdir()
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "TMPDIR": str(tmp_path / "tmp")}
    proc = subprocess.Popen([str(Path(sys.executable).with_name("kemp-compile")), "-j", "2"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    workers = _kemp_compile_workers(proc.pid, 2)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert all(not Path(f"/proc/{w}").exists() for w in workers)
    assert not list((tmp_path / "tmp").rglob("*"))


def test_recorded_arguments_keep_their_type_and_not_later_changes() -> None:
    """A recorded array is a copy with its numba type (a read-only array is another type): what a later step
    writes into the caller's array does not reach the call kemp-compile or the helper makes from it."""
    import kemp_cli._warm as warm

    data = np.arange(4.0)
    frozen = np.arange(3)
    frozen.flags.writeable = False
    calls: list = []
    with warm._kernels_in_python([_last], calls):
        _last(data), _last(frozen)
    data[:] = -1
    (_, (kept,), _), (_, (kept_frozen,), _) = calls
    assert kept.tolist() == [0.0, 1.0, 2.0, 3.0] and numba.typeof(kept) == numba.typeof(data)
    assert not kept_frozen.flags.writeable and numba.typeof(kept_frozen) == numba.typeof(frozen)


def test_each_kernel_is_one_unit_of_work() -> None:
    """kemp-compile hands out kernels, not calls: all of a kernel's signatures in one process (numba's cache
    index of a kernel is rewritten without a lock)."""
    import kemp_cli._warm as warm

    calls = [(_last, (1,), {}), (_inner, (1,), {}), (_last, (1.0,), {}), (_outer, (2,), {})]
    assert [[c[1] for c in unit] for unit in warm._units(calls)] == [[(1,), (1.0,)], [(1,)], [(2,)]]


def test_a_sigterm_just_after_the_folder_is_made_still_removes_it(tmp_path: Path) -> None:
    """The narrowest window: SIGTERM arriving the instant the folder exists (before this process holds its name)
    is held back until the folder is in the `with`, then stops the process, which removes the folder."""
    script = """
import os, signal, sys, tempfile
import kemp_cli._warm as warm
made = tempfile.mkdtemp
def mkdtemp(**kwargs):
    folder = made(**kwargs)
    os.kill(os.getpid(), signal.SIGTERM)  # lands here
    return folder
tempfile.mkdtemp = mkdtemp
signal.signal(signal.SIGTERM, warm._stop)
try:
    with warm._stoppable_folder("kemp-warm-", sys.argv[1]):
        signal.pause()  # not reached: the SIGTERM is raised as the `with` begins
finally:
    print(warm._stopped == [signal.SIGTERM])
"""
    proc = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True,
                          timeout=60, check=False)
    assert proc.returncode == 0 and proc.stdout == "True\n", proc.stderr
    assert not list(tmp_path.iterdir())


_UNRAISABLE = r"""
import ctypes, sys
import kemp_cli._warm as warm
sys.unraisablehook = warm._leave_if_stopped
if sys.argv[1] == "stopped":
    warm._stopped.append(15)

@ctypes.CFUNCTYPE(None)
def callback():  # what numba's LLVM object-cache notification is: Python called from C
    raise SystemExit(0)

callback()
print("went on")
"""


@pytest.mark.parametrize("stopped", [True, False])
def test_a_stop_inside_a_callback_from_c_ends_a_kemp_compile_process_quietly(stopped: bool) -> None:
    """A kemp-compile process stopped (SIGTERM: `_stop`'s SystemExit) while Python runs inside a callback from C
    leaves at once with nothing on stderr, where Python would print 'Exception ignored ...' and go on; any other
    exception there is Python's to report."""
    proc = subprocess.run([sys.executable, "-c", _UNRAISABLE, "stopped" if stopped else "not"],
                          capture_output=True, text=True, timeout=60, check=False)
    if stopped:
        assert (proc.returncode, proc.stdout, proc.stderr) == (0, "", "")
    else:
        assert proc.returncode == 0 and proc.stdout == "went on\n"
        assert "Exception ignored" in proc.stderr and "SystemExit" in proc.stderr


_HOOK = r"""
import sys
import kemp_cli._warm as warm
warm._compile = lambda task, work: print(sys.unraisablehook is warm._leave_if_stopped)
warm.main(["preprocess", *sys.argv[1:]])
"""


def test_a_helper_leaves_at_once_on_an_unwindable_stop_only_inside_its_commands_folder(tmp_path: Path) -> None:
    """Inside the command's folder (which the command removes) the helper takes the same hook as kemp-compile's
    processes; alone, it must unwind to remove its own folder, so it keeps Python's."""
    def hooked(*argv: str) -> str:
        proc = subprocess.run([sys.executable, "-c", _HOOK, *argv], capture_output=True, text=True, timeout=60,
                              check=True)
        return proc.stdout.strip()

    assert hooked(str(tmp_path)) == "True"
    assert hooked() == "False"
