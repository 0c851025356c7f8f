"""Inputs by URL through fsspec (file:// and an in-memory file system here; gs://, s3:// work the same with
their packages installed): the same shards as local paths."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from strict import require_module

from kemp_data.pipeline import ConversionError
from kemp_data.womd import convert_womd

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "womd"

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
    convert_womd([url], tmp_path / "a", workers=workers)
    mb = _shards_equal(local, tmp_path / "a")
    assert all(s["path"].startswith("file://") for s in mb["sources"])
    convert_womd([f"{url}/synthetic.tfrecord-*"], tmp_path / "b", workers=workers)
    _shards_equal(local, tmp_path / "b")


def test_url_files_cut_into_spans(tmp_path: Path) -> None:
    local_cut = tmp_path / "local"
    convert_womd([FIXTURES], local_cut, records_per_shard=1)
    convert_womd([f"file://{FIXTURES}"], tmp_path / "url", records_per_shard=1, workers=2)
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
    from kemp_data.av2 import convert_av2

    (tmp_path / "val").mkdir()
    with pytest.raises(ConversionError, match="URL inputs are read for WOMD TFRecords"):
        convert_av2([f"file://{FIXTURES}/synthetic.tfrecord-00000-of-00002"], tmp_path / "o")
