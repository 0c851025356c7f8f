"""What a file is, from its first bytes: so that a reader given the wrong file says what it was given.

Readers pick their format by content, never by name; when the content is none of theirs, their error says what
the file looks like instead ("empty", "a text file beginning 'scenario_id,track_id,x'", "a gzip file") and,
where the name promised another format, that too.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Sniffed", "sniff"]

HEAD_BYTES = 512

_MAGIC = (  # (prefix, kind, description)
    (b"PAR1", "parquet", "a Parquet file"),
    (b"ARROW1", "arrow", "an Arrow IPC file"),
    (b"\x1f\x8b", "gzip", "a gzip file"),
    (b"\x89HDF", "hdf5", "an HDF5 file"),
    (b"PK\x03\x04", "zip", "a zip archive (or .npz)"),
    (b"\x93NUMPY", "npy", "a NumPy .npy file"),
    (b"\x28\xb5\x2f\xfd", "zstd", "a zstd-compressed file"),
)


@dataclass(frozen=True)
class Sniffed:
    path: Path
    kind: str  # "empty", "parquet", "arrow", "gzip", "hdf5", "zip", "npy", "zstd", "tar", "text", "binary"
    size: int
    head: bytes

    @property
    def description(self) -> str:
        """What the file looks like, for a message: "empty (0 bytes)", "a text file beginning '...'", ..."""
        if self.kind == "empty":
            return "empty (0 bytes)"
        if self.kind == "text":
            first = self.head.decode("utf-8", "replace").splitlines()[0] if self.head.strip() else ""
            return f"a text file beginning {first[:60]!r}" if first else "a text file of blank lines"
        if self.kind == "tar":
            return "a tar archive"
        if self.kind == "binary":
            return f"{self.size:,} bytes of no format kemp knows (beginning {self.head[:8].hex(' ')})"
        return next(d for _, k, d in _MAGIC if k == self.kind)


    @property
    def what(self) -> str:
        """The description, led by what the name promised when the content is not that:
        "named .parquet but a text file beginning 'scenario_id,track_id'"."""
        name = self.path.name.lower()
        for suffix, kind in _SUFFIX_KIND:
            if name.endswith(suffix):
                return self.description if kind == self.kind else f"named {suffix} but {self.description}"
        return self.description


_SUFFIX_KIND = ((".parquet", "parquet"), (".tar.gz", "gzip"), (".tgz", "gzip"), (".gz", "gzip"), (".h5", "hdf5"),
                (".hdf5", "hdf5"), (".arrow", "arrow"), (".npz", "zip"), (".zip", "zip"), (".npy", "npy"),
                (".csv", "text"), (".json", "text"), (".tar", "tar"))


def _is_text(head: bytes) -> bool:
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:  # a multi-byte character cut at the end of the head is still text
        try:
            text = head[:-3].decode("utf-8")
        except UnicodeDecodeError:
            return False
    return all(c.isprintable() or c in "\t\r\n\f" for c in text)


def sniff(path: str | os.PathLike[str]) -> Sniffed:
    """Classify a local file by its first bytes (OSError if it cannot be opened)."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(HEAD_BYTES)
        size = os.fstat(f.fileno()).st_size
    if not head:
        return Sniffed(path, "empty", size, head)
    for magic, kind, _ in _MAGIC:
        if head.startswith(magic):
            return Sniffed(path, kind, size, head)
    if len(head) >= 262 and head[257:262] == b"ustar":
        return Sniffed(path, "tar", size, head)
    return Sniffed(path, "text" if _is_text(head) else "binary", size, head)
