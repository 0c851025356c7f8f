"""Executors run shard tasks: ``submit(fn, *args) -> handle``, ``wait(handles) -> finished handles``,
``result(handle)``, ``close()``. Local worker processes (a forkserver pool) or Ray tasks (a local instance or
a cluster); either gives the bytes of a one-worker run."""

from __future__ import annotations

import contextlib
import os
import queue
import socket
import threading
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from kemp_data.conversion.plan import Job
from kemp_data.conversion.results import ConversionError, WorkerDied
from kemp_data.conversion.worker import init_worker, write_shard
from kemp_data.io.pool import WorkerProcesses, start_context

EXECUTORS = ("local", "ray")
# What the local workers' fork server imports once: the conversion, every adapter, the warmed-up kernels.
PRELOAD = ("kemp_data.conversion.run", "kemp_data.womd", "kemp_data.av1", "kemp_data.av2",
           "kemp_data.conversion._warmup")


class ProcessExecutor:
    def __init__(self, workers: int, on_progress: Callable[[str, int, int], None]) -> None:
        # A fork server (workers do not inherit the driver's threads: progress bar, pyarrow pools) that imports
        # the conversion once, so that each worker starts warm.
        ctx = start_context("forkserver", preload=PRELOAD)
        self._queue = ctx.Queue()
        self._pool = WorkerProcesses(workers, context=ctx, initializer=init_worker,
                                     initargs=(self._queue, os.getpid()))
        self._stop = threading.Event()
        self._drain = threading.Thread(target=self._drain_progress, args=(on_progress,), daemon=True)
        self._drain.start()

    def _drain_progress(self, on_progress: Callable[[str, int, int], None]) -> None:
        while not self._stop.is_set():
            try:
                key, nbytes, scenarios = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            on_progress(key, nbytes, scenarios)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._pool.submit(fn, *args)

    def wait(self, handles: list[Any]) -> list[Any]:
        return list(wait(handles, timeout=0.5, return_when=FIRST_COMPLETED).done)

    def result(self, handle: Any) -> Any:
        try:
            return handle.result()
        except BrokenProcessPool:
            raise WorkerDied("a worker process died (killed, or out of memory?)") from None

    def close(self, *, abort: bool) -> None:
        self._pool.close(abort=abort)
        self._stop.set()
        self._drain.join(timeout=2)
        with contextlib.suppress(Exception):
            while True:  # progress sent after the last drain
                self._queue.get_nowait()
        self._queue.close()
        self._queue.join_thread()


def unreachable(address: str, timeout: float = 5.0) -> str | None:
    """Why nothing answers at a Ray address of the form [ray://]HOST:PORT (a TCP connect within `timeout`
    seconds), or None if something does or the address is another form (`auto`: Ray resolves it)."""
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        return None
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout).close()
    except OSError as exc:
        return exc.strerror or str(exc) or type(exc).__name__
    return None


class RayExecutor:
    """The same tasks as Ray remote functions, on a local Ray instance or the cluster at `address`."""

    def __init__(self, workers: int, address: str | None, job: Job) -> None:
        try:
            import ray
        except ImportError:
            raise ConversionError("--executor ray needs Ray: pip install 'kemp[ray]'") from None
        self._ray = ray
        self._started = not ray.is_initialized()
        if self._started:
            kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": "ERROR",
                                      "log_to_driver": False}
            if address:
                kwargs["address"] = address
            else:
                # A local instance of our own, always: without an address, ray.init() would join the cluster
                # named in Ray's temp folder (ray_current_cluster) or RAY_ADDRESS, even one long gone.
                kwargs["address"] = "local"
                kwargs["num_cpus"] = workers
            if address:
                why = unreachable(address)
                if why:  # ray.init would retry for many minutes
                    raise ConversionError(f"cannot reach the Ray cluster at {address}: {why}")
            try:
                ray.init(**kwargs)
            except Exception as exc:  # Ray raises many kinds; the user needs the message
                first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
                if address:
                    raise ConversionError(f"cannot reach the Ray cluster at {address}: {first}") from None
                raise ConversionError(f"cannot start a local Ray instance: {first}") from None
        self._remote = {write_shard: ray.remote(write_shard)}
        self._job = ray.put(job)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        return self._remote[fn].remote(self._job, *args[1:])

    def wait(self, handles: list[Any]) -> list[Any]:
        done, _ = self._ray.wait(handles, num_returns=1, timeout=0.5)
        return done

    def result(self, handle: Any) -> Any:
        from ray.exceptions import RayTaskError, WorkerCrashedError

        try:
            return self._ray.get(handle)
        except RayTaskError as exc:
            cause = getattr(exc, "cause", None)
            if isinstance(cause, BaseException):
                raise cause from None
            raise ConversionError(str(exc).splitlines()[0]) from None
        except WorkerCrashedError:
            raise WorkerDied("a Ray worker died (killed, or out of memory?)") from None

    def close(self, *, abort: bool) -> None:
        if self._started:
            self._ray.shutdown()
