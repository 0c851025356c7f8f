"""Leaving a finished command's process at once, without the interpreter's teardown.

When a console script's command has returned, CPython still tears the interpreter down: it frees every module
and object, numba's and LLVM's included, which for a kemp command takes about a quarter of a second after the
work and its output are finished (`python bench/bench_startup.py --rev REV` compares a checkout with and
without this). A kemp console script leaves instead with `os._exit` and the command's exit status, once every
other exit step has run: its threads joined (Python does that first), then every other `atexit` handler
(multiprocessing's, torch's, ...: this one is registered when the `kemp_cli` package is imported, before any
other kemp or library module, so it runs last), then stdout and stderr flushed and `logging.shutdown()`. Every
file a command writes is closed by the command itself (context managers), so nothing is lost; what is skipped
is only the freeing of memory that the operating system takes back anyway.

Only a console script's own call arms it (`FastExitCommand`, `FastExitGroup`: click's standalone mode, which
always ends with SystemExit): importing kemp_cli from a program, or running a command with click's CliRunner or
with ``standalone_mode=False``, leaves that program's exit as it was. A command that ends with an uncaught
exception other than SystemExit exits the usual way.
"""

from __future__ import annotations

import atexit
import logging
from typing import Any

import click

from kemp_data.io.process import exit_now

__all__ = ["FastExitCommand", "FastExitGroup"]

_status: list[int] = []  # the exit status of a console script's command that has ended (armed), else empty

def _exit_status(code: object) -> int:
    """The process exit status of SystemExit(code), as CPython computes it (it prints a non-int code first)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    return 1


def _leave() -> None:
    if not _status:
        return
    logging.shutdown()
    exit_now(_status[0])


atexit.register(_leave)


class _FastExit:
    """Mixin for a click command used as a console script: its call (not `main`, which CliRunner uses) arms
    the fast exit with the status its SystemExit carries."""

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        try:
            return super().__call__(*args, **kwargs)  # type: ignore[misc]
        except SystemExit as exc:
            _status[:] = [_exit_status(exc.code)]
            raise


class FastExitCommand(_FastExit, click.Command):
    """A click command whose console script leaves its process without the interpreter's teardown."""


class FastExitGroup(_FastExit, click.Group):
    """A click group whose console script leaves its process without the interpreter's teardown."""
