"""A full disk, a file size limit or an unwritable output: a clear one-line error, exit 1, and no shard
marked complete (no manifest; a previous complete folder left as it was)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from kemp_data.conversion import ConversionError, convert_womd
from kemp_data.shards.manifest import crc32c_file

from _support.paths import REPO_ROOT
from _support.strict import small_disk

FIXTURES = REPO_ROOT / "fixtures" / "womd"


def _cli(out: Path, *extra: str, fsize: int | None = None) -> subprocess.CompletedProcess[str]:
    """kemp-preprocess in a fresh process, optionally under a file size limit (RLIMIT_FSIZE)."""
    code = ("import resource, signal, sys\n"
            f"fsize = {fsize!r}\n"
            "if fsize is not None:\n"
            "    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes past the limit fail with EFBIG\n"
            "    resource.setrlimit(resource.RLIMIT_FSIZE, (fsize, fsize))\n"
            "from kemp_cli.preprocess import main\n"
            "sys.exit(main())\n")
    return subprocess.run([sys.executable, "-c", code, "womd", str(FIXTURES), "--out", str(out), "-q", *extra],
                          capture_output=True, text=True, timeout=180, check=False)


def _one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert proc.returncode == 1, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), proc.stderr
    return lines[0]


def _intact(out: Path) -> None:
    """A complete shard folder: every file of the manifest there with its CRC, nothing staged."""
    manifest = json.loads((out / "manifest.json").read_text())
    for sh in manifest["shards"]:
        assert crc32c_file(out / sh["file"]) == sh["crc32c"]
        assert crc32c_file(out / sh["tracks_file"]) == sh["tracks_crc32c"]
    assert not list(out.glob(".staging-*"))


def _visible_files(out: Path) -> dict[str, bytes]:
    """Every file of the folder (samples/ and tracks/ included) but the hidden ones, by relative path."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*"))
            if p.is_file() and not any(part.startswith(".") for part in p.relative_to(out).parts)}


@pytest.mark.parametrize("workers", ["1", "2"])
def test_file_size_limit(tmp_path: Path, workers: str) -> None:
    out = tmp_path / "out"
    line = _one_line_error(_cli(out, "--workers", workers, fsize=60_000))
    assert re.search(rf"{re.escape(str(out))}/(samples|tracks)/part-0000\d-of-00002\.parquet: cannot write the "
                     r"shard: file too large", line), line
    assert "no shard of this run was committed" in line
    assert not out.exists()


@pytest.fixture
def tiny_disk(tmp_path: Path) -> Iterator[Path]:
    """A 600 kB tmpfs (root only; skipped where mounting is not allowed): one conversion of the fixtures
    fits, two do not."""
    with small_disk(tmp_path / "tiny", "600k") as mnt:
        yield mnt


def test_full_disk_leaves_the_previous_output_intact(tiny_disk: Path) -> None:
    out = tiny_disk / "out"
    convert_womd([FIXTURES], out)  # ~390 kB: fits
    _intact(out)
    before = _visible_files(out)
    assert {p.name for p in out.iterdir()} == {"manifest.json", "samples", "tracks"}
    line = _one_line_error(_cli(out, "--overwrite", "--workers", "2"))
    assert "no space left on the output device" in line and str(out) in line
    _intact(out)
    assert _visible_files(out) == before


def test_full_disk_fresh_folder(tiny_disk: Path) -> None:
    (tiny_disk / "filler").write_bytes(b"\0" * 300_000)
    out = tiny_disk / "out"
    line = _one_line_error(_cli(out))
    assert "no space left on the output device" in line
    assert not out.exists()


def test_read_only_output(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    with contextlib.ExitStack() as stack:
        if os.geteuid() == 0:  # root ignores permission bits: a read-only mount instead
            stack.enter_context(small_disk(ro, "64k", options="ro"))
        else:
            ro.mkdir()
            ro.chmod(0o555)
            stack.callback(ro.chmod, 0o755)
        line = _one_line_error(_cli(ro / "out"))
        assert str(ro / "out") in line and ("cannot create the output folder" in line or "not writable" in line)
        with pytest.raises(ConversionError, match="cannot create the output folder|not writable"):
            convert_womd([FIXTURES], ro / "out")


def test_output_is_a_file(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    assert "exists and is not a folder" in _one_line_error(_cli(tmp_path / "f"))
    assert "cannot create the output folder" in _one_line_error(_cli(tmp_path / "f" / "out"))
