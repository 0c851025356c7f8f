"""Benchmark: this machine's ceilings for a pass over bytes, one core: memcpy, one CRC-32C pass, a page-cache read.

    python bench/bench_limits.py [--mb 256] [--rounds 5] [--json FILE]

Every figure in docs/benchmarks.md that is a rate over bytes (the ground-truth read, the wire decoder,
conversion) is bounded by these: a pass that must look at every byte (the TFRecord CRCs) cannot beat one
CRC-32C pass, and nothing that touches every byte beats memcpy. Measured on one buffer of --mb MB:

  - memcpy: `numpy.copyto` into a second buffer of the same size (read + write; the figure is the bytes copied);
  - read: one large array summed as uint64 words (a read-only pass through the caches and memory);
  - CRC-32C: `google_crc32c.value` over the buffer (the library kemp's TFRecord reader uses; hardware CRC
    instructions where the CPU has them), whole and in 1 MB pieces (a record's size) with `extend`;
  - page-cache read: a file of --mb MB written to a temporary folder and read back (after one warm read)
    with `readinto` into a preallocated buffer, in 16 MB reads (the reader's largest).

Prints one row per pass: the median and best GB/s over --rounds. Then what the second core adds: memcpy and the
CRC-32C pass again in two processes at once (each its own buffer, started together), each process's rate
against one process alone, in the same run (a guest's two CPUs may share a physical core or its memory
bandwidth: then two workers do less than twice the work of one).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import google_crc32c
import numpy as np


def _rate(fn: Callable[[], object], nbytes: int, rounds: int) -> list[float]:
    fn()  # warm: page faults, caches
    out = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn()
        out.append(nbytes / (time.perf_counter() - start) / 1e9)
    return out


def _pass_rates(kind: str, mb: int, rounds: int, start: object | None = None) -> list[float]:
    """GB/s of `rounds` passes of `kind` ("memcpy" or "crc") over a buffer of its own; `start`: a barrier to wait
    at first (two processes then run together)."""
    n = mb << 20
    src = np.random.default_rng(1).integers(0, 256, n, dtype=np.uint8)
    dst = np.empty_like(src)
    data = src.tobytes()
    fn = (lambda: np.copyto(dst, src)) if kind == "memcpy" else (lambda: google_crc32c.value(data))
    if start is not None:
        start.wait()  # type: ignore[attr-defined]
    return _rate(fn, n, rounds)


def _in_process(kind: str, mb: int, rounds: int, start: object, out: object) -> None:
    out.put(_pass_rates(kind, mb, rounds, start))  # type: ignore[attr-defined]


def two_at_once(kind: str, mb: int, rounds: int) -> tuple[list[float], list[float]]:
    """(one process alone, the two processes' rates together): GB/s of each process's passes."""
    ctx = mp.get_context("spawn")
    alone = _pass_rates(kind, mb, rounds)
    start, out = ctx.Barrier(2), ctx.Queue()
    procs = [ctx.Process(target=_in_process, args=(kind, mb, rounds, start, out)) for _ in range(2)]
    for p in procs:
        p.start()
    both = [r for _ in procs for r in out.get(timeout=600)]
    for p in procs:
        p.join()
    return alone, both


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mb", type=int, default=256, help="buffer size in MB (well above the L3 cache)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--json", type=Path, help="also write every measurement here")
    args = ap.parse_args()
    n = args.mb << 20
    rng = np.random.default_rng(0)
    src = rng.integers(0, 256, n, dtype=np.uint8)
    dst = np.empty_like(src)
    data = src.tobytes()
    words = src.view(np.uint64)
    piece = 1 << 20
    views = [memoryview(data)[i:i + piece] for i in range(0, n, piece)]

    def crc_pieces() -> int:
        c = 0
        for v in views:
            c = google_crc32c.extend(c, v)
        return c

    rows: dict[str, list[float]] = {
        "memcpy (numpy.copyto)": _rate(lambda: np.copyto(dst, src), n, args.rounds),
        "read pass (sum of uint64 words)": _rate(lambda: int(words.sum()), n, args.rounds),
        "CRC-32C, one call (google_crc32c.value)": _rate(lambda: google_crc32c.value(data), n, args.rounds),
        "CRC-32C, 1 MB pieces (google_crc32c.extend)": _rate(crc_pieces, n, args.rounds),
    }
    with tempfile.TemporaryDirectory(prefix="kemp-limits-") as tmp:
        path = Path(tmp) / "buffer.bin"
        path.write_bytes(data)
        buf = bytearray(16 << 20)
        view = memoryview(buf)

        def read_file() -> int:
            total = 0
            with open(path, "rb", buffering=0) as f:
                while k := f.readinto(view):
                    total += k
            return total

        rows["page-cache read (readinto, 16 MB reads)"] = _rate(read_file, n, args.rounds)

    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
    print(f"one core, a {args.mb} MB buffer, {args.rounds} rounds; {machine}; "
          f"google-crc32c {'C extension' if google_crc32c.implementation == 'c' else 'pure Python'}")
    print(f"| {'pass':<44} | median GB/s | best GB/s |")
    print(f"|{'-' * 46}|---:|---:|")
    for name, values in rows.items():
        print(f"| {name:<44} | {statistics.median(values):.2f} | {max(values):.2f} |")
    two = {kind: two_at_once(kind, args.mb, args.rounds) for kind in ("memcpy", "crc")}
    print()
    print("two processes at once, each on its own buffer (the same run): GB/s of each process")
    print("| pass | one process alone, median | each of two at once, median | two at once / one alone |")
    print("|---|---:|---:|---:|")
    for kind, (alone, both) in two.items():
        a, b = statistics.median(alone), statistics.median(both)
        print(f"| {'memcpy (numpy.copyto)' if kind == 'memcpy' else 'CRC-32C, one call'} | {a:.2f} | {b:.2f} | "
              f"{2 * b / a:.2f}x |")
    if args.json:
        args.json.write_text(json.dumps({"machine": machine, "mb": args.mb, "gb_per_s": rows,
                                         "two_at_once": {k: {"alone": a, "each_of_two": b}
                                                         for k, (a, b) in two.items()}}, indent=1))


if __name__ == "__main__":
    sys.exit(main())
