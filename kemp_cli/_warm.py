"""A user's first run: compiling kemp's numba kernels on two cores instead of one.

kemp's kernels are compiled once per machine (and per numba cache) and loaded from numba's on-disk cache by
every later run. On a cold cache a WOMD command compiles the wire decoder first, its largest kernel, and the
other kernels after it. `compile_ahead` says so in one line and, where both are to compile, starts a helper
process (``python -m kemp_cli._warm TASK``) that meanwhile compiles those other kernels. The helper runs the
command's steps on one tiny synthetic scenario (decoded with the protobuf reference decoder instead) once with
every kemp kernel running as its plain Python function (on the tiny scenario, quick), recording each kernel call made
from outside a kernel with its very arguments; then it compiles the kernels by calling them with those
arguments, so with the command's own types, in the reverse of the order the command needs them. The command,
done with its decoder, needs them first first: the two meet in the middle instead of compiling the same
kernels at the same time (docs/benchmarks.md#compile-order). When the command reaches a kernel the helper has
compiled, numba loads it from the cache. Where both get to a kernel at once, both compile it; in the main job
each kernel has one signature (tests/cli/test_kernel_specializations.py), so both write the same cache entry. The
command never waits for the helper: one still running when the command ends is stopped. On a warm cache
nothing happens at all, and ``KEMP_COMPILE_AHEAD=0`` turns the helper off.

`compile_all` (``kemp-compile``) compiles every kernel of both commands (every dataset) before any run, the same
recorded calls shared out over one process per core (docs/benchmarks.md#kemp-compile).
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from kemp_data.cores import usable_cores

__all__ = ["ENV_SWITCH", "TASKS", "compile_ahead", "compile_all", "compile_order", "is_cold"]

ENV_SWITCH = "KEMP_COMPILE_AHEAD"  # "0": no helper process (the command compiles everything itself)


Step = Callable[[], object]  # one run of a command's steps (its result unused)
Call = tuple[Any, tuple[Any, ...], dict[str, Any]]  # a kernel (numba dispatcher), its arguments


def _conversion_steps(work: Path) -> list[Step]:
    """What kemp-preprocess womd runs after decoding: the Scene checks, vectorizing, the shards; then the same
    with the per-scenario map table (`--map-layout table`)."""
    from kemp_data.conversion import ConversionOptions, convert_womd
    from kemp_data.io.tfrecord import write_tfrecord
    from kemp_data.womd.synthetic import warm_up_payload

    raw = work / "warm-up.tfrecord"
    write_tfrecord(raw, [warm_up_payload(2)], overwrite=True)
    table = ConversionOptions(map_layout="table")
    return [lambda: convert_womd([raw], work / "shards", decoder="protobuf"),
            lambda: convert_womd([raw], work / "shards-table", options=table, decoder="protobuf")]


def _av1_conversion_steps(work: Path) -> list[Step]:
    """What kemp-preprocess av1 runs: one synthetic sequence with its city's vector map (the map's kernels are
    the ones it needs last)."""
    from kemp_data.av1.synthetic import write_city_map, write_synthetic_sequences
    from kemp_data.conversion import convert_av1

    maps = work / "av1-maps"
    write_city_map(maps, blocks=3)
    raw = write_synthetic_sequences(work / "av1", 1, num_tracks=6, extent_m=300.0)
    return [lambda: convert_av1(raw, work / "shards-av1", map_dir=maps)]


def _av2_conversion_steps(work: Path) -> list[Step]:
    """What kemp-preprocess av2 runs: one synthetic scenario."""
    import numpy as np

    from kemp_data.av2.synthetic import write_synthetic_scenario
    from kemp_data.conversion import convert_av2

    raw = write_synthetic_scenario(work / "av2", np.random.default_rng(0), num_tracks=8)
    return [lambda: convert_av2([raw], work / "shards-av2")]


def _scoring_steps(work: Path) -> list[Step]:
    """What kemp-score runs after decoding: the Scene checks, the tracks, matching, the metrics."""
    from kemp_metrics.score.warmup import warm_scoring

    return [lambda: warm_scoring("protobuf", evaluate=True)]


def _argoverse_steps(work: Path) -> list[Step]:
    """What kemp-score --dataset av1 / av2 runs (kemp-preprocess av1 / av2 runs the conversion's kernels, with
    the same types: `_conversion_steps` compiles them)."""
    from kemp_metrics.score.warmup_argoverse import warm_argoverse_scoring

    return [lambda: warm_argoverse_scoring(work / "argoverse")]


# A task's steps: the first is what the command runs by default; the kernels of the later ones that the first
# does not call are compiled after all of the first's.
# The Argoverse conversions' kernels are the WOMD conversion's after its decoder (kemp-compile compiles them
# with those); a first run of theirs gets a helper of its own, which compiles only what they call.
TASKS: dict[str, Callable[[Path], list[Step]]] = {"preprocess": _conversion_steps, "score": _scoring_steps,
                                                   "preprocess-av1": _av1_conversion_steps,
                                                   "preprocess-av2": _av2_conversion_steps}


def _kemp_kernels() -> list[Any]:
    """Every kemp kernel (numba dispatcher) of the kemp_data and kemp_metrics modules imported so far."""
    from numba.core.registry import CPUDispatcher

    found: dict[int, Any] = {}
    for name, module in list(sys.modules.items()):
        if name.partition(".")[0] in ("kemp_data", "kemp_metrics"):
            for value in list(vars(module).values()):
                if isinstance(value, CPUDispatcher) and value.py_func.__module__.startswith(("kemp_data.",
                                                                                            "kemp_metrics.")):
                    found[id(value)] = value
    return list(found.values())


@contextlib.contextmanager
def _kernels_in_python(kernels: Sequence[Any], calls: list[Call]) -> Iterator[None]:
    """Within: each of `kernels` runs its Python function instead of compiling, and each call made from outside a
    kernel (on any thread) is appended to `calls` with its arguments. Each dispatcher's class is swapped for a
    subclass whose ``__call__`` does that, and swapped back on leaving; numba itself never sees it. The swap is
    the whole process's, so it is done only in processes of their own (the helper, kemp-compile's)."""
    import numpy as np

    nesting = threading.local()

    def kept(value: Any) -> Any:
        """A contiguous array copied as it is now (its writeable flag too, which is part of its numba type), so
        that what later steps do to it in place cannot reach the recorded call; anything else as it is."""
        if not isinstance(value, np.ndarray) or not (value.flags.c_contiguous or value.flags.f_contiguous):
            return value
        copy = value.copy(order="K")
        copy.flags.writeable = value.flags.writeable
        return copy

    def call(self: Any, *args: Any, **kwargs: Any) -> Any:
        depth = getattr(nesting, "depth", 0)
        if depth == 0:
            calls.append((self, tuple(kept(a) for a in args), {k: kept(v) for k, v in kwargs.items()}))
        nesting.depth = depth + 1
        try:
            return self.py_func(*args, **kwargs)
        finally:
            nesting.depth = depth

    classes = {id(k): type(k) for k in kernels}
    in_python = {cls: type(f"InPython{cls.__name__}", (cls,), {"__call__": call}) for cls in set(classes.values())}
    try:
        for k in kernels:
            k.__class__ = in_python[classes[id(k)]]
        yield
    finally:
        for k in kernels:
            k.__class__ = classes[id(k)]


def compile_order(steps: Sequence[Step], *, reverse_first: bool = True) -> list[Call]:
    """Run `steps` with kemp's kernels as Python functions (imports done first, so that every kernel is found)
    and return the kernel calls to compile from, one per kernel and argument types: the first step's in the
    reverse of its order (in its order where not `reverse_first`), then the later steps' new ones in theirs."""
    from numba import typeof

    kernels = _kemp_kernels()
    per_step: list[list[Call]] = []
    calls: list[Call] = []
    with _kernels_in_python(kernels, calls):
        for step in steps:
            start = len(calls)
            step()
            per_step.append(calls[start:])
    seen: set[tuple[int, tuple[Any, ...]]] = set()
    order = []
    first, *later = per_step
    for call in [*(reversed(first) if reverse_first else first), *(c for step in later for c in step)]:
        kernel, args, kwargs = call
        key = (id(kernel), tuple(typeof(a) for a in args) + tuple((k, typeof(v)) for k, v in sorted(kwargs.items())))
        if key not in seen:
            seen.add(key)
            order.append(call)
    return order


def _compile(task: str, work: Path) -> None:
    """The helper's work: `task`'s kernels compiled (or loaded, where cached) in `compile_order`, each by one
    call with the arguments the Python run gave it (the steps' builder imports their modules first)."""
    for kernel, args, kwargs in compile_order(TASKS[task](work)):
        kernel(*args, **kwargs)


def _rest_in_cache(task: str) -> bool:
    """Whether the kernels `task` needs after the decoder are cached (judged by its main one)."""
    if task.startswith("preprocess"):
        from kemp_data.vectorize.sample import kernels_in_cache
    else:
        from kemp_metrics.womd.metrics import kernels_in_cache
    return kernels_in_cache()


def is_cold(task: str) -> tuple[bool, bool]:
    """(the wire decoder `task`'s command runs is not in numba's cache (never, for the Argoverse conversions: they
    run none), the kernels `task` needs after it are not), for this numba, source and machine."""
    from kemp_data.womd import decoder_in_cache

    return task in ("preprocess", "score") and not decoder_in_cache(), not _rest_in_cache(task)


@contextlib.contextmanager
def compile_ahead(task: str, note: Callable[[str], None] | None) -> Iterator[None]:
    """Around a command's work. Where its kernels are not in numba's cache: the one-line note (where `note` is
    given: the commands give it where they show their progress bar), and, where the kernels after the decoder are to
    compile and there are two cores or more, the helper for `task` (a TASKS key). The command never waits for the
    helper: when it ends, done or failed, a helper still running is stopped (what it had not finished, a later run
    compiles)."""
    if task not in TASKS:
        raise ValueError(f"unknown warm-up task {task!r}")
    decoder_cold, rest_cold = is_cold(task)
    if not (decoder_cold or rest_cold):
        yield
        return
    if note is not None:
        note("kemp: first run with this numba cache: compiling kemp's kernels for this machine (once; later runs "
             "load them)")
    if not rest_cold or usable_cores() < 2 or os.environ.get(ENV_SWITCH, "1") == "0":
        yield
        return
    # The helper works in a folder of its own inside this one, which goes when the helper has ended, however
    # it ended (killed inside a compile, it cannot remove its own).
    with tempfile.TemporaryDirectory(prefix="kemp-warm-", ignore_cleanup_errors=True) as owner:
        helper = subprocess.Popen([sys.executable, "-m", "kemp_cli._warm", task, owner], stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            yield
        finally:
            if helper.poll() is None:
                helper.terminate()  # the helper ends through its cleanup on SIGTERM, between numba's steps
                try:
                    helper.wait(timeout=2)
                except subprocess.TimeoutExpired:  # inside one long compile: not worth waiting for
                    helper.kill()
            helper.wait()


# --- kemp-compile: every kernel of the main job compiled now, over several processes ---------------------------------

def _decoder_steps() -> list[Step]:
    """The wire decoder, as kemp-preprocess womd and kemp-score call it (maps and tracks only share a signature:
    one compile)."""
    from kemp_data.womd import decode_scenario
    from kemp_data.womd.synthetic import warm_up_payload

    payload = warm_up_payload(2)
    return [lambda: decode_scenario(payload, "numba"), lambda: decode_scenario(payload, "numba", tracks_only=True)]


def _units(calls: Sequence[Call]) -> list[list[Call]]:
    """`calls` grouped by kernel, in the order of each kernel's first call: one process compiles all of a kernel's
    signatures, since numba's cache index of a kernel is read, changed and written back without a lock (two
    signatures compiled at once in two processes could leave the index naming the other's code). Callees are
    compiled wherever their callers are; in the main job each kernel, callees included, has one signature
    (tests/cli/test_kernel_specializations.py), so two processes compiling one write the same entry."""
    units: dict[int, list[Call]] = {}
    for call in calls:
        units.setdefault(id(call[0]), []).append(call)
    return list(units.values())


def _describe(calls: Sequence[Call]) -> list[str]:
    """Each call as its kernel's name and argument types: what every kemp-compile process must agree on."""
    from numba import typeof

    return [f"{k.py_func.__module__}.{k.py_func.__qualname__}({', '.join(str(typeof(a)) for a in args)})"
            for k, args, _ in calls]


def _share(worker: int, counter: Any, results: Any, owner: str) -> None:
    """One kemp-compile process. Worker 0 compiles the wire decoder first (it cannot run as a Python function: its
    byte loads are numba intrinsics); then each takes the next kernel (`_units` of `compile_order` of scoring's,
    the conversion's and Argoverse scoring's steps, the same list in every process: each sends its description
    first, which the parent compares) until none is left. It works in a folder of its own inside `owner` (the
    parent's, removed by the parent). Messages, each with the worker's number: ("list", descriptions),
    ("kernel", name, seconds, compiled), then ("done",) or ("error", one line, traceback). Ctrl-C is the
    parent's (ignored here); SIGTERM ends the process through its cleanup."""
    import signal
    import traceback

    from numba.core import event

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop)
    sys.unraisablehook = _leave_if_stopped
    compiles = [0]

    class Count(event.Listener):
        def on_start(self, ev: Any) -> None:
            compiles[0] += 1

        def on_end(self, ev: Any) -> None:
            pass

    event.register("numba:compile", Count())
    current = ["recording the kernels' calls"]

    def run(name: str, fn: Callable[[], object]) -> None:
        current[0] = name
        before, start = compiles[0], time.perf_counter()
        fn()
        results.put((worker, "kernel", name, time.perf_counter() - start, compiles[0] > before))

    try:
        with _stoppable_folder("kemp-compile-", owner) as work:
            steps = [*_scoring_steps(work), *_conversion_steps(work), *_argoverse_steps(work)]
            if worker == 0:
                decode, decode_tracks = _decoder_steps()
                run("kemp_data.womd._wire._decode", lambda: (decode(), decode_tracks()))
                current[0] = "recording the kernels' calls"
            calls = compile_order(steps, reverse_first=False)
            results.put((worker, "list", _describe(calls)))
            units = _units(calls)
            while True:
                with counter.get_lock():
                    index = counter.value
                    counter.value += 1
                if index >= len(units):
                    break
                for kernel, args, kwargs in units[index]:
                    run(f"{kernel.py_func.__module__}.{kernel.py_func.__qualname__}",
                        functools.partial(kernel, *args, **kwargs))
        results.put((worker, "done"))
    except BaseException as exc:
        if _stopped:
            return
        line = (str(exc).strip().splitlines() or [""])[0]
        results.put((worker, "error", f"{current[0]}: {type(exc).__name__}: {line}", traceback.format_exc()))
    finally:
        # The work over (done, failed or stopped): a SIGTERM now (the parent stopping every process after one's
        # failure) ends this one as it is, not with a SystemExit raised into the interpreter's shutdown, which
        # prints "Exception ignored" on the command's stderr.
        signal.signal(signal.SIGTERM, signal.SIG_DFL)


def compile_all(workers: int, progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Compile (or load, where cached) every kernel kemp-preprocess (WOMD in both map layouts, AV1, AV2) and
    kemp-score (WOMD, AV1, AV2) need, in `workers` processes sharing them, into numba's cache; returns one record
    per kernel and argument types (`kernel`, `s`, `compiled`: whether this process compiled anything for it, else it
    was loaded from the cache or compiled earlier as another kernel's callee) in the order they finished;
    `progress(done)` after each. Raises RuntimeError, in one line, where a process fails (its traceback as the
    error's note) or dies, or where the processes disagree on what to compile; the others are then stopped."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no threads, no state of the caller
    counter, results = ctx.Value("i", 0), ctx.Queue()
    with tempfile.TemporaryDirectory(prefix="kemp-compile-", ignore_cleanup_errors=True) as owner:
        procs = [ctx.Process(target=_share, args=(i, counter, results, owner), daemon=True) for i in range(workers)]
        return _collect(procs, results, progress)


def _collect(procs: list[Any], results: Any, progress: Callable[[int], None] | None) -> list[dict[str, Any]]:
    """`compile_all`'s parent: start the processes, gather their messages, stop them all at the end."""
    import queue

    workers = len(procs)
    for proc in procs:
        proc.start()
    done: list[dict[str, Any]] = []
    lists: dict[int, list[str]] = {}
    finished: set[int] = set()
    try:
        while len(finished) < workers:
            try:
                worker, kind, *rest = results.get(timeout=0.5)
            except queue.Empty:
                for i, proc in enumerate(procs):
                    if i not in finished and proc.exitcode is not None:
                        how = (f"killed by signal {-proc.exitcode}" if proc.exitcode < 0 else
                               f"exit status {proc.exitcode}")
                        raise RuntimeError(f"compiling kemp's kernels: process {i} of {workers} died ({how}; out "
                                           "of memory?)") from None
                continue
            if kind == "kernel":
                done.append({"kernel": rest[0], "s": round(rest[1], 3), "compiled": rest[2]})
                if progress is not None:
                    progress(len(done))
            elif kind == "list":
                lists[worker] = rest[0]
                if any(other != rest[0] for other in lists.values()):
                    raise RuntimeError("compiling kemp's kernels: the processes recorded different kernel calls")
            elif kind == "error":
                error = RuntimeError(f"compiling kemp's kernels: {rest[0]}")
                if sys.version_info >= (3, 11):  # shown after the one line with -v/--verbose
                    error.add_note(f"in process {worker} of {workers}:\n{rest[1]}")
                raise error
            else:
                finished.add(worker)
    finally:
        for i, proc in enumerate(procs):
            if i not in finished and proc.is_alive():  # one that said "done" is ending by itself
                proc.terminate()  # ends through its cleanup, between two of numba's steps
        for proc in procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()  # still inside one compile (compile_all then removes its folder)
                proc.join()
    return done


_stopped: list[int] = []


def _stop(signum: int, frame: object) -> None:
    """SIGTERM: stop what runs, once (a second signal does not interrupt the cleanup of the first)."""
    if _stopped:
        return
    _stopped.append(signum)
    raise SystemExit(0)


def _leave_if_stopped(unraisable: Any) -> None:
    """The `sys.unraisablehook` of a kemp-compile process, and of a helper working in its command's folder: a stop
    (`_stop`'s SystemExit) that lands inside a callback from C, numba's LLVM object-cache notification say,
    cannot unwind through it: Python would print "Exception ignored on calling ctypes callback function ...
    SystemExit: 0" (on kemp-compile's stderr) and go on compiling, while the parent waits before it kills.
    Such a process leaves at once instead (its folder is inside the parent's, which the parent removes; numba
    writes its cache files under temporary names, so none is left half-written). Anything else: Python's hook."""
    if _stopped and isinstance(unraisable.exc_value, SystemExit):
        os._exit(0)
    sys.__unraisablehook__(unraisable)


@contextlib.contextmanager
def _stoppable_folder(prefix: str, parent: str | None = None) -> Iterator[Path]:
    """A temporary folder (in `parent`, else the system's) that is removed however the process ends short of
    SIGKILL: SIGTERM (`_stop`) is held back while the folder is made and while it is removed, so that it neither
    lands between the folder's making and this process knowing it nor interrupts the removal (a SIGTERM held
    back is raised once the folder is gone). The caller has set `_stop` as the SIGTERM handler."""
    term = {signal.SIGTERM}
    signal.pthread_sigmask(signal.SIG_BLOCK, term)
    try:
        folder = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    except BaseException:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, term)
        raise
    try:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, term)  # a SIGTERM held back meanwhile is raised here
        yield folder
    finally:
        signal.pthread_sigmask(signal.SIG_BLOCK, term)
        try:
            shutil.rmtree(folder, ignore_errors=True)
            if folder.exists():
                print(f"kemp: could not remove the temporary folder {folder}", file=sys.stderr)
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, term)


def main(argv: list[str]) -> int:
    """The helper (``python -m kemp_cli._warm TASK [FOLDER]``): run one task on a tiny synthetic scenario in a
    temporary folder (inside FOLDER where given: the command's, which it removes whatever became of the helper),
    removed on SIGTERM too.
    Stopped, it exits with 0 whatever it was doing (the SystemExit may surface as another error, e.g. an
    ImportError when the signal lands in an extension module's import)."""
    task, *owner = argv  # the folder to work in (the command's), else the system's temporary folder
    signal.signal(signal.SIGTERM, _stop)
    if owner:  # the command removes the folder: a stop that cannot unwind may leave at once
        sys.unraisablehook = _leave_if_stopped
    try:
        with _stoppable_folder("kemp-warm-", *owner) as work:
            _compile(task, work)
    except BaseException:
        if _stopped:
            return 0
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
