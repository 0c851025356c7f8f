"""The conversion's write thread (kemp_data.io.write_thread): where it is used, the same bytes with it as
without, and a write that fails on it is the conversion's one-line error with nothing committed."""

from __future__ import annotations

import errno
import threading
from pathlib import Path

import pyarrow.parquet as pq
import pytest

import kemp_data.conversion.run as run
from kemp_data.conversion import ConversionError, ConversionOptions, convert_womd

from _support.paths import REPO_ROOT

FIXTURES = REPO_ROOT / "fixtures" / "womd"


def _files(out: Path) -> dict[str, bytes]:
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def test_used_for_local_parquet_workers_with_a_core_each_to_spare(monkeypatch):
    monkeypatch.setattr(run, "usable_cores", lambda: 4)
    assert run.use_write_thread("parquet", "local", 1) and run.use_write_thread("parquet", "local", 2)
    assert not run.use_write_thread("parquet", "local", 3)
    assert not run.use_write_thread("arrow", "local", 1) and not run.use_write_thread("npz", "local", 1)
    assert not run.use_write_thread("parquet", "ray", 1)
    monkeypatch.setattr(run, "usable_cores", lambda: 1)
    assert not run.use_write_thread("parquet", "local", 1)


@pytest.mark.parametrize(("fmt", "layout"), [("parquet", "samples"), ("parquet", "table"), ("arrow", "samples")])
def test_the_same_bytes_with_and_without_it(tmp_path, monkeypatch, fmt, layout):
    writers: list[str] = []
    real = pq.ParquetWriter.write_batch

    def write_batch(self, *args, **kwargs):
        writers.append(threading.current_thread().name)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetWriter, "write_batch", write_batch)
    out = {}
    for used in (False, True):
        monkeypatch.setattr(run, "use_write_thread", lambda *a, _u=used: _u)
        opts = ConversionOptions(fmt=fmt, map_layout=layout, workers=1)
        convert_womd([FIXTURES], tmp_path / str(used), options=opts)
        out[used] = _files(tmp_path / str(used))
    assert out[True] == out[False]
    if fmt == "parquet":  # the samples on the caller's thread, then on the write thread
        main = threading.current_thread().name
        assert main in writers and any(w.startswith("kemp-write") for w in writers)
        assert not any(w.startswith("kemp-write") for w in writers[: writers.index(main) + 1])


def test_a_failed_write_on_the_thread_is_one_error_and_nothing_is_committed(tmp_path, monkeypatch):
    monkeypatch.setattr(run, "use_write_thread", lambda *a: True)
    real = pq.ParquetWriter.write_batch
    failed: list[str] = []

    def full_disk(self, *args, **kwargs):
        if threading.current_thread().name.startswith("kemp-write"):
            failed.append(threading.current_thread().name)
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(pq.ParquetWriter, "write_batch", full_disk)
    out = tmp_path / "out"
    with pytest.raises(ConversionError) as info:
        convert_womd([FIXTURES], out, options=ConversionOptions(workers=1))
    assert failed
    message = str(info.value)
    assert len(message.splitlines()) == 1 and "no space left on the output device" in message
    assert "samples/part-" in message
    assert not out.exists()
    assert not [t for t in threading.enumerate() if t.name.startswith("kemp-write") and t.is_alive()]
