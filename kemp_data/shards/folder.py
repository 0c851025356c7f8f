"""Whole shard folders: describe, verify, merge, split, filter and upgrade them (the `kemp-shards` command).

Every operation that writes builds a complete folder (samples/, tracks/, manifest.json last) in a hidden staging
folder beside its destination and renames it into place only when it is complete, so a crash, a full disk or
a bad option never leaves a folder that looks done; an existing destination is replaced only with
`overwrite=True`, and only if it is a kemp shard folder (or empty). Every input file is checked against its
manifest (size and CRC-32C) before it is used, so a damaged shard is an error naming it, never a changed
folder. The manifests of derived folders keep the conversion's settings and sources and add `derived_from`.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import zipfile
from collections.abc import Callable, Collection, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from kemp_data import __version__
from kemp_data.io.arrow import to_numpy
from kemp_data.io.atomic import write_failure_reason
from kemp_data.io.parquet import open_parquet
from kemp_data.scene import ObjectType
from kemp_data.shards.manifest import (
    EXTENSION,
    MANIFEST,
    MAPS_DIR,
    SAMPLES_DIR,
    TRACKS_DIR,
    ShardError,
    crc32c_file,
    entry_files,
    file_entries,
    map_layout,
    part_name,
    read_manifest,
    verify_file,
)
from kemp_data.shards.reader import Scenes, file_rows, iter_batches, iter_groups_stored
from kemp_data.shards.schema import COLUMNS, SCHEMA_NAME, SCHEMA_VERSION, columns, schema_version
from kemp_data.shards.tracks import ScenarioTracks, TracksWriter, read_tracks_file
from kemp_data.shards.writer import ShardWriter
from kemp_data.vectorize.config import VectorizeConfig

# Manifest keys that describe one folder's files (rebuilt for a derived folder); every other key is a setting
# of the conversion and is carried over.
_PER_FOLDER = ("schema", "schema_version", "kemp_version", "shards", "sources", "totals", "fingerprint",
               "derived_from", "columns")
# Settings two folders must share to be merged (the decoder, e.g., is not one: both decoders give the same bytes).
_MERGE_KEYS = ("dataset", "format", "compression", "map_layout", "config")
SCALAR_COLUMNS = tuple(name for name, (_, shape, _) in COLUMNS.items() if not shape)


# ----------------------------------------------------------------------------------------------------------------
# Reading about a folder


def describe(folder: str | os.PathLike[str]) -> dict[str, Any]:
    """What `kemp-shards info` prints: dataset, format, counts, configuration and size of a shard folder."""
    m = read_manifest(folder)
    samples_bytes = sum(s["bytes"] for s in m["shards"])
    tracks_bytes = sum(s["tracks_bytes"] for s in m["shards"])
    maps_bytes = sum(s.get("maps_bytes", 0) for s in m["shards"])
    out = {
        "folder": str(folder), "schema": m["schema"], "schema_version": m["schema_version"],
        "kemp_version": m.get("kemp_version"), "dataset": m["dataset"], "format": m["format"],
        "compression": m.get("compression"), "map_layout": map_layout(m), "shards": len(m["shards"]),
        "scenarios": sum(s["scenarios"] for s in m["shards"]), "samples": sum(s["samples"] for s in m["shards"]),
        "bytes": {"samples": samples_bytes, "tracks": tracks_bytes,
                  **({"maps": maps_bytes} if map_layout(m) == "table" else {}),
                  "total": samples_bytes + tracks_bytes + maps_bytes},
        "sources": len(m.get("sources", [])), "config": m["config"],
    }
    if map_layout(m) == "table":
        out["map_segments"] = sum(s.get("maps_rows", 0) for s in m["shards"])
    if isinstance(m.get(m["dataset"]), dict):
        out[m["dataset"]] = m[m["dataset"]]
    if "derived_from" in m:
        out["derived_from"] = m["derived_from"]
    return out


def verify(folder: str | os.PathLike[str]) -> list[str]:
    """Every problem of a shard folder, one line each naming the file (empty: the folder is sound).

    Checks every file the manifest lists (present, its size, its CRC-32C, its row count) and that samples/,
    tracks/ and maps/ hold no other part files (a table tool pointed at the folder would read them too). A
    manifest that cannot be read raises ShardError."""
    folder = Path(folder)
    m = read_manifest(folder)
    problems = []
    listed = set()
    rows_of = {"samples": "samples", "tracks": "scenarios", "maps": "maps_rows"}
    for shard in m["shards"]:
        for rel, size, crc, kind in entry_files(shard):
            listed.add(rel)
            try:
                path = verify_file(folder, rel, size, crc)
            except ShardError as exc:
                problems.append(str(exc))
                continue
            want = shard.get(rows_of[kind])
            try:
                got = file_rows(path)
            except (OSError, ValueError, pa.ArrowException, zipfile.BadZipFile) as exc:
                problems.append(f"{path}: unreadable although its CRC-32C matches the manifest: {exc}")
                continue
            if want is not None and got != want:
                problems.append(f"{path}: {got} rows, the manifest says {want} {kind} rows")
    for sub in (SAMPLES_DIR, TRACKS_DIR, MAPS_DIR):
        for path in sorted((folder / sub).glob("*")) if (folder / sub).is_dir() else []:
            if not path.name.startswith((".", "_")) and f"{sub}/{path.name}" not in listed:
                problems.append(f"{path}: not listed in the manifest (a table tool reading {folder / sub} reads it)")
    return problems


def scenario_ids(folder: str | os.PathLike[str], *, verify_files: bool = True) -> list[list[str]]:
    """Per shard, the scenario ids of its tracks table, in order (every scenario, with samples or not)."""
    m = read_manifest(folder)
    out = []
    for shard in m["shards"]:
        path = (verify_file(folder, shard["tracks_file"], shard["tracks_bytes"], shard["tracks_crc32c"])
                if verify_files else Path(folder) / shard["tracks_file"])
        if path.suffix == ".arrow":
            with pa.memory_map(str(path)) as source:
                out.append(ipc.open_file(source).read_all().column("scenario_id").to_pylist())
        else:
            out.append(pq.read_table(path, columns=["scenario_id"]).column("scenario_id").to_pylist())
    return out


# ----------------------------------------------------------------------------------------------------------------
# Writing a new folder


def _write_error(path: Path, exc: OSError) -> ShardError:
    return ShardError(f"{path}: cannot write it: {write_failure_reason(exc)}; nothing was written")


def _inside(a: Path, b: Path) -> bool:
    return a == b or b in a.parents


class _Destination:
    """A folder built whole in a hidden staging folder beside `dst`, then renamed to `dst`."""

    def __init__(self, dst: str | os.PathLike[str], *, overwrite: bool, inputs: Sequence[str | os.PathLike[str]]):
        self.dst = Path(dst)
        resolved = self.dst.resolve()
        for src in inputs:
            s = Path(src).resolve()
            if _inside(resolved, s) or _inside(s, resolved):
                raise ShardError(f"{self.dst}: the output folder must not be, contain or lie inside an input ({src})")
        if self.dst.exists() or self.dst.is_symlink():
            if not self.dst.is_dir():
                raise ShardError(f"{self.dst}: exists and is not a folder")
            if not overwrite:
                raise ShardError(f"{self.dst}: exists (pass --overwrite to replace it)")
            contents = [p for p in self.dst.iterdir() if not p.name.startswith(".")]
            ours = (self.dst / MANIFEST).is_file() or all(p.is_dir() and (p / MANIFEST).is_file() for p in contents)
            if not ours:  # neither a shard folder nor a folder of them (a split's output), nor empty
                raise ShardError(f"{self.dst}: not a kemp shard folder (no {MANIFEST}); refusing to overwrite it")
        self.staging = self.dst.parent / f".{self.dst.name}.kemp-tmp-{os.getpid()}"

    def __enter__(self) -> Path:
        try:
            self.dst.parent.mkdir(parents=True, exist_ok=True)
            if self.staging.exists():
                shutil.rmtree(self.staging)
            self.staging.mkdir()
        except OSError as exc:
            raise _write_error(self.staging, exc) from None
        return self.staging

    def __exit__(self, exc_type: object, exc: BaseException | None, tb: object) -> None:
        if exc_type is not None:
            shutil.rmtree(self.staging, ignore_errors=True)
            if isinstance(exc, OSError):
                raise _write_error(self.dst, exc) from exc  # (the staging names mean nothing to the user)
            return
        old = self.dst.parent / f".{self.dst.name}.kemp-old-{os.getpid()}"
        try:
            if self.dst.exists():
                os.replace(self.dst, old)
            os.replace(self.staging, self.dst)
        except OSError as err:
            shutil.rmtree(self.staging, ignore_errors=True)
            raise _write_error(self.dst, err) from None
        shutil.rmtree(old, ignore_errors=True)


@dataclass
class _Part:
    """One shard of a folder being built: its files under temporary names, counts and sources."""

    samples: Path
    tracks: Path
    scenarios: int
    samples_rows: int
    sources: list[dict[str, Any]]
    skipped_targets: int = 0
    maps: Path | None = None  # the map table (map layout "table")
    maps_rows: int = 0


@dataclass
class _Builder:
    """Shards written into `root` (samples/ and tracks/ under temporary names), named and listed at `finish`."""

    root: Path
    template: dict[str, Any]  # the manifest whose settings the new folder keeps
    parts: list[_Part] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.map_layout = map_layout(self.template)
        self.table = self.map_layout == "table"
        for sub in (SAMPLES_DIR, TRACKS_DIR) + ((MAPS_DIR,) if self.table else ()):
            (self.root / sub).mkdir(parents=True, exist_ok=True)
        self.fmt = self.template["format"]
        self.compression = self.template.get("compression")
        self.config = VectorizeConfig.from_dict(self.template["config"])

    def _tmp(self, sub: str, ext: str) -> Path:
        return self.root / sub / f".new-{len(self.parts):05d}{ext}"

    def copy(self, folder: Path, shard: dict[str, Any], sources: list[dict[str, Any]]) -> None:
        """Copy a shard's files as they are (checked against their manifest after the copy)."""
        paths = []
        subs = {"samples": SAMPLES_DIR, "tracks": TRACKS_DIR, "maps": MAPS_DIR}
        for rel, size, crc, kind in entry_files(shard):
            dst = self._tmp(subs[kind], Path(rel).suffix)
            shutil.copyfile(folder / rel, dst)
            if dst.stat().st_size != size or crc32c_file(dst) != crc:
                raise ShardError(f"{folder / rel}: damaged: does not match its manifest entry (size and CRC-32C)")
            paths.append(dst)
        self.parts.append(_Part(paths[0], paths[1], shard["scenarios"], shard["samples"], sources,
                                shard.get("skipped_targets", 0), paths[2] if len(paths) > 2 else None,
                                shard.get("maps_rows", 0)))

    @contextlib.contextmanager
    def shard(self, sources: list[dict[str, Any]], *, keep_empty: bool = False,
              skipped_targets: int = 0) -> Iterator[_ShardSink]:
        """Write one new shard from rows: `with builder.shard(sources) as sink: sink.samples(batch) ...`. A shard
        that receives no scenario and no sample is dropped, unless `keep_empty`."""
        ext = EXTENSION[self.fmt]
        samples = self._tmp(SAMPLES_DIR, ext)
        tracks = self._tmp(TRACKS_DIR, ".arrow" if self.fmt == "arrow" else ".parquet")
        maps = self._tmp(MAPS_DIR, ext) if self.table else None
        with ShardWriter(samples, self.config, self.fmt, compression=self.compression, map_layout=self.map_layout,
                         maps_path=maps) as sw, TracksWriter(tracks, self.compression) as tw:
            sink = _ShardSink(sw, tw)
            yield sink
        if sink.scenarios or sw.rows or keep_empty:
            self.parts.append(_Part(samples, tracks, sink.scenarios, sw.rows, sources, skipped_targets, maps,
                                    sw.maps_rows))
        else:
            for path in (samples, tracks, maps):
                if path is not None:
                    path.unlink()

    def finish(self, derived_from: dict[str, Any], *, allow_empty: bool = False) -> dict[str, Any]:
        """Name the shards part-i-of-n, write the manifest (last) and return it."""
        if not self.parts and not allow_empty:
            raise ShardError(f"{derived_from.get('command', 'the operation')} selected no scenario: nothing to write")
        n = len(self.parts)
        sources: list[dict[str, Any]] = []
        shards: list[dict[str, Any]] = []
        for i, part in enumerate(self.parts):
            rel_s = f"{SAMPLES_DIR}/{part_name(i, n, part.samples.suffix)}"
            rel_t = f"{TRACKS_DIR}/{part_name(i, n, part.tracks.suffix)}"
            os.replace(part.samples, self.root / rel_s)
            os.replace(part.tracks, self.root / rel_t)
            entry = {"file": rel_s, "source": len(sources), "num_sources": len(part.sources),
                     "scenarios": part.scenarios, "samples": part.samples_rows,
                     "skipped_targets": part.skipped_targets,
                     "bytes": (self.root / rel_s).stat().st_size, "crc32c": crc32c_file(self.root / rel_s),
                     "tracks_file": rel_t, "tracks_bytes": (self.root / rel_t).stat().st_size,
                     "tracks_crc32c": crc32c_file(self.root / rel_t)}
            if part.maps is not None:
                rel_m = f"{MAPS_DIR}/{part_name(i, n, part.maps.suffix)}"
                os.replace(part.maps, self.root / rel_m)
                entry.update({"maps_file": rel_m, "maps_bytes": (self.root / rel_m).stat().st_size,
                              "maps_crc32c": crc32c_file(self.root / rel_m), "maps_rows": part.maps_rows})
            shards.append(entry)
            sources.extend(part.sources)
        settings = {k: v for k, v in self.template.items() if k not in _PER_FOLDER}
        manifest = {
            "schema": SCHEMA_NAME, "schema_version": schema_version(self.map_layout), "kemp_version": __version__,
            **{k: settings.pop(k) for k in ("dataset", "format", "config") if k in settings},
            "columns": {k: {"dtype": str(d), "shape": list(s)} for k, (d, s) in columns(self.config).items()},
            "sources": sources, "shards": shards,
            "totals": {"scenarios": sum(s["scenarios"] for s in shards), "samples": sum(s["samples"] for s in shards),
                       "bytes_written": sum(s["bytes"] + s["tracks_bytes"] + s.get("maps_bytes", 0) for s in shards),
                       "bytes_read": sum(s.get("bytes", 0) for s in sources)},
            **settings,
            "derived_from": derived_from,
        }
        (self.root / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        return manifest


class _ShardSink:
    def __init__(self, sw: ShardWriter, tw: TracksWriter) -> None:
        self._sw, self._tw, self.scenarios = sw, tw, 0

    def samples(self, batch: dict[str, np.ndarray], segments: dict[str, np.ndarray] | None = None) -> None:
        self._sw.write(batch, segments)

    def tracks(self, st: ScenarioTracks) -> None:
        self._tw.write(st)
        self.scenarios += 1


def _sources_of(manifest: dict[str, Any], shard: dict[str, Any]) -> list[dict[str, Any]]:
    return list(manifest.get("sources", [])[shard["source"]: shard["source"] + shard["num_sources"]])


def _take(batch: dict[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    return {k: v[keep] for k, v in batch.items()}


def _used_segments(samples: dict[str, np.ndarray],
                   segments: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """One scene's samples (stored, with map_segment) and its map table cut to the rows they use, renumbered."""
    rows = samples["map_segment"]
    used = np.unique(rows[rows >= 0])
    if len(used) == len(segments["segment"]):
        return samples, segments
    renumbered = np.where(rows >= 0, np.searchsorted(used, rows), -1).astype(rows.dtype)
    cut = {k: v[used] for k, v in segments.items()}
    cut["segment"] = np.arange(len(used), dtype=segments["segment"].dtype)
    return {**samples, "map_segment": renumbered}, cut


def _pruned(st: ScenarioTracks, kept_ids: Collection[int]) -> ScenarioTracks:
    """The scenario's tracks with `tracks_to_predict` (and `difficulty`) cut to the targets whose samples are kept."""
    keep = np.array([int(st.track_id[i]) in kept_ids for i in st.tracks_to_predict], bool)
    if keep.all():
        return st
    return ScenarioTracks(**{**st.__dict__, "tracks_to_predict": st.tracks_to_predict[keep],
                             "difficulty": st.difficulty[keep] if len(st.difficulty) == len(keep) else st.difficulty})


def _rewrite(folder: Path, manifest: dict[str, Any], outputs: Sequence[_Builder],
             route_scenario: Callable[[str], int | None],
             keep_samples: Callable[[dict[str, np.ndarray]], np.ndarray] | None = None,
             prune: bool = False) -> None:
    """Copy the rows of every shard of `folder` into `outputs`: a scenario goes to output
    `route_scenario(id)` (None: nowhere), each of its samples too unless `keep_samples(batch)` (a boolean mask)
    drops it. With `prune`, a scenario none of whose samples is kept is dropped, and its tracks_to_predict is cut
    to the targets kept."""
    for index, shard in enumerate(manifest["shards"]):
        tracks_path = verify_file(folder, shard["tracks_file"], shard["tracks_bytes"], shard["tracks_crc32c"])
        sources = _sources_of(manifest, shard)
        with contextlib.ExitStack() as stack:
            sinks = [stack.enter_context(b.shard(sources)) for b in outputs]
            kept: list[dict[str, set[int]]] = [{} for _ in outputs]
            # A folder of map layout "table" is rewritten as stored, a row group at a time and then scene by scene:
            # the samples kept with their rows of the map table (cut to the segments they use), never expanded.
            groups: Iterator[tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None, Scenes]] = (
                iter_groups_stored(folder, index) if map_layout(manifest) == "table"
                else ((b, None, [(0, len(b["track_id"]), 0, 0)]) for b in iter_batches(folder, 1024, shards=[index])))
            for batch, segments, scenes in groups:
                dest = np.array([-1 if (k := route_scenario(str(s))) is None else k for s in batch["scenario_id"]],
                                np.int64)
                mask = keep_samples(batch) if keep_samples is not None else np.ones(len(dest), bool)
                for a, b, s0, s1 in scenes:
                    for k, sink in enumerate(sinks):
                        rows = (dest[a:b] == k) & mask[a:b]
                        if not rows.any():
                            continue
                        part = _take({name: v[a:b] for name, v in batch.items()}, rows)
                        if segments is None:
                            sink.samples(part)
                        else:
                            sink.samples(*_used_segments(part, {name: v[s0:s1] for name, v in segments.items()}))
                        for sid, tid in zip(part["scenario_id"], part["track_id"], strict=True):
                            kept[k].setdefault(str(sid), set()).add(int(tid))
            for st in read_tracks_file(tracks_path):
                k = route_scenario(st.scenario_id)
                if k is None:
                    continue
                if prune:
                    ids = kept[k].get(st.scenario_id)
                    if not ids:
                        continue
                    st = _pruned(st, ids)
                sinks[k].tracks(st)


def _derived(command: str, inputs: Sequence[str | os.PathLike[str]], **details: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"command": command, "inputs": []}
    for folder in inputs:
        m = json.loads((Path(folder) / MANIFEST).read_text())
        out["inputs"].append({"folder": str(folder), "kemp_version": m.get("kemp_version"),
                              **({"fingerprint": m["fingerprint"]} if "fingerprint" in m else {}),
                              **({"derived_from": m["derived_from"]} if "derived_from" in m else {})})
    return {**out, **details}


# ----------------------------------------------------------------------------------------------------------------
# The operations


def merge(inputs: Sequence[str | os.PathLike[str]], out: str | os.PathLike[str], *,
          overwrite: bool = False) -> dict[str, Any]:
    """One folder holding every shard of `inputs`, in order, copied byte for byte. The folders must share dataset,
    format, compression and configuration, and no scenario may be in two of them. Returns the new manifest."""
    if len(inputs) < 2:
        raise ShardError("merge needs at least two shard folders")
    manifests = [read_manifest(f) for f in inputs]
    first = manifests[0]
    for folder, m in zip(inputs[1:], manifests[1:], strict=True):
        for key in (*_MERGE_KEYS, first["dataset"]):
            if m.get(key) != first.get(key):
                raise ShardError(f"{folder}: its {key} differs from {inputs[0]}'s ({json.dumps(m.get(key))} vs "
                                 f"{json.dumps(first.get(key))}); only folders of the same dataset, format, "
                                 "compression and configuration can be merged")
    seen: dict[str, str] = {}
    for folder in inputs:
        for ids in scenario_ids(folder):
            for sid in ids:
                if sid in seen:
                    raise ShardError(f"{folder}: scenario {sid} is also in {seen[sid]}; a merged folder holds each "
                                     "scenario once")
                seen[sid] = str(folder)
    dest = _Destination(out, overwrite=overwrite, inputs=inputs)
    with dest as root:
        builder = _Builder(root, first)
        for folder, m in zip(inputs, manifests, strict=True):
            for shard in m["shards"]:
                builder.copy(Path(folder), shard, _sources_of(m, shard))
        return builder.finish(_derived("merge", inputs))


def split(folder: str | os.PathLike[str], out: str | os.PathLike[str], *, fraction: float, seed: int = 0,
          names: tuple[str, str] = ("train", "val"), overwrite: bool = False) -> dict[str, dict[str, Any]]:
    """Two folders, `out/<names[0]>` with `fraction` of the scenarios (rounded) and `out/<names[1]>` with the rest,
    drawn by scenario with `seed`, so no scenario is in both. Returns {name: manifest}."""
    if not 0.0 < fraction < 1.0:
        raise ShardError(f"--fraction must be between 0 and 1 (exclusive), not {fraction}")
    if len(names) != 2 or names[0] == names[1] or any(not n or "/" in n or n.startswith(".") for n in names):
        raise ShardError(f"the two parts need two different plain folder names, not {list(names)}")
    folder = Path(folder)
    manifest = read_manifest(folder)
    ids = sorted({sid for shard_ids in scenario_ids(folder) for sid in shard_ids})
    if len(ids) < 2:
        raise ShardError(f"{folder}: {len(ids)} scenario(s); a split needs at least two")
    order = np.random.default_rng(seed).permutation(len(ids))
    n_first = min(max(int(round(fraction * len(ids))), 1), len(ids) - 1)
    part = {ids[i]: (0 if rank < n_first else 1) for rank, i in enumerate(order)}
    dest = _Destination(out, overwrite=overwrite, inputs=[folder])
    with dest as root:
        builders = [_Builder(root / name, manifest) for name in names]
        _rewrite(folder, manifest, builders, part.get)
        return {name: b.finish(_derived("split", [folder], fraction=fraction, seed=seed, part=name,
                                        scenarios=n_first if k == 0 else len(ids) - n_first))
                for k, (name, b) in enumerate(zip(names, builders, strict=True))}


def _where_mask(where: str) -> Callable[[dict[str, np.ndarray]], np.ndarray]:
    """A row mask from a SQL boolean expression over the scalar columns, evaluated by DuckDB."""
    try:
        import duckdb
    except ImportError:
        raise ShardError("--where needs DuckDB: pip install 'kemp[sql]' (or duckdb)") from None
    con = duckdb.connect()

    def mask(batch: dict[str, np.ndarray]) -> np.ndarray:
        table = pa.table({**{k: pa.array(batch[k].tolist() if batch[k].dtype == object else batch[k])
                             for k in SCALAR_COLUMNS if k in batch},
                          "__kemp_row": pa.array(np.arange(len(batch["track_id"])))})
        con.register("samples", table)
        try:
            rows = con.execute(f"SELECT __kemp_row FROM samples WHERE ({where})").fetchnumpy()["__kemp_row"]
        except duckdb.Error as exc:
            first = str(exc).strip().splitlines()[0]
            raise ShardError(f"--where {where!r}: {first} (the columns are: {', '.join(SCALAR_COLUMNS)})") from None
        finally:
            con.unregister("samples")
        out = np.zeros(len(batch["track_id"]), bool)
        out[np.asarray(rows, np.int64)] = True
        return out

    return mask


def filter_folder(folder: str | os.PathLike[str], out: str | os.PathLike[str], *,
                  scenario_ids_: Collection[str] | None = None, object_types: Sequence[str] = (),
                  where: str | None = None, overwrite: bool = False) -> dict[str, Any]:
    """A folder with the samples that pass every given filter: scenario ids, the target's object type (names:
    vehicle, pedestrian, cyclist, other), a SQL `where` over the scalar columns (DuckDB). A scenario stays when
    it keeps a sample (with ids only: when it is named), with its tracks_to_predict cut to the targets kept, so
    the folder scores as it is."""
    folder = Path(folder)
    if scenario_ids_ is None and not object_types and where is None:
        raise ShardError("filter: give at least one of scenario ids, --type or --where")
    manifest = read_manifest(folder)
    wanted = set(scenario_ids_) if scenario_ids_ is not None else None
    try:
        codes = np.array([ObjectType[t.upper()].value for t in object_types], np.int8)
    except KeyError as exc:
        raise ShardError(f"unknown object type {exc.args[0].lower()!r} (choose from "
                         f"{', '.join(t.name.lower() for t in ObjectType if t != ObjectType.UNSET)})") from None
    where_mask = _where_mask(where) if where is not None else None

    def keep(batch: dict[str, np.ndarray]) -> np.ndarray:
        mask = np.ones(len(batch["track_id"]), bool)
        if len(codes):
            mask &= np.isin(batch["object_type"], codes)
        if where_mask is not None and mask.any():
            mask &= where_mask(batch)
        return mask

    sample_filter = bool(len(codes)) or where is not None
    dest = _Destination(out, overwrite=overwrite, inputs=[folder])
    with dest as root:
        builder = _Builder(root, manifest)
        _rewrite(folder, manifest, [builder], lambda sid: 0 if wanted is None or sid in wanted else None,
                 keep if sample_filter else None, prune=sample_filter)
        details: dict[str, Any] = {}
        if wanted is not None:
            details["scenario_ids"] = sorted(wanted)
        if object_types:
            details["object_types"] = list(object_types)
        if where is not None:
            details["where"] = where
        return builder.finish(_derived("filter", [folder], **details))


# ----------------------------------------------------------------------------------------------------------------
# Schema version 1 → 2


def _v1_manifest(folder: Path) -> dict[str, Any]:
    path = folder / MANIFEST
    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ShardError(f"{path}: not a readable manifest ({exc})") from None
    if not isinstance(m, dict) or m.get("schema") != SCHEMA_NAME:
        raise ShardError(f"{folder}: not a kemp shard folder")
    return m


def _v1_batches(path: Path, shapes: dict[str, list[int]]) -> Iterator[dict[str, np.ndarray]]:
    """The samples of a version-1 shard file (flat list columns) as arrays shaped as `shapes` says."""
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            data = {n: z[n] for n in z.files}
        yield {k: v.astype(object) if v.dtype.kind == "U" else v for k, v in data.items()}
        return
    if path.suffix == ".parquet":
        batches: Iterator[pa.RecordBatch] = open_parquet(path).iter_batches(batch_size=1024)
    else:
        source = pa.memory_map(str(path))
        reader = ipc.open_file(source)
        batches = (reader.get_batch(i) for i in range(reader.num_record_batches))
    for batch in batches:
        out = {}
        for name in batch.schema.names:
            col = batch.column(name)
            if pa.types.is_fixed_size_list(col.type):
                out[name] = to_numpy(col.flatten()).reshape(len(col), *shapes[name])
            elif pa.types.is_string(col.type) or pa.types.is_dictionary(col.type):
                out[name] = np.asarray(col.to_pylist(), dtype=object)
            else:
                out[name] = to_numpy(col)
        yield out


def upgrade(folder: str | os.PathLike[str], out: str | os.PathLike[str], *, overwrite: bool = False) -> dict[str, Any]:
    """Rewrite a schema-version-1 folder (kemp 0.1) as a version-2 folder: the same shards, rows, arrays and
    manifest settings, in the samples/ + tracks/ layout with nested list types and page checksums."""
    folder = Path(folder)
    m = _v1_manifest(folder)
    if m.get("schema_version") == SCHEMA_VERSION:
        raise ShardError(f"{folder}: already schema version {SCHEMA_VERSION}; nothing to upgrade")
    if m.get("schema_version") != 1:
        raise ShardError(f"{folder}: schema version {m.get('schema_version')!r}; upgrade reads version 1")
    shapes = {k: v["shape"] for k, v in m["columns"].items()}
    for rel, size, crc, _ in file_entries(m):
        verify_file(folder, rel, size, crc)
    dest = _Destination(out, overwrite=overwrite, inputs=[folder])
    with dest as root:
        builder = _Builder(root, m)
        for shard in m["shards"]:
            with builder.shard(_sources_of(m, shard), keep_empty=True,
                               skipped_targets=shard.get("skipped_targets", 0)) as sink:
                for batch in _v1_batches(folder / shard["file"], shapes):
                    sink.samples(batch)
                for st in read_tracks_file(folder / shard["tracks_file"]):
                    sink.tracks(st)
        return builder.finish(_derived("upgrade", [folder], from_schema_version=1), allow_empty=True)
