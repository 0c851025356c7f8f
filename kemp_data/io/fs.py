"""Input paths: local files, or URLs of any fsspec file system (gs://, s3://, hdfs://, https://, file://).

Local paths stay `pathlib.Path`s; a URL stays a string (a `Path` would fold its `//`). Remote file systems
need fsspec and the protocol's own package (gcsfs, s3fs, ...), imported only when a URL is given; the
credentials are the protocol's usual ones (environment, config files, instance metadata). Output folders are
always local or shared POSIX file systems: the pipeline's atomic renames, lock and resume rely on them.

Every failure of a remote file system (no network, refused connection, denied credentials, after the
protocol's own retries) is one :class:`RemoteError` naming the URL and the cause; a missing file is a
``FileNotFoundError`` naming the URL.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO, TypeVar

import google_crc32c

if TYPE_CHECKING:
    from typing import Protocol

    class _OpenFile(Protocol):
        """What `_RemoteFile` calls of an fsspec file object."""

        def read(self, n: int = -1, /) -> bytes: ...
        def readinto(self, b: Any, /) -> int: ...
        def seek(self, offset: int, whence: int = ..., /) -> int: ...
        def tell(self) -> int: ...
        def close(self) -> None: ...

T = TypeVar("T")

InputPath = Path | str  # a local path, or a URL


class RemoteError(OSError):
    """A URL could not be read: ``str()`` is one line naming it and the cause."""


def _cause(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _remote(url: str, call: Callable[..., T], *args: Any, **kwargs: Any) -> T:
    """Run one call of a remote file system, its failures said as one line naming the URL."""
    try:
        return call(*args, **kwargs)
    except FileNotFoundError:
        raise FileNotFoundError(f"{url}: no such file or folder") from None
    except PermissionError as exc:
        raise RemoteError(f"{url}: access denied ({_cause(exc)})") from None
    except RemoteError:
        raise
    except Exception as exc:  # aiohttp, botocore, google.auth, ...: each protocol has its own errors
        raise RemoteError(f"{url}: cannot read it ({_cause(exc)})") from None


class _RemoteFile:
    """A remote file object whose read and seek failures name the URL (a network lost mid-file)."""

    def __init__(self, url: str, f: _OpenFile) -> None:
        self._url, self._f = url, f

    def read(self, n: int = -1) -> bytes:
        return _remote(self._url, self._f.read, n)

    def readinto(self, b: Any) -> int:
        return _remote(self._url, self._f.readinto, b)

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        return _remote(self._url, self._f.seek, offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> _RemoteFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def is_url(path: str | os.PathLike[str]) -> bool:
    return isinstance(path, str) and "://" in path


def as_input(path: str | os.PathLike[str]) -> InputPath:
    """A URL as it is (a `file://` URL too: it exercises the same code as remote ones), else a Path."""
    return path if is_url(path) else Path(path)  # type: ignore[return-value]


def _fs(url: str) -> tuple[Any, str]:
    try:
        import fsspec
    except ImportError:
        raise ValueError(f"{url}: reading URLs needs fsspec (pip install fsspec, plus the protocol's package, "
                         "e.g. gcsfs or s3fs)") from None
    try:
        fs, path = fsspec.core.url_to_fs(url)
    except (ImportError, ValueError) as exc:
        raise ValueError(f"{url}: {exc}") from None
    return fs, path


def open_input(path: InputPath) -> BinaryIO:
    """Open a local file or a URL for binary reading (buffered; seekable where the file system allows)."""
    if not is_url(path):
        return open(path, "rb")
    fs, p = _fs(str(path))
    return _RemoteFile(str(path), _remote(str(path), fs.open, p, "rb", block_size=4 << 20))  # type: ignore[return-value]


def input_size(path: InputPath) -> int:
    if not is_url(path):
        return os.path.getsize(path)
    fs, p = _fs(str(path))
    return int(_remote(str(path), fs.size, p))


def input_identity(path: InputPath) -> str:
    """What names the file in a run's fingerprint: the absolute local path, or the URL."""
    return str(path) if is_url(path) else str(Path(path).resolve())


def folder_files(folder: str | os.PathLike[str], patterns: Sequence[str]) -> list[Path]:
    """The files of a local folder whose paths match any of `patterns` (globs relative to the folder, e.g.
    ``*.tfrecord-*`` or ``*/scenario_*.parquet``), hidden files left out; sorted, unique. `expand_url` is
    the same for a URL."""
    root = Path(folder)
    return sorted({f for pat in patterns for f in root.glob(pat) if f.is_file() and not f.name.startswith(".")})


def expand_url(url: str, patterns: Sequence[str]) -> list[str]:
    """The URL if it is a file; the files of the folder it names whose names match `patterns`; or the
    matches of a glob URL (gs://bucket/womd/training.tfrecord-*). Sorted URLs with the same protocol prefix."""
    fs, p = _fs(url)
    protocol = url.split("://", 1)[0]

    def unstrip(q: str) -> str:
        return q if "://" in q else f"{protocol}://{q.lstrip('/') if protocol != 'file' else q}"

    if any(c in p for c in "*?["):
        found = sorted(_remote(url, fs.glob, p))
    elif _remote(url, fs.info, p).get("type") == "directory":  # one request (isdir + isfile would retry twice)
        found = sorted({f for pat in patterns for f in _remote(url, fs.glob, f"{p.rstrip('/')}/{pat}")})
        if not found:
            raise FileNotFoundError(f"{url}: no input files matching {', '.join(patterns)}")
    else:
        found = [p]
    return [unstrip(f) for f in found if not f.rsplit("/", 1)[-1].startswith(".")]


def input_version(path: InputPath) -> str | None:
    """What changes when a file is rewritten in place: its modification time (ns) for a local file; for a URL,
    the file system's modification time, ETag or generation when it gives one; None when nothing is known."""
    if not is_url(path):
        return str(os.stat(path).st_mtime_ns)
    fs, p = _fs(str(path))
    info = _remote(str(path), fs.info, p)
    for key in ("mtime", "updated", "LastModified", "last_modified", "ETag", "etag", "generation", "md5Hash"):
        if info.get(key) not in (None, ""):
            return f"{key}={info[key]}"
    return None


def input_crc32c(path: InputPath, start: int = 0, end: int | None = None) -> str:
    """CRC-32C (hex) of the bytes [start, end) of a file (the whole file by default), read in 4 MB chunks."""
    c = google_crc32c.Checksum()
    with open_input(path) as f:
        f.seek(start)
        left = None if end is None else end - start
        while left is None or left > 0:
            chunk = f.read(4 << 20 if left is None else min(4 << 20, left))
            if not chunk:
                break
            c.update(chunk)
            if left is not None:
                left -= len(chunk)
    return c.hexdigest().decode()
