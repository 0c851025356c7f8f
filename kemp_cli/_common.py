"""Shared CLI plumbing: the options every command spells the same way, one-line errors with a non-zero exit,
where output goes (stdout, stderr, --json), and the progress bars."""

from __future__ import annotations

import contextlib
import json
import logging
import sys
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import click

from kemp_data.io.memory import keep_freed_memory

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
    """Turn the library's errors into one line on stderr and exit code 1 (2 is click's usage error); with
    -v/--verbose the traceback follows the line."""
    from google.protobuf.message import DecodeError

    quiet_library_loggers()
    keep_freed_memory()  # this is a kemp process: malloc keeps its freed blocks (kemp_data.io.memory)
    try:
        yield
    except (ValueError, OSError, RuntimeError, DecodeError) as exc:
        click.echo(f"error: {exc}", err=True)
        if _state["verbose"]:
            click.echo("".join(traceback.format_exception(exc)).rstrip(), err=True)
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


# --- The options every command spells the same way (docs/cli.md#conventions) -------------------------------------

CONTEXT = {"help_option_names": ["-h", "--help"]}

_state = {"verbose": False}


def version_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """`--version` on every command and subcommand: the program and kemp's version."""
    return click.version_option(package_name="kemp", message="%(prog)s (kemp) %(version)s")(f)


def out_option(help_text: str, *, dest: str = "out", required: bool = True, default: Path | None = None,
               folder: bool = False) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """`-o/--out`: where the command writes its output."""
    # (a folder that is a file is refused by the library, in its one line naming the path, not by click)
    kind = click.Path(path_type=Path)
    # default=None is not passed: click >= 8.3 takes an explicit None as a default and no longer enforces required
    extra: dict[str, Any] = {} if default is None else {"default": default, "show_default": True}
    return click.option("--out", "-o", dest, required=required, type=kind, metavar="DIR" if folder else "FILE",
                        help=help_text, **extra)


def overwrite_option(help_text: str = "Replace --out if it exists (without it an existing output is refused).",
                     ) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    return click.option("--overwrite", is_flag=True, help=help_text)


def quiet_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """`-q/--quiet`: nothing on stdout or stderr but errors (files, --json included, are written as usual)."""
    return click.option("--quiet", "-q", is_flag=True,
                        help="Print nothing but errors (no progress, no summary; --json is still written).")(f)


def _set_verbose(ctx: click.Context, param: click.Parameter, value: bool) -> None:
    _state["verbose"] = bool(value)  # click calls this with the default too: each command starts from its own flag
    if value:
        logging.basicConfig(level=logging.INFO, format="%(name)s: %(message)s", stream=sys.stderr)


def verbose_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """`-v/--verbose`: the library's log messages, and the traceback of an error after its one line."""
    return click.option("--verbose", "-v", is_flag=True, expose_value=False, is_eager=True, callback=_set_verbose,
                        help="Show kemp's log messages, and after an error's one line its traceback.")(f)


def workers_option(help_text: str, *, default: int | None = 1) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """`-j/--workers`: worker processes (never threads, never data-loader processes)."""
    return click.option("--workers", "-j", type=click.IntRange(min=1), default=default,
                        show_default=default is not None, help=help_text)


def json_option(help_text: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """`--json FILE`: a machine-readable summary; `--json -` writes it to stdout, and nothing else goes there."""
    return click.option("--json", "json_path", type=click.Path(path_type=Path, dir_okay=False, allow_dash=True),
                        metavar="FILE",
                        help=f"{help_text} as JSON to FILE ('-': standard output, and nothing else there).")


def progress_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """`--progress/--no-progress`: a bar on stderr; by default only where stderr is a terminal."""
    return click.option("--progress/--no-progress", "progress", default=None,
                        help="A progress bar on stderr [default: when stderr is a terminal, unless --quiet].")(f)


def show_progress(progress: bool | None, quiet: bool) -> bool:
    """--progress / --no-progress as given; otherwise a bar only on a terminal and never with --quiet."""
    if progress is not None:
        return progress
    return not quiet and sys.stderr.isatty()


class Output:
    """Where a command's words go: the summary to stdout unless --quiet or `--json -` (then stdout is the JSON's
    alone), notes to stderr unless --quiet, the JSON report to its file (atomically) or to stdout."""

    def __init__(self, quiet: bool = False, json_path: Path | None = None) -> None:
        self.quiet = quiet
        self.json_path = json_path

    @property
    def json_to_stdout(self) -> bool:
        return self.json_path is not None and str(self.json_path) == "-"

    def say(self, text: str) -> None:
        if not self.quiet and not self.json_to_stdout:
            click.echo(text)

    def note(self, text: str) -> None:
        if not self.quiet:
            click.echo(text, err=True)

    def json(self, data: Any) -> None:
        if self.json_path is None:
            return
        from kemp_data.io.atomic import write_text

        text = json.dumps(data, indent=2) + "\n"
        if self.json_to_stdout:
            sys.stdout.write(text)
            sys.stdout.flush()
        else:
            write_text(self.json_path, text)


@contextlib.contextmanager
def count_bar(total: int | None = None, *, desc: str, unit: str, disable: bool,
              ) -> Iterator[Callable[..., None]]:
    """A tqdm bar on stderr over `total` items (None: a running count until an update names the total).
    Yields update(done, total=None): items done so far, and the total once the library knows it."""
    from tqdm import tqdm

    with tqdm(total=total, desc=desc, unit=unit, disable=disable, file=sys.stderr, dynamic_ncols=True) as bar:

        def update(done: int, total: int | None = None) -> None:
            if total is not None and bar.total != total:
                bar.total = total
                bar.refresh()
            bar.update(max(0, done - bar.n))

        yield update


def threads_option(f: Callable[..., Any]) -> Callable[..., Any]:
    """`--threads N`: torch's intra-op threads (docs/model.md#threads: 1 is the fast default on a shared CPU)."""
    return click.option("--threads", type=click.IntRange(min=1), default=1, show_default=True,
                        help="torch CPU threads. 1 is the default because more were slower wherever other processes "
                        "share the cores (docs/model.md#threads); try more on an idle many-core machine.")(f)


@contextlib.contextmanager
def use_threads(threads: int) -> Iterator[None]:
    """torch.set_num_threads(threads) for the duration (torch is imported by the caller's command)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)
