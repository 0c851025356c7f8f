"""kemp_data.io.memory: kemp's processes ask glibc's malloc to keep freed blocks; elsewhere nothing happens."""

from __future__ import annotations

import hashlib
import platform
import subprocess
import sys
from pathlib import Path

from kemp_data.io.memory import keep_freed_memory
from kemp_data.io.tfrecord import write_tfrecord


def test_keep_freed_memory_is_set_once_where_glibc_is() -> None:
    first = keep_freed_memory()
    assert keep_freed_memory() is first
    assert first is (platform.system() == "Linux" and platform.libc_ver()[0] == "glibc")


def test_records_of_varying_sizes_read_the_same_with_it(tmp_path: Path) -> None:
    """The setting changes where memory comes from, never what is read: records of varying sizes (the case it
    is for) read back the same in a fresh process that set it."""
    path = tmp_path / "v.tfrecord"
    payloads = [bytes([i % 251]) * (900_000 + 37_000 * i) for i in range(12)]
    write_tfrecord(path, payloads)
    code = ("import sys, hashlib; from kemp_data.io.memory import keep_freed_memory; print(keep_freed_memory()); "
            "from kemp_data.io.tfrecord import read_tfrecord; "
            "print(hashlib.sha256(b''.join(r.payload for r in read_tfrecord(sys.argv[1]))).hexdigest())")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True,
                         timeout=120).stdout.split()
    assert out == [str(keep_freed_memory()), hashlib.sha256(b"".join(payloads)).hexdigest()]
