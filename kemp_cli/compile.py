"""`kemp-compile`: compile kemp's numba kernels into numba's cache now, instead of on a first run."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import click

from kemp_cli._common import (
    CONTEXT,
    Output,
    count_bar,
    fail_on_error,
    json_option,
    progress_option,
    quiet_option,
    show_progress,
    sigterm_as_interrupt,
    verbose_option,
    version_option,
    workers_option,
)
from kemp_cli._exit import FastExitCommand
from kemp_data.cores import usable_cores


@click.command(cls=FastExitCommand, context_settings=CONTEXT)
@version_option
@workers_option("Processes that share the compiling [default: one per usable core]; the cache is the same for any "
                "number.", default=None)
@json_option("Write each kernel and argument types (its name, seconds, whether this run compiled it)")
@progress_option
@quiet_option
@verbose_option
def main(workers: int | None, json_path: Path | None, progress: bool | None, quiet: bool) -> None:
    """Compile the kernels of kemp-preprocess and kemp-score (WOMD, AV1, AV2) for this machine.

    numba compiles each kernel once per machine and numba cache and loads it from the cache in every later run;
    a first run compiles them itself, several seconds more (docs/benchmarks.md#compile-order). Run this once
    after installing, in an image's build or before a cluster job, so that no run pays that; NUMBA_CACHE_DIR
    chooses the cache, as for every command.

    \b
    Example:
      kemp-compile
    """
    from kemp_cli._warm import compile_all

    output = Output(quiet, json_path)
    processes = workers if workers is not None else usable_cores()
    with fail_on_error(), sigterm_as_interrupt():
        start = time.perf_counter()
        with count_bar(desc="compiling", unit="kernel", disable=not show_progress(progress, quiet)) as update:
            kernels = compile_all(processes, update)
        wall = time.perf_counter() - start
        compiled = sum(k["compiled"] for k in kernels)
        output.json({"workers": processes, "wall_s": round(wall, 3), "compiled": compiled,
                     "loaded": len(kernels) - compiled, "kernels": kernels})
    output.say(f"{len(kernels)} kernels ready in numba's cache ({compiled} compiled now, {len(kernels) - compiled} "
               f"loaded) in {wall:.1f} s, {processes} process{'es' if processes > 1 else ''}: kemp-preprocess and "
               "kemp-score load them")

if __name__ == "__main__":
    sys.exit(main())
