"""Fuzz the numba wire decoder alone, in its own process (`python fuzz_worker.py SEED COUNT`).

Run by tests/data/womd/test_fuzz_scenario.py with NUMBA_BOUNDSCHECK=1 (an out-of-bounds access becomes an
IndexError instead of a silent read or a segfault) and with the default build: a crash shows as the exit
signal, a hang as the timeout. Each payload must decode or raise ValueError; anything else exits 3 with
the payload in hex.
"""

from __future__ import annotations

import os
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/, for the _support package

import numpy as np

from kemp_data.womd._wire import decode_scenario_arrays

from _support import wirefuzz


def _probe_boundscheck() -> bool:
    """True if numba checks bounds in this process (the probe indexes past the end of its array)."""
    import numba

    probe = numba.njit(lambda a, i: a[i])
    try:
        probe(np.zeros(1), 5)
    except IndexError:
        return True
    return False


def main(seed: int, count: int) -> int:
    if os.environ.get("NUMBA_BOUNDSCHECK") == "1" and not _probe_boundscheck():
        print("NUMBA_BOUNDSCHECK=1 but an out-of-bounds index was not caught", flush=True)
        return 4
    rng = random.Random(seed)
    bases = wirefuzz.base_payloads()
    t0 = time.perf_counter()
    decode_scenario_arrays(bases[0])  # compile
    compiled = time.perf_counter() - t0
    outcomes = {"ok": 0, "ValueError": 0}
    for i in range(count):
        r = rng.random()
        if r < 0.1:
            payload = rng.randbytes(rng.randrange(64))
        else:
            payload = wirefuzz.mutate(rng.choice(bases), rng, rounds=1 + (i % 4))
        for tracks_only in (False, True):
            try:
                d = decode_scenario_arrays(payload, tracks_only)
                for value in d.values():  # the arrays are what the bytes say, cut to the rows filled
                    if isinstance(value, np.ndarray) and value.dtype.kind == "f":
                        value.sum()
                outcomes["ok"] += 1
            except ValueError:
                outcomes["ValueError"] += 1
            except BaseException as exc:  # IndexError from the bounds checker, or anything unexpected
                print(f"payload {i} ({tracks_only=}): {type(exc).__name__}: {exc}\n{payload.hex()}", flush=True)
                return 3
    boundscheck = os.environ.get("NUMBA_BOUNDSCHECK", "")
    print(f"boundscheck={boundscheck!r} compiled in {compiled:.1f} s, {outcomes}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(int(sys.argv[1]), int(sys.argv[2])))
