"""Output files that are either complete or absent, and write failures said in one line.

Every single-file writer of kemp (predictions, scores, pictures, submissions, checkpoints, TFRecord and AV2
files) writes through :func:`atomic_path`: the content goes to a hidden temporary file beside the target
(``.NAME.tmp-PID``, same folder, so same file system), which is renamed onto the target only when the whole
content is written. A failure at any point (full disk, quota, file size limit, a crash of the writer) removes
the temporary file and leaves the target as it was. Shard folders have their own staging (kemp_data.conversion,
kemp_data.shards.folder) and reuse :func:`write_failure_reason` for their messages.

A library (``atomicwrites``, archived; ``safer``) hands out a file object; the writers here (pyarrow,
matplotlib, torch, tarfile) want a path, and the error must name the target, so this is one small helper.
"""

from __future__ import annotations

import contextlib
import errno
import os
from collections.abc import Iterator
from pathlib import Path

__all__ = ["WriteError", "atomic_path", "failure_errno", "write_bytes", "write_failure_reason", "write_text"]


class WriteError(OSError):
    """An output file could not be written; ``str()`` is one line naming it and the cause, ``errno`` is kept."""

    def __init__(self, message: str, code: int | None = None) -> None:
        super().__init__(message)
        self.errno = code


def failure_errno(exc: BaseException) -> int | None:
    """The errno of a write failure; pyarrow and torch report I/O errors without one: recognised by text."""
    code = getattr(exc, "errno", None)
    if code is None:
        text = str(exc).lower()
        code = (errno.ENOSPC if "no space left" in text else errno.EFBIG if "file too large" in text
                else errno.EDQUOT if "quota" in text else None)
    return code


def write_failure_reason(exc: BaseException) -> str:
    """What a user should read for a failed write: full disk, quota, size limit, read-only, or the OS's words."""
    code = failure_errno(exc)
    if code in (errno.ENOSPC, errno.EDQUOT):
        return "no space left on the output device"
    if code == errno.EFBIG:
        return "file too large for the output file system or the process's file size limit"
    if code in (errno.EROFS, errno.EACCES, errno.EPERM):
        return "output is not writable"
    return getattr(exc, "strerror", None) or str(exc)


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str], *, mkdir: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block returns, rename it onto ``path``.

    Any exception removes the temporary file; an OSError of the block or the rename (and the text-only I/O
    errors of pyarrow) becomes a :class:`WriteError` ``"PATH: cannot write it: REASON; nothing was written"``
    (the target, if it existed, is unchanged). Errors that name another file (an input that could not be
    read) pass through. ``mkdir`` creates the parent folder; otherwise a missing one is an error.
    """
    path = Path(path)
    if mkdir:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WriteError(f"{path.parent}: cannot create the folder: {write_failure_reason(exc)}",
                             failure_errno(exc)) from None
    elif not path.parent.is_dir():
        raise WriteError(f"{path}: cannot write it: the folder {path.parent} does not exist", errno.ENOENT)
    tmp = _tmp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
        if _is_write_failure(exc, tmp):
            raise WriteError(f"{path}: cannot write it: {write_failure_reason(exc)}; nothing was written",
                             failure_errno(exc)) from exc
        raise


_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EACCES, errno.EPERM})


def _is_write_failure(exc: BaseException, tmp: Path) -> bool:
    """An error of writing the temporary file (or renaming it), not of reading an input inside the block."""
    if isinstance(exc, WriteError) or not isinstance(exc, (OSError, RuntimeError)):
        return False  # a WriteError already names its file; torch's writer raises RuntimeError("... pos ...")
    name = getattr(exc, "filename", None)
    if name is not None:
        return os.fsdecode(name) == str(tmp)
    return failure_errno(exc) in _WRITE_ERRNOS


def write_bytes(path: str | os.PathLike[str], data: bytes, *, mkdir: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    path = Path(path)
    with atomic_path(path, mkdir=mkdir) as tmp:
        tmp.write_bytes(data)
    return path


def write_text(path: str | os.PathLike[str], text: str, *, mkdir: bool = False) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`)."""
    return write_bytes(path, text.encode("utf-8"), mkdir=mkdir)
