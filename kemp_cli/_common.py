"""Shared CLI plumbing: one-line errors with a non-zero exit, and the progress bar."""

from __future__ import annotations

import contextlib
import logging
import sys
from collections.abc import Callable, Iterator

import click

# Remote file systems log each retry and failure with a traceback; kemp says the failure in one line that
# names the URL (kemp_data.io.fs.RemoteError), so their records are not shown on the command line.
QUIET_LOGGERS = ("gcsfs", "fsspec", "s3fs", "aiobotocore", "botocore", "adlfs", "google.auth", "urllib3")


def quiet_library_loggers() -> None:
    for name in QUIET_LOGGERS:
        logger = logging.getLogger(name)
        if not any(isinstance(h, logging.NullHandler) for h in logger.handlers):
            logger.addHandler(logging.NullHandler())  # keeps Python's last-resort handler from printing them


@contextlib.contextmanager
def fail_on_error() -> Iterator[None]:
    """Turn the library's errors into one line on stderr and exit code 1 (2 is click's usage error)."""
    from google.protobuf.message import DecodeError

    quiet_library_loggers()
    try:
        yield
    except (ValueError, OSError, RuntimeError, DecodeError) as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        click.echo("interrupted; nothing was committed (a conversion keeps its finished shards: run the same "
                   "command with --resume to continue)", err=True)
        sys.exit(130)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM (a batch scheduler's stop, `kill`) like Ctrl-C for the duration: stop cleanly."""
    import signal

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


@contextlib.contextmanager
def progress_bar(total_bytes: int, *, disable: bool = False) -> Iterator[Callable[[int, int], None]]:
    """A tqdm bar over input bytes that also shows scenarios and scenarios/s. Yields update(bytes, scenarios)."""
    from tqdm import tqdm

    with tqdm(total=total_bytes, unit="B", unit_scale=True, unit_divisor=1024, disable=disable,
              file=sys.stderr, dynamic_ncols=True, desc="converting") as bar:
        state = {"scenarios": 0}

        def update(bytes_done: int, scenarios: int) -> None:
            bar.update(max(0, bytes_done - bar.n))
            if scenarios != state["scenarios"]:
                state["scenarios"] = scenarios
                elapsed = bar.format_dict.get("elapsed") or 0.0
                rate = scenarios / elapsed if elapsed > 0 else 0.0
                bar.set_postfix_str(f"{scenarios} scenarios, {rate:.0f}/s", refresh=False)

        yield update
