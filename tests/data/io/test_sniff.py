"""kemp_data.io.sniff: a file's kind from its first bytes, and the words a reader's error uses for it."""

from __future__ import annotations

import io
import tarfile
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from kemp_data.io.sniff import sniff


def _tar_bytes() -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("a.bin")
        info.size = 3
        tar.addfile(info, io.BytesIO(b"abc"))
    return buf.getvalue()


def _parquet_bytes() -> bytes:
    sink = pa.BufferOutputStream()
    pq.write_table(pa.table({"a": [1]}), sink)
    return sink.getvalue().to_pybytes()


@pytest.mark.parametrize(("name", "data", "kind", "what"), [
    ("p.parquet", _parquet_bytes(), "parquet", "a Parquet file"),
    ("p.parquet", b"", "empty", "named .parquet but empty (0 bytes)"),
    ("p.csv", b"a,b\n1,2\n", "text", "a text file beginning 'a,b'"),
    ("p.parquet", "é,ü\n".encode() * 200, "text", "named .parquet but a text file beginning 'é,ü'"),  # cut mid-char
    ("s.tar", _tar_bytes(), "tar", "a tar archive"),
    ("s.tar.gz", b"\x1f\x8b\x08\x00rest", "gzip", "a gzip file"),
    ("m.h5", b"\x89HDF\r\n\x1a\n", "hdf5", "an HDF5 file"),
    ("s.bin", b"\x08\x01\x12\x00", "binary", "4 bytes of no format kemp knows (beginning 08 01 12 00)"),
    ("x.arrow", b"ARROW1\x00\x00", "arrow", "an Arrow IPC file"),
])
def test_kinds(tmp_path: Path, name: str, data: bytes, kind: str, what: str) -> None:
    (tmp_path / name).write_bytes(data)
    found = sniff(tmp_path / name)
    assert (found.kind, found.what, found.size) == (kind, what, len(data))


def test_missing_file_is_an_oserror(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        sniff(tmp_path / "absent")
