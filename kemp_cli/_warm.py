"""A user's first run: compiling kemp's numba kernels on two cores instead of one.

kemp's kernels are compiled once per machine (and per numba cache) and loaded from numba's on-disk cache by
every later run. On a cold cache a WOMD command compiles the wire decoder first, its largest kernel, and the
other kernels after it. `compile_ahead` says so in one line and, where both are to compile, starts a helper
process (``python -m kemp_cli._warm TASK``) that meanwhile compiles those other kernels, by running the same
steps on one tiny synthetic scenario decoded with the protobuf reference decoder instead; when the command
reaches a kernel the helper has compiled, numba loads it from the cache. Where the command gets there first it
compiles the kernel itself and the helper then loads it; the results are the same either way (numba writes each
cache file atomically). The command never waits for the helper: one still running when the command ends is
stopped. On a warm cache nothing happens at all, and ``KEMP_COMPILE_AHEAD=0`` turns the helper off.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

from kemp_data.cores import usable_cores

__all__ = ["ENV_SWITCH", "TASKS", "compile_ahead", "is_cold"]

ENV_SWITCH = "KEMP_COMPILE_AHEAD"  # "0": no helper process (the command compiles everything itself)


def _warm_conversion(work: Path) -> None:
    """What kemp-preprocess womd runs after decoding: the Scene checks, vectorizing (both map layouts), the
    shards."""
    from kemp_data.conversion import ConversionOptions, convert_womd
    from kemp_data.io.tfrecord import write_tfrecord
    from kemp_data.womd.synthetic import warm_up_payload

    raw = work / "warm-up.tfrecord"
    write_tfrecord(raw, [warm_up_payload(2)], overwrite=True)
    convert_womd([raw], work / "shards", decoder="protobuf")
    convert_womd([raw], work / "shards-table", options=ConversionOptions(map_layout="table"), decoder="protobuf")


def _warm_scoring(work: Path) -> None:
    """What kemp-score runs after decoding: the Scene checks, the tracks, matching, the metrics."""
    from kemp_metrics.score.warmup import warm_scoring

    warm_scoring("protobuf", evaluate=True)


TASKS: dict[str, Callable[[Path], None]] = {"preprocess": _warm_conversion, "score": _warm_scoring}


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
            TASKS[task](Path(tmp))
    except BaseException:
        if _stopped:
            return 0
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
