"""Inputs by URL through fsspec (file:// and an in-memory file system here; gs://, s3:// work the same with
their packages installed): the same shards as local paths."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from kemp_data.conversion import ConversionError, ConversionOptions, convert_womd
from kemp_data.io.fs import RemoteError

from _support.paths import REPO_ROOT
from _support.strict import require_module

FIXTURES = REPO_ROOT / "fixtures" / "womd"

fsspec = require_module("fsspec")


@pytest.fixture(scope="module")
def local(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("local") / "out"
    convert_womd([FIXTURES], out)
    return out


def _shards_equal(a: Path, b: Path) -> dict:
    """Same shards and tracks tables; the manifests differ only in how the sources are named."""
    names = sorted(str(p.relative_to(a)) for p in a.glob("*/*.parquet"))
    assert {n.split("/")[0] for n in names} == {"samples", "tracks"}
    for name in names:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    ma, mb = (json.loads((d / "manifest.json").read_text()) for d in (a, b))
    assert ma["shards"] == mb["shards"]
    assert [{k: v for k, v in s.items() if k != "path"} for s in ma["sources"]] == \
        [{k: v for k, v in s.items() if k != "path"} for s in mb["sources"]]
    return mb


@pytest.mark.parametrize("workers", [1, 2])
def test_file_urls_folder_and_glob(local: Path, tmp_path: Path, workers: int) -> None:
    url = f"file://{FIXTURES}"
    convert_womd([url], tmp_path / "a", options=ConversionOptions(workers=workers))
    mb = _shards_equal(local, tmp_path / "a")
    assert all(s["path"].startswith("file://") for s in mb["sources"])
    convert_womd([f"{url}/synthetic.tfrecord-*"], tmp_path / "b", options=ConversionOptions(workers=workers))
    _shards_equal(local, tmp_path / "b")


def test_url_files_cut_into_spans(tmp_path: Path) -> None:
    local_cut = tmp_path / "local"
    convert_womd([FIXTURES], local_cut, options=ConversionOptions(records_per_shard=1))
    convert_womd([f"file://{FIXTURES}"], tmp_path / "url", options=ConversionOptions(records_per_shard=1, workers=2))
    mb = _shards_equal(local_cut, tmp_path / "url")
    assert len(mb["shards"]) == 4 and all("span" in s for s in mb["sources"])


def test_memory_file_system(local: Path, tmp_path: Path) -> None:
    fs = fsspec.filesystem("memory")
    for f in sorted(FIXTURES.glob("*.tfrecord-*")):
        fs.pipe(f"/kemp-test/womd/{f.name}", f.read_bytes())
    try:
        convert_womd(["memory://kemp-test/womd"], tmp_path / "m")
        _shards_equal(local, tmp_path / "m")
    finally:
        fs.rm("/kemp-test", recursive=True)


def test_missing_url_and_unknown_protocol(tmp_path: Path) -> None:
    with pytest.raises(ConversionError, match=r"file:///nonexistent/womd: no such file or folder"):
        convert_womd(["file:///nonexistent/womd"], tmp_path / "x")
    with pytest.raises(ConversionError, match=r"nosuchproto://b/x"):
        convert_womd(["nosuchproto://b/x"], tmp_path / "y")
    with pytest.raises(ConversionError, match="no input files matching"):
        convert_womd([f"file://{tmp_path}"], tmp_path / "z")
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_argoverse_urls_are_refused_clearly(tmp_path: Path) -> None:
    from kemp_data.conversion import convert_av2

    (tmp_path / "val").mkdir()
    with pytest.raises(ConversionError, match="URL inputs are read for WOMD TFRecords"):
        convert_av2([f"file://{FIXTURES}/synthetic.tfrecord-00000-of-00002"], tmp_path / "o")


class _FlakyFile:
    """A remote file that loses the network after `ok` bytes."""

    def __init__(self, f, ok: int) -> None:
        self._f, self._left = f, ok

    def read(self, n: int = -1) -> bytes:
        if self._left <= 0:
            raise ConnectionResetError(104, "Connection reset by peer")
        data = self._f.read(n if n >= 0 else self._left)[: self._left]
        self._left -= len(data)
        return data

    def seek(self, *args: int) -> int:
        return self._f.seek(*args)

    def tell(self) -> int:
        return self._f.tell()

    def close(self) -> None:
        self._f.close()


def test_network_lost_mid_file_names_the_url(tmp_path: Path) -> None:
    """A connection reset while a remote file is read: one line naming the URL and the cause."""
    from fsspec.implementations.memory import MemoryFileSystem

    class Flaky(MemoryFileSystem):
        protocol = ("kemp-flaky",)
        store: dict = {}
        pseudo_dirs = [""]

        @classmethod
        def _strip_protocol(cls, path: str) -> str:
            return super()._strip_protocol(path.removeprefix("kemp-flaky://"))

        def _open(self, path: str, mode: str = "rb", **kwargs):
            return _FlakyFile(super()._open(path, mode, **kwargs), ok=1000)

    fsspec.register_implementation("kemp-flaky", Flaky, clobber=True)
    fs = Flaky()
    name = sorted(FIXTURES.glob("*.tfrecord-*"))[0]
    fs.pipe(f"/b/{name.name}", name.read_bytes())
    url = f"kemp-flaky://b/{name.name}"
    with pytest.raises(RemoteError) as err:
        convert_womd([url], tmp_path / "o")
    assert str(err.value) == f"{url}: cannot read it (ConnectionResetError: [Errno 104] Connection reset by peer)"
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_gs_without_network_is_one_line(tmp_path: Path) -> None:
    """gs:// with its endpoint unreachable (a port that refuses connections, what a machine without network
    gets): after gcsfs's own retries, one line naming the URL and the cause; no traceback, no log records."""
    require_module("gcsfs", "the gs:// test needs gcsfs (test extra)")
    with socket.socket() as closed:  # bound, never listening: connections to it are refused
        closed.bind(("127.0.0.1", 0))
        port = closed.getsockname()[1]
        env = {**os.environ, "STORAGE_EMULATOR_HOST": f"http://127.0.0.1:{port}", "FSSPEC_GCS_TOKEN": "anon"}
        url = "gs://waymo_open_dataset_motion_v_1_2_0/uncompressed/scenario/validation/"
        proc = subprocess.run([str(Path(sys.executable).parent / "kemp-preprocess"), "womd", url, "--out",
                               str(tmp_path / "o")], capture_output=True, text=True, env=env, timeout=300, check=False)
    assert proc.returncode == 1
    assert proc.stderr.strip() == (f"error: {url}: cannot read it (ClientConnectorError: Cannot connect to host "
                                   f"127.0.0.1:{port} ssl:default [Connect call failed ('127.0.0.1', {port})])"), \
        proc.stderr
    assert not (tmp_path / "o").exists()
