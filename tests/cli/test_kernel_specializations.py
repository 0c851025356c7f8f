"""A cold start compiles each kernel once per argument types: never once more because a caller passed a Python
int constant, which numba types as a literal (Literal[int](0)) and compiles a specialization for (each one
~0.1-0.4 s of a user's first run; docs/benchmarks.md#start-up), and, in the main job's commands, once in all."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from _support.paths import REPO_ROOT

CHILD = r"""
import json, sys
from numba.core.registry import CPUDispatcher
from kemp_cli.preprocess import main as preprocess
from kemp_cli.predict import main as predict
from kemp_cli.score import main as score

work = sys.argv[1]
for main, args in ((preprocess, ["womd", sys.argv[2], "--out", work + "/shards", "-q"]),
                   (predict, ["--baseline", "constant-velocity", work + "/shards", "--out", work + "/cv.parquet",
                              "-q"]),
                   (score, [work + "/cv.parquet", "-g", sys.argv[2], "-q"]),
                   (score, [work + "/cv.parquet", "-g", work + "/shards", "-q"])):
    try:
        main(args)
    except SystemExit as exc:
        assert not exc.code, (args, exc.code)
found = {}
for name, module in list(sys.modules.items()):
    if name.startswith("kemp"):
        for value in vars(module).values():
            if isinstance(value, CPUDispatcher):
                found[f"{value.py_func.__module__}.{value.py_func.__qualname__}"] = [str(s) for s in value.signatures]
print(json.dumps(found))
"""


@pytest.mark.slow  # a cold compile of every kernel of kemp-preprocess and kemp-score (~20 s)
def test_no_kernel_is_compiled_again_for_a_literal_argument(tmp_path: Path) -> None:
    # Every kernel compiled in this process: no helper compiling some of them ahead (kemp_cli._warm).
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "KEMP_COMPILE_AHEAD": "0"}
    proc = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path), str(REPO_ROOT / "fixtures" / "womd")],
                          env=env, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    kernels = json.loads(proc.stdout.strip().splitlines()[-1])
    assert sum(map(len, kernels.values())) > 40  # the cold run compiled the nested kernels too
    twice = {name: sigs for name, sigs in kernels.items() if len(sigs) > 1 and any("Literal" in s for s in sigs)}
    assert not twice
    # and none for a second dtype either (the Scene checks take their codes as int32, their ids as int64)
    assert {name: sigs for name, sigs in kernels.items() if len(sigs) > 1} == {}
