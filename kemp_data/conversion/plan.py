"""The plan: input files → shard tasks, and the fingerprint of everything the output depends on.

One shard per input file (`samples/part-00003-of-00016.*` and `tracks/part-00003-of-00016.*` are input file 3
of 16, in sorted order; the layout is kemp_data.shards.manifest's), so a shard is a pure function of its
source. Datasets with one small file per scenario (Argoverse) pass a `group` function instead: shard i then
holds the i-th group of files (see `chunk_files`). Large files can be cut into shards of at most
`records_per_shard` records (record spans of the file, found by reading only its record headers), again a
function of the inputs and options alone. So the output does not depend on how the work is spread.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from kemp_data import __version__
from kemp_data.conversion.results import ConversionError
from kemp_data.io.fs import InputPath, as_input, expand_url, folder_files, input_identity, input_size, is_url
from kemp_data.io.tfrecord import ReadStats, Span
from kemp_data.scene import Scene
from kemp_data.shards.manifest import samples_file, tracks_file
from kemp_data.shards.schema import schema_version
from kemp_data.vectorize.config import VectorizeConfig


class SceneReader(Protocol):
    """Turns one input file (or a span of it) into scenes, filling the ReadStats it is given.

    Readers are sent to worker processes, so they must pickle (a dataclass of options, not a closure).
    A reader that can cut a file into record spans also has `spans(path, max_records) -> list[Span] | None`:
    consecutive spans of at most `max_records` records covering the file (None when it cannot be cut).
    """

    def __call__(self, path: InputPath, stats: ReadStats, span: Span | None = None) -> Iterator[Scene]: ...


def expand_inputs(inputs: Sequence[str | os.PathLike[str]], patterns: Sequence[str]) -> list[Path]:
    """Files given directly, plus the files of given folders whose names match `patterns`; sorted, unique.

    URLs (gs://, s3://, file://, ...: `kemp_data.io.fs`) stay strings: a file, a folder, or a glob.
    """
    files: set[Any] = set()
    for item in inputs:
        if is_url(item):
            try:
                files.update(expand_url(str(item), patterns))
            except (OSError, ValueError) as exc:
                raise ConversionError(str(exc).strip("'\"")) from None
            continue
        p = Path(item)
        if p.is_dir():
            found = folder_files(p, patterns)
            if not found:
                raise ConversionError(f"{p}: no input files matching {', '.join(patterns)}")
            files.update(found)
        elif p.is_file():
            files.add(p)
        else:
            raise ConversionError(f"{p}: no such file or folder")
    if not files:
        raise ConversionError("no input files given")
    return sorted(files, key=str)


def chunk_files(files: Sequence[Path], per_shard: int,
                key: Callable[[Path], Any] = lambda p: p.parent) -> list[list[Path]]:
    """Split sorted files into shards: consecutive runs of at most `per_shard` files with the same `key`.

    The default key is the file's folder, so a shard never mixes two input folders (train and val).
    Deterministic: the same files always give the same groups.
    """
    if per_shard < 1:
        raise ConversionError(f"files per shard must be >= 1, not {per_shard}")
    groups: list[list[Path]] = []
    last_key: Any = object()
    for f in files:
        k = key(f)
        if not groups or k != last_key or len(groups[-1]) >= per_shard:
            groups.append([])
            last_key = k
        groups[-1].append(f)
    return groups


@dataclass(frozen=True)
class ShardTask:
    index: int
    name: str  # samples/part-00003-of-00016.parquet, relative to the folder
    tracks: str  # tracks/part-00003-of-00016.parquet (.arrow beside Arrow shards)
    files: tuple[str, ...]
    span: Span | None = None  # the records of files[0] this shard holds, when large files are cut


@dataclass(frozen=True)
class Job:
    """What every task needs (options only, small): pickled with each task, or put once in Ray's object store."""

    dataset: str
    reader: SceneReader
    config: VectorizeConfig
    fmt: str
    staging: str
    grouped: bool
    compression: str | None = None  # a codec of writer.COMPRESSIONS[fmt]; None: the format's default
    map_layout: str = "samples"  # or "table": the map in maps/, once per scenario


def fingerprint(dataset: str, fmt: str, config: VectorizeConfig, extra: dict[str, Any],
                tasks: Sequence[ShardTask]) -> str:
    """A hash of everything the output depends on: inputs (absolute path or URL, size, the span of a cut
    file), dataset, format, options, kemp version."""
    spec = {
        "schema_version": schema_version(extra.get("map_layout", "samples")), "kemp_version": __version__,
        "dataset": dataset, "format": fmt,
        "config": config.to_dict(), "extra": extra,
        "shards": [[[input_identity(as_input(p)), input_size(as_input(p))] for p in t.files]
                   + ([[t.span.start, t.span.end]] if t.span is not None else []) for t in tasks],
    }
    return hashlib.sha256(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:16]


def plan_tasks(files: Sequence[Any], fmt: str, reader: SceneReader,
               group: Callable[[list[Path]], list[list[Path]]] | None, records_per_shard: int | None,
               ) -> list[ShardTask]:
    """The shards: one per input file, or per group of files, or per run of at most `records_per_shard`
    records of a file (files whose framing is not clean stay whole). A function of the inputs and options."""
    if group is not None:
        groups: list[tuple[list[Any], Span | None]] = [(g, None) for g in group(list(files))]
    elif records_per_shard:
        splitter = getattr(reader, "spans", None)
        if splitter is None:
            raise ConversionError("records per shard: this dataset's files cannot be cut (use its files per shard)")
        groups = []
        for f in files:
            spans = splitter(f, records_per_shard)
            if spans and len(spans) > 1:
                groups.extend(([f], span) for span in spans)
            else:
                groups.append(([f], None))
    else:
        groups = [([f], None) for f in files]
    n = len(groups)
    return [ShardTask(i, samples_file(i, n, fmt), tracks_file(i, n, fmt), tuple(str(f) for f in g), span)
            for i, (g, span) in enumerate(groups)]
