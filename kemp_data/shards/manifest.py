"""The shard folder's layout and its manifest: where each file lives, and checking files against it.

A shard folder (schema version 2) holds exactly this at its top::

    OUT/manifest.json                                one JSON document, written last
    OUT/samples/part-00003-of-00016.<ext>             one row per sample (ext: parquet, arrow or npz)
    OUT/tracks/part-00003-of-00016.<parquet|arrow>    one row per scenario: its ground-truth tracks

so `OUT/samples` and `OUT/tracks` are each one table that any Parquet / Arrow tool reads as a dataset. A folder of
map layout "table" (schema version 3) also has `OUT/maps/part-00003-of-00016.<parquet|arrow>`, the map table of
shard 3 (one row per map segment). The manifest lists every file with its size in bytes and its CRC-32C;
`verify_file` checks a file against them.
Version-1 folders (files at the top, flat list columns) are refused with a pointer to `kemp-shards upgrade`.
"""

from __future__ import annotations

import json
import mmap
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import google_crc32c

from kemp_data.shards.schema import SCHEMA_NAME, SCHEMA_VERSION, SCHEMA_VERSIONS, schema_version

MANIFEST = "manifest.json"
SAMPLES_DIR = "samples"
TRACKS_DIR = "tracks"
MAPS_DIR = "maps"
EXTENSION = {"parquet": ".parquet", "npz": ".npz", "arrow": ".arrow"}


class ShardError(ValueError):
    """A shard folder or file is missing, damaged, incomplete or of another schema version."""


def part_name(index: int, total: int, ext: str) -> str:
    """`part-00003-of-00016.parquet`: the file name of part `index` of `total` (the same in samples/ and
    tracks/)."""
    return f"part-{index:05d}-of-{total:05d}{ext}"


def samples_file(index: int, total: int, fmt: str) -> str:
    """The samples file of shard `index` of `total`, relative to the folder: `samples/part-00003-of-00016.parquet`."""
    return f"{SAMPLES_DIR}/{part_name(index, total, EXTENSION[fmt])}"


def tracks_file(index: int, total: int, fmt: str) -> str:
    """The ground-truth tracks table of that shard: `tracks/part-00003-of-00016.parquet` (`.arrow` beside Arrow
    shards; Parquet beside every other format)."""
    return f"{TRACKS_DIR}/{part_name(index, total, '.arrow' if fmt == 'arrow' else '.parquet')}"


def maps_file(samples: str) -> str:
    """The map table of the shard whose samples file is `samples` (map layout "table"):
    `samples/part-00003-of-00016.parquet` → `maps/part-00003-of-00016.parquet`."""
    return f"{MAPS_DIR}/{Path(samples).name}"


def map_layout(manifest: dict[str, Any]) -> str:
    """The folder's map layout: "table" (schema version 3) or "samples"."""
    return str(manifest.get("map_layout", "samples"))


def entry_files(shard: dict[str, Any]) -> list[tuple[str, int, str, str]]:
    """(relative path, bytes, CRC-32C, kind) of each file of one manifest shard entry: its samples, its tracks
    table and, with the table layout, its map table (kinds "samples", "tracks", "maps")."""
    out = [(shard["file"], shard["bytes"], shard["crc32c"], "samples"),
           (shard["tracks_file"], shard["tracks_bytes"], shard["tracks_crc32c"], "tracks")]
    if "maps_file" in shard:
        out.append((shard["maps_file"], shard["maps_bytes"], shard["maps_crc32c"], "maps"))
    return out


def read_manifest(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """The folder's manifest, after checking that it is one this kemp reads (schema name and version)."""
    path = Path(folder) / MANIFEST
    if not path.is_file():
        raise ShardError(f"{folder}: no {MANIFEST}; not a completed kemp shard folder")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ShardError(f"{path}: not a readable manifest ({exc})") from exc
    if not isinstance(manifest, dict) or manifest.get("schema") != SCHEMA_NAME:
        name = manifest.get("schema") if isinstance(manifest, dict) else None
        raise ShardError(f"{path}: schema {name!r}, not a {SCHEMA_NAME!r} manifest")
    version = manifest.get("schema_version")
    if version == 1:
        raise ShardError(f"{folder}: a shard folder of schema version 1 (kemp 0.1; files at the top of the folder, "
                         f"flat list columns); this kemp reads version {SCHEMA_VERSION}: convert it with "
                         f"`kemp-shards upgrade {folder} --out NEW_FOLDER`")
    if version not in SCHEMA_VERSIONS:
        raise ShardError(f"{path}: schema version {version!r}, this kemp reads versions "
                         f"{' and '.join(map(str, SCHEMA_VERSIONS))}")
    layout = manifest.get("map_layout", "samples")
    if layout not in ("samples", "table") or schema_version(layout) != version:
        raise ShardError(f"{path}: map layout {layout!r} with schema version {version!r}: not a folder this kemp "
                         f"wrote")
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise ShardError(f"{path}: no list of shards")
    if layout == "table" and not all(isinstance(s, dict) and "maps_file" in s for s in shards):
        raise ShardError(f"{path}: map layout 'table' but a shard without its map table (maps_file)")
    return manifest


def crc32c_file(path: str | os.PathLike[str]) -> str:
    """CRC-32C of a file as 8 hex digits (the checksum kept in manifests; hardware-accelerated). The file is
    memory-mapped rather than read in chunks: no copy, about twice as fast from the page cache
    (bench/bench_shard_layout.py)."""
    c = google_crc32c.Checksum()
    with open(path, "rb") as f:
        if os.fstat(f.fileno()).st_size:
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
                c.update(m)
    return c.hexdigest().decode()


def file_entries(manifest: dict[str, Any]) -> Iterator[tuple[str, int, str, str]]:
    """(relative path, bytes, CRC-32C, kind) of every file the manifest lists (`entry_files` of each shard)."""
    for shard in manifest["shards"]:
        yield from entry_files(shard)


def check_size(folder: str | os.PathLike[str], rel: str, size: int) -> Path:
    """The file's path, after checking that it exists and has the size the manifest gives (cheap: one stat)."""
    path = Path(folder) / rel
    try:
        actual = path.stat().st_size
    except FileNotFoundError:
        raise ShardError(f"{path}: missing (listed in {Path(folder) / MANIFEST})") from None
    except OSError as exc:
        raise ShardError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if actual != size:
        raise ShardError(f"{path}: {actual:,} bytes, the manifest says {size:,} (truncated or replaced)")
    return path


def verify_file(folder: str | os.PathLike[str], rel: str, size: int, crc: str) -> Path:
    """The file's path, after checking its size and its CRC-32C against the manifest's (reads the whole file)."""
    path = check_size(folder, rel, size)
    try:
        actual = crc32c_file(path)
    except OSError as exc:
        raise ShardError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    if actual != crc:
        raise ShardError(f"{path}: damaged: CRC-32C {actual}, the manifest says {crc}")
    return path


def shard_entry(manifest: dict[str, Any], index: int, folder: str | os.PathLike[str] = "") -> dict[str, Any]:
    shards = manifest["shards"]
    if not 0 <= index < len(shards):
        raise ShardError(f"{folder}: no shard {index} (the folder has {len(shards)})")
    return shards[index]
