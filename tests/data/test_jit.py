"""kemp_data.jit: kernels split over threads (`run_split`), how many (`kernel_threads`), and no numba parallel
kernel anywhere in kemp."""

from __future__ import annotations

import importlib
import pkgutil
import subprocess
import sys
import threading
from functools import partial

import numba
import numpy as np
import pytest
from numba.core.registry import CPUDispatcher

from kemp_data.cores import usable_cores
from kemp_data.jit import kernel_threads, njit, run_split, set_kernel_threads


@njit(nogil=True)
def _fill(out, start, stop):
    for i in range(start, stop):
        acc = 0.0
        for j in range(2000):
            acc += np.sqrt(i + j)
        out[i] = acc


@pytest.fixture
def threads():
    """set_kernel_threads for one test, then back to the default."""
    yield set_kernel_threads
    set_kernel_threads(None)


def _ranges(n: int, grain: int = 64) -> tuple[list[tuple[int, int]], set[int]]:
    seen, idents, lock = [], set(), threading.Lock()

    def run(start: int, stop: int) -> None:
        with lock:
            seen.append((start, stop))
            idents.add(threading.get_ident())

    run_split(run, n, grain=grain)
    return sorted(seen), idents


@pytest.mark.parametrize("n", [0, 1, 63, 64, 127, 128, 129, 1000, 4097])
@pytest.mark.parametrize("count", [1, 2, 3, 8])
def test_ranges_cover_each_index_once(threads, n, count):
    threads(count)
    ranges, idents = _ranges(n)
    covered = np.zeros(n, np.int64)
    for a, b in ranges:
        assert 0 <= a < b <= n
        covered[a:b] += 1
    assert (covered == 1).all()
    assert len(ranges) == (0 if n == 0 else max(1, min(count, n // 64)))
    assert all(b - a >= 64 for a, b in ranges) or len(ranges) <= 1
    assert len(idents) <= len(ranges)  # a pool thread done with one range may take the next
    if ranges:
        assert threading.get_ident() in idents  # the first range runs on the calling thread


def test_a_small_input_stays_on_the_calling_thread(threads):
    threads(8)
    ranges, idents = _ranges(100, grain=64)
    assert ranges == [(0, 100)] and idents == {threading.get_ident()}


def test_a_nogil_kernel_gives_the_same_values_on_any_number_of_threads(threads):
    n = 5000
    results = []
    for count in (1, 2, 4):
        threads(count)
        out = np.full(n, np.nan)
        run_split(partial(_fill, out), n)
        results.append(out)
    assert not np.isnan(results[0]).any()
    for other in results[1:]:
        np.testing.assert_array_equal(other, results[0])


@pytest.mark.parametrize("failing", [0, 2500])
def test_an_exception_of_any_range_is_raised(threads, failing):
    threads(2)
    done = []

    def run(start: int, stop: int) -> None:
        if start <= failing < stop:
            raise ValueError(f"range {start}:{stop}")
        done.append((start, stop))

    with pytest.raises(ValueError, match="range"):
        run_split(run, 5000)
    assert len(done) == 1  # the other range ran to its end before the error was raised


def test_kernel_threads_defaults(threads, monkeypatch):
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    assert kernel_threads() == usable_cores() >= 1
    threads(3)
    assert kernel_threads() == 3
    threads(None)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")
    monkeypatch.setattr(numba.config, "NUMBA_NUM_THREADS", 1)
    assert kernel_threads() == 1
    with pytest.raises(ValueError, match="at least 1"):
        set_kernel_threads(0)


def test_numba_num_threads_in_the_environment_is_kernel_threads():
    """NUMBA_NUM_THREADS, numba's own variable for the threads its kernels use, means the same for kemp's."""
    code = "from kemp_data.jit import kernel_threads; print(kernel_threads())"
    env = {"NUMBA_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "1"


def _kemp_dispatchers():
    names = []
    for package in ("kemp_data", "kemp_metrics"):
        root = importlib.import_module(package)
        names += [m.name for m in pkgutil.walk_packages(root.__path__, f"{package}.")]
    for name in names:
        module = importlib.import_module(name)
        for value in vars(module).values():
            if isinstance(value, CPUDispatcher) and value.py_func.__module__ == name:
                yield name, value


def test_no_kemp_kernel_is_a_numba_parallel_kernel():
    """A parallel kernel costs seconds more to compile on a first run and starts numba's threading layer, which
    must not run in a process that forks (the scoring workers' fork server): kemp splits work with run_split."""
    kernels = {f"{name}.{d.py_func.__name__}": d for name, d in _kemp_dispatchers()}
    assert len(kernels) > 40 and "kemp_metrics.womd._kernels.evaluate_units" in kernels  # the walk found them
    assert sorted(name for name, d in kernels.items() if d.targetoptions.get("parallel")) == []

