"""A user's first run: compiling kemp's numba kernels on two cores instead of one.

kemp's kernels are compiled once per machine (and per numba cache) and loaded from numba's on-disk cache by
every later run. On a cold cache a WOMD command compiles the wire decoder first, its largest kernel, and the
other kernels after it. `compile_ahead` says so in one line and, where both are to compile, starts a helper
process (``python -m kemp_cli._warm TASK``) that meanwhile compiles those other kernels. The helper runs the
command's steps on one tiny synthetic scenario (decoded with the protobuf reference decoder instead) once with
every kemp kernel running as its plain Python function (a tenth of a second), recording each kernel call made
from outside a kernel with its very arguments; then it compiles the kernels by calling them with those
arguments, so with the command's own types, in the reverse of the order the command needs them. The command,
done with its decoder, needs them first first: the two meet in the middle instead of compiling the same
kernels at the same time (docs/benchmarks.md#compile-order). When the command reaches a kernel the helper has
compiled, numba loads it from the cache. Where the command gets there first it compiles the kernel itself and
the helper then loads it; the results are the same either way (numba writes each cache file atomically). The
command never waits for the helper: one still running when the command ends is stopped. On a warm cache
nothing happens at all, and ``KEMP_COMPILE_AHEAD=0`` turns the helper off.

`compile_all` (``kemp-compile``) compiles every kernel of both commands before any run, the same recorded calls
shared out over one process per core (docs/benchmarks.md#kemp-compile).
"""

from __future__ import annotations

import contextlib
import functools
import os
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


def _scoring_steps(work: Path) -> list[Step]:
    """What kemp-score runs after decoding: the Scene checks, the tracks, matching, the metrics."""
    from kemp_metrics.score.warmup import warm_scoring

    return [lambda: warm_scoring("protobuf", evaluate=True)]


# A task's steps: the first is what the command runs by default; the kernels of the later ones that the first
# does not call are compiled after all of the first's.
TASKS: dict[str, Callable[[Path], list[Step]]] = {"preprocess": _conversion_steps, "score": _scoring_steps}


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
    subclass whose ``__call__`` does that, and swapped back on leaving; numba itself never sees it."""
    nesting = threading.local()

    def call(self: Any, *args: Any, **kwargs: Any) -> Any:
        depth = getattr(nesting, "depth", 0)
        if depth == 0:
            calls.append((self, args, kwargs))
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
    if task == "preprocess":
        from kemp_data.vectorize.sample import kernels_in_cache
    else:
        from kemp_metrics.womd.metrics import kernels_in_cache
    return kernels_in_cache()


def is_cold(task: str) -> tuple[bool, bool]:
    """(the wire decoder is not in numba's cache, the kernels `task` needs after it are not), for this numba,
    source and machine."""
    from kemp_data.womd import decoder_in_cache

    return not decoder_in_cache(), not _rest_in_cache(task)


@contextlib.contextmanager
def compile_ahead(task: str, note: Callable[[str], None] | None) -> Iterator[None]:
    """Around a command's work. Where its kernels are not in numba's cache: the one-line note (where `note` is
    given: the commands give it where they show their progress bar), and, where the decoder and the rest are
    both to compile and there are two cores or more, the helper for `task` (a TASKS key). The command never
    waits for the helper: when it ends, done or failed, a helper still running is stopped (what it had not
    finished, a later run compiles)."""
    if task not in TASKS:
        raise ValueError(f"unknown warm-up task {task!r}")
    decoder_cold, rest_cold = is_cold(task)
    if not (decoder_cold or rest_cold):
        yield
        return
    if note is not None:
        note("kemp: first run with this numba cache: compiling kemp's kernels for this machine (once; later runs "
             "load them)")
    if not (decoder_cold and rest_cold) or usable_cores() < 2 or os.environ.get(ENV_SWITCH, "1") == "0":
        yield
        return
    helper = subprocess.Popen([sys.executable, "-m", "kemp_cli._warm", task], stdin=subprocess.DEVNULL,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield
    finally:
        if helper.poll() is None:
            helper.terminate()  # the helper cleans up on SIGTERM (its temporary folder)
        helper.wait()


# --- kemp-compile: every kernel of the main job compiled now, over several processes ---------------------------------

def _decoder_steps() -> list[Step]:
    """The wire decoder, as kemp-preprocess womd and kemp-score call it (maps and tracks only share a signature:
    one compile)."""
    from kemp_data.womd import decode_scenario
    from kemp_data.womd.synthetic import warm_up_payload

    payload = warm_up_payload(2)
    return [lambda: decode_scenario(payload, "numba"), lambda: decode_scenario(payload, "numba", tracks_only=True)]


def _share(worker: int, counter: Any, results: Any) -> None:
    """One kemp-compile process: worker 0 compiles the wire decoder first (it cannot run as a Python function:
    its byte loads are numba intrinsics); then each takes the next kernel call of `compile_order` of the
    conversion's and the scoring's steps (the same list in every process) until none is left. Puts one
    ("kernel", name, seconds, compiled) per kernel, then ("done",) or ("error", message)."""
    from numba.core import event

    compiles = [0]

    class Count(event.Listener):
        def on_start(self, ev: Any) -> None:
            compiles[0] += 1

        def on_end(self, ev: Any) -> None:
            pass

    event.register("numba:compile", Count())

    def run(name: str, fn: Callable[[], object]) -> None:
        before, start = compiles[0], time.perf_counter()
        fn()
        results.put(("kernel", name, time.perf_counter() - start, compiles[0] > before))

    try:
        with tempfile.TemporaryDirectory(prefix="kemp-compile-") as tmp:
            work = Path(tmp)
            steps = [*_scoring_steps(work), *_conversion_steps(work)]
            if worker == 0:
                decode, decode_tracks = _decoder_steps()
                run("kemp_data.womd._wire._decode", lambda: (decode(), decode_tracks()))
            calls = compile_order(steps, reverse_first=False)
            while True:
                with counter.get_lock():
                    index = counter.value
                    counter.value += 1
                if index >= len(calls):
                    break
                kernel, args, kwargs = calls[index]
                run(f"{kernel.py_func.__module__}.{kernel.py_func.__qualname__}", functools.partial(kernel, *args,
                                                                                                   **kwargs))
        results.put(("done",))
    except BaseException as exc:  # said in the parent's one line
        results.put(("error", f"{type(exc).__name__}: {exc}"))


def compile_all(workers: int, progress: Callable[[int], None] | None = None) -> list[dict[str, Any]]:
    """Compile (or load, where cached) every kernel kemp-preprocess womd (both map layouts) and kemp-score of WOMD
    predictions need, in `workers` processes sharing them, into numba's cache; returns one record per kernel
    (`kernel`, `s`, `compiled`) in the order they finished. `progress(done)` after each. Raises RuntimeError with
    the failing process's error."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")  # fresh interpreters: no threads, no state of the caller
    counter, results = ctx.Value("i", 0), ctx.Queue()
    procs = [ctx.Process(target=_share, args=(i, counter, results), daemon=True) for i in range(workers)]
    for proc in procs:
        proc.start()
    done: list[dict[str, Any]] = []
    try:
        running = workers
        while running:
            message = results.get()
            if message[0] == "kernel":
                done.append({"kernel": message[1], "s": round(message[2], 3), "compiled": message[3]})
                if progress is not None:
                    progress(len(done))
            elif message[0] == "error":
                raise RuntimeError(f"compiling kemp's kernels: {message[1]}")
            else:
                running -= 1
    finally:
        for proc in procs:
            if proc.is_alive():
                proc.terminate()
            proc.join()
    return done


_stopped: list[int] = []


def _stop(signum: int, frame: object) -> None:
    _stopped.append(signum)
    raise SystemExit(0)


def main(argv: list[str]) -> int:
    """The helper: run one task on a tiny synthetic scenario in a temporary folder (removed on SIGTERM too).
    Stopped, it exits with 0 whatever it was doing (the SystemExit may surface as another error, e.g. an
    ImportError when the signal lands in an extension module's import)."""
    (task,) = argv
    signal.signal(signal.SIGTERM, _stop)
    try:
        with tempfile.TemporaryDirectory(prefix="kemp-warm-") as tmp:
            _compile(task, Path(tmp))
    except BaseException:
        if _stopped:
            return 0
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
