"""`WriteThread`: writes in order on one thread, at most one at a time, errors raised in the caller."""

from __future__ import annotations

import threading
import time

import pytest

from kemp_data.io.write_thread import WriteThread


def test_writes_run_in_order_on_one_thread():
    done: list[tuple[int, str]] = []

    def write(i: int) -> None:
        time.sleep(0.002 * (i % 3))  # uneven lengths: the order must not depend on them
        done.append((i, threading.current_thread().name))

    with WriteThread() as writes:
        for i in range(20):
            writes.submit(write, i)
        writes.wait()
    assert [i for i, _ in done] == list(range(20))
    names = {name for _, name in done}
    assert len(names) == 1 and names.pop().startswith("kemp-write")


def test_at_most_one_write_at_a_time():
    running, most = [0], [0]
    lock = threading.Lock()

    def write() -> None:
        with lock:
            running[0] += 1
            most[0] = max(most[0], running[0])
        time.sleep(0.005)
        with lock:
            running[0] -= 1

    with WriteThread() as writes:
        for _ in range(5):
            writes.submit(write)
            assert running[0] <= 1
    assert most[0] == 1


def test_an_error_is_raised_at_the_next_submit_or_wait():
    calls: list[int] = []

    def fail() -> None:
        raise OSError(28, "No space left on device")

    writes = WriteThread()
    writes.submit(fail)
    with pytest.raises(OSError, match="No space left"):
        writes.submit(calls.append, 1)
    assert calls == []  # nothing more is written after a failed write
    writes.submit(fail)
    with pytest.raises(OSError, match="No space left"):
        writes.wait()
    writes.close()


def test_settle_drops_the_error_and_close_stops_the_thread():
    writes = WriteThread()
    writes.submit(lambda: (_ for _ in ()).throw(ValueError("late")))
    writes.settle()
    writes.wait()  # nothing left to raise
    writes.close()
    assert not [t for t in threading.enumerate() if t.name.startswith("kemp-write") and t.is_alive()]


def test_disabled_runs_each_write_at_once_in_the_caller():
    seen: list[str] = []
    with WriteThread(enabled=False) as writes:
        writes.submit(lambda: seen.append(threading.current_thread().name))
        assert seen == [threading.current_thread().name]
        with pytest.raises(KeyError):
            writes.submit({}.__getitem__, "x")
