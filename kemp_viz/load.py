"""Scenes to draw, from raw WOMD / Argoverse files or from a kemp shard folder.

`load_scene_views(source, scenario_ids=..., limit=...)` recognises the source:

- a **shard folder** (has ``manifest.json``, written by kemp-preprocess): the ground-truth table's tracks
  (every track valid at the current step, the targets and the SDC), the samples' targets and map segments;
- **WOMD** Scenario (or tf.Example) TFRecord files, or folders of ``*.tfrecord`` / ``*.tfrecord-*``;
- **Argoverse 1** forecasting CSVs or folders of them (with ``map_dir``: the city vector maps);
- **Argoverse 2** scenario folders (``<id>/scenario_<id>.parquet`` + the map JSON), parquet files, or
  split folders of scenario folders.

Everything comes back in the world frame (`SceneView`). Errors are `VizError`s naming the source and the
scenario.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

from kemp_data.av1 import CityMaps, read_av1_file
from kemp_data.av2 import read_av2_scenario
from kemp_data.io.fs import folder_files
from kemp_data.io.patterns import AV1_PATTERNS, AV2_PATTERNS, WOMD_PATTERNS
from kemp_data.shards.folder import scenario_ids
from kemp_data.shards.manifest import read_manifest, verify_file
from kemp_data.shards.reader import iter_batches
from kemp_data.shards.tracks import read_tracks_file
from kemp_data.womd import read_womd_file
from kemp_viz import VizError
from kemp_viz.scene_view import SceneView, map_from_samples, view_from_scene

SOURCE_KINDS = ("shards", "womd", "av1", "av2")
_SAMPLE_COLUMNS = ["scenario_id", "track_id", "origin_x", "origin_y", "origin_heading", "map_xy", "map_valid",
                   "map_type", "map_feature_id"]


def _listed(items: Sequence[str], limit: int = 5) -> str:
    shown = ", ".join(repr(x) for x in items[:limit])
    return shown if len(items) <= limit else f"{shown}, … ({len(items)} in all)"


def detect_source(source: str | os.PathLike[str]) -> str:
    """'shards', 'womd', 'av1' or 'av2' for a path; VizError when it is none of them."""
    path = Path(source)
    if not path.exists():
        raise VizError(f"{path}: no such file or folder")
    if path.is_dir():
        if (path / "manifest.json").is_file():
            return "shards"
        if folder_files(path, AV2_PATTERNS):
            return "av2"
        if folder_files(path, AV1_PATTERNS):
            return "av1"
        if folder_files(path, WOMD_PATTERNS):
            return "womd"
        raise VizError(f"{path}: not a kemp shard folder (no manifest.json) and holds no WOMD TFRecords "
                       f"(*.tfrecord, *.tfrecord-*), Argoverse 1 CSVs or Argoverse 2 scenario_*.parquet files")
    if path.suffix == ".csv":
        return "av1"
    if path.suffix == ".parquet":
        return "av2"
    return "womd"  # any other file is read as a TFRecord, which says clearly when it is not one


def _iter_womd(path: Path) -> Iterator[SceneView]:
    files = folder_files(path, WOMD_PATTERNS) if path.is_dir() else [path]
    for f in files:
        for rec in read_womd_file(f):
            yield view_from_scene(rec.scene, str(f))


def _iter_av1(path: Path, map_dir: str | os.PathLike[str] | None, wanted: set[str] | None) -> Iterator[SceneView]:
    maps = CityMaps(map_dir) if map_dir is not None else None
    files = folder_files(path, AV1_PATTERNS) if path.is_dir() else [path]
    if wanted is not None and path.is_dir():  # a sequence's file is named after its id: read only those
        named = [f for f in files if f.stem in wanted]
        files = named if len(named) == len(wanted) else files
    for f in files:
        yield view_from_scene(read_av1_file(f, maps=maps), str(f))


def _iter_av2(path: Path, wanted: set[str] | None) -> Iterator[SceneView]:
    files = folder_files(path, AV2_PATTERNS) if path.is_dir() else [path]
    if wanted is not None:
        named = [f for f in files if f.stem.removeprefix("scenario_") in wanted]
        files = named if len(named) == len(wanted) else files
    for f in files:
        yield view_from_scene(read_av2_scenario(f), str(f))


def _iter_shards(folder: Path, wanted: set[str] | None) -> Iterator[SceneView]:
    """Per shard: its ground-truth table, then the samples of the scenarios wanted."""
    manifest = read_manifest(folder)
    for index, shard in enumerate(manifest["shards"]):
        tracks_path = verify_file(folder, shard["tracks_file"], shard["tracks_bytes"], shard["tracks_crc32c"])
        tables = {st.scenario_id: st for st in read_tracks_file(tracks_path)
                  if wanted is None or st.scenario_id in wanted}
        if not tables:
            continue
        samples: dict[str, dict[str, list[np.ndarray]]] = {}
        for batch in iter_batches(folder, batch_size=256, columns=_SAMPLE_COLUMNS, shards=[index]):
            sids = batch["scenario_id"]
            for sid in set(sids.tolist()) & tables.keys():
                rows = sids == sid
                part = samples.setdefault(sid, {})
                for k, v in batch.items():
                    part.setdefault(k, []).append(v[rows])
        for sid, st in tables.items():
            cols = {k: np.concatenate(v) for k, v in samples.get(sid, {}).items()}
            if cols:
                where = {int(t): i for i, t in enumerate(st.track_id)}
                targets = np.array([where[int(t)] for t in cols["track_id"] if int(t) in where], np.int64)
                map_type, map_points, map_closed = map_from_samples(cols)
            else:  # a scenario without samples (e.g. no target valid now): its tracks, no map
                targets = st.tracks_to_predict.astype(np.int64)
                map_type, map_points, map_closed = np.zeros(0, np.int8), (), np.zeros(0, bool)
            yield SceneView(
                dataset=st.dataset, scenario_id=st.scenario_id, current_index=st.current_index,
                track_id=st.track_id, object_type=st.object_type, states=st.states[..., :5].copy(),
                valid=st.valid, targets=targets, sdc_index=st.sdc_index, map_type=map_type,
                map_points=map_points, map_closed=map_closed, track_name=st.track_name, source=str(folder))


def _shard_scenario_ids(folder: Path) -> list[str]:
    """The scenario ids of a shard folder's ground-truth tables, in order."""
    return [sid for shard in scenario_ids(folder) for sid in shard]


def iter_scene_views(source: str | os.PathLike[str], *, kind: str | None = None,
                     map_dir: str | os.PathLike[str] | None = None,
                     scenario_ids: Sequence[str] | None = None) -> Iterator[SceneView]:
    """Every scenario of a source in file order (`scenario_ids`: a hint that lets shard folders and
    Argoverse folders skip the others; the caller still filters)."""
    path = Path(source)
    kind = kind or detect_source(path)
    if kind not in SOURCE_KINDS:
        raise VizError(f"unknown source kind {kind!r}; choose one of {', '.join(SOURCE_KINDS)}")
    if not path.exists():
        raise VizError(f"{path}: no such file or folder")
    wanted = set(scenario_ids) if scenario_ids else None
    try:
        if kind == "shards":
            yield from _iter_shards(path, wanted)
        elif kind == "womd":
            yield from _iter_womd(path)
        elif kind == "av1":
            yield from _iter_av1(path, map_dir, wanted)
        else:
            yield from _iter_av2(path, wanted)
    except VizError:
        raise
    except (ValueError, OSError, RuntimeError) as exc:
        msg = str(exc)
        raise VizError(msg if str(path) in msg else f"{path}: cannot read it as {kind}: {msg}") from exc
    except Exception as exc:  # e.g. protobuf's DecodeError: still one line naming the source
        raise VizError(f"{path}: cannot read it as {kind}: {type(exc).__name__}: {exc}") from exc


def load_scene_views(source: str | os.PathLike[str], scenario_ids: Sequence[str] | None = None, *,
                     limit: int = 1, kind: str | None = None,
                     map_dir: str | os.PathLike[str] | None = None,
                     progress: Callable[[int, int], None] | None = None) -> list[SceneView]:
    """The scenarios `scenario_ids` of a source, in the order asked (each must exist), or without ids its
    first `limit` scenarios (fewer when it holds fewer; none at all is an error). `progress(done, total)` is
    called with the scenarios found so far and wanted after each one."""
    if scenario_ids:
        ids = list(dict.fromkeys(scenario_ids))
        found: dict[str, SceneView] = {}
        seen: list[str] = []
        for view in iter_scene_views(source, kind=kind, map_dir=map_dir, scenario_ids=ids):
            seen.append(view.scenario_id)
            if view.scenario_id in ids and view.scenario_id not in found:
                found[view.scenario_id] = view
                if progress is not None:
                    progress(len(found), len(ids))
                if len(found) == len(ids):
                    break
        missing = [s for s in ids if s not in found]
        if missing:
            if (kind or detect_source(source)) == "shards":  # the folder was searched for these ids only
                seen = _shard_scenario_ids(Path(source))
            have = f"it holds {len(seen)}: {_listed(seen)}" if seen else "it holds none"
            raise VizError(f"{source}: no scenario {_listed(missing)} ({have})")
        return [found[s] for s in ids]
    if limit < 1:
        raise VizError(f"limit must be >= 1, got {limit}")
    views = []
    for view in iter_scene_views(source, kind=kind, map_dir=map_dir):
        views.append(view)
        if progress is not None:
            progress(len(views), limit)
        if len(views) >= limit:
            break
    if not views:
        raise VizError(f"{source}: holds no scenarios")
    return views
