"""Predictions to draw: a kemp-score predictions Parquet file (docs/scoring.md) matched to `SceneView`s.

Rows: ``scenario_id``, ``track_id`` (int: Track.id; string: the Argoverse track id), ``score``, ``x``, ``y``
(list, world frame, metres), optional ``mode``. A trajectory holds every future step (F points at 10 Hz) or,
for WOMD (F = 80), the 16 points at 2 Hz of future indices 4, 9, ..., 79.

Keyframes: the future indices s_j of the keyframes come from the file's schema metadata
``kemp_keyframe_steps`` (written by kemp-predict for keyframe models) or are given (`keyframes_for_count`);
their positions are the trajectory's at those steps (interpolated linearly when a step is not among the
points written, from the current position before the first one). For KEMP-I these are the keyframe
predictor's keyframes; for KEMP-S the whole-trajectory predictor's states at the keyframe steps.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, overload

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from kemp_data.io.fs import folder_files
from kemp_data.io.sniff import sniff
from kemp_viz import VizError
from kemp_viz.scene_view import SceneView

KEYFRAME_STEPS_KEY = b"kemp_keyframe_steps"  # the key kemp_model.predict writes
WOMD_FUTURE = 80
WOMD_2HZ = np.arange(4, WOMD_FUTURE, 5)  # future indices of the 16 points of a WOMD trajectory


@dataclass(frozen=True, eq=False)
class AgentPredictions:
    """K predicted trajectories of one target, world frame, in the file's mode order.

    track_index: index into the SceneView's tracks. xy: (K, P, 2) float64 metres. scores: (K,) float64.
    steps: (P,) int64 future index of each point (0 = the first step after the current one).
    """

    track_index: int
    xy: np.ndarray
    scores: np.ndarray
    steps: np.ndarray

    def keyframe_xy(self, keyframe_steps: Sequence[int], start_xy: np.ndarray) -> np.ndarray:
        """(K, k, 2) the trajectories' positions at the keyframe future indices; `start_xy` (2,) is the
        current position (future index -1), used before the first point."""
        steps = np.concatenate([[-1], self.steps]).astype(np.float64)
        ks = np.asarray(keyframe_steps, np.float64)
        out = np.empty((len(self.xy), len(ks), 2))
        for m, traj in enumerate(self.xy):
            pts = np.concatenate([start_xy[None], traj])
            out[m, :, 0] = np.interp(ks, steps, pts[:, 0])
            out[m, :, 1] = np.interp(ks, steps, pts[:, 1])
        return out


@dataclass(frozen=True, eq=False)
class ScenarioPredictions:
    """The predictions of one scenario. keyframe_steps: future indices of the keyframes, or None."""

    source: str
    scenario_id: str
    agents: tuple[AgentPredictions, ...]
    keyframe_steps: tuple[int, ...] | None = None


def keyframes_for_count(k: int, num_future: int) -> tuple[int, ...]:
    """k evenly spaced keyframes s_j = j·t - 1 (t = F / k) of a horizon of F steps; k = 0: none."""
    if k == 0:
        return ()
    if k < 0 or num_future % k:
        divisors = [d for d in range(1, num_future + 1) if num_future % d == 0]
        raise VizError(f"{k} keyframes do not divide the {num_future} future steps; choose 0 or one of "
                       f"{', '.join(map(str, divisors))}")
    t = num_future // k
    return tuple(range(t - 1, num_future, t))


def _files(path: Path) -> list[Path]:
    if path.is_dir():
        files = folder_files(path, ["*.parquet"])
        if not files:
            raise VizError(f"{path}: folder holds no *.parquet predictions")
    elif not path.is_file():
        raise VizError(f"{path}: no such predictions file")
    else:
        files = [path]
    for f in files:
        found = sniff(f)
        if found.kind != "parquet":
            raise VizError(f"{f}: {found.what}, not a Parquet predictions file (docs/scoring.md)")
    return files


def read_keyframe_steps(path: str | os.PathLike[str]) -> tuple[int, ...] | None:
    """The ``kemp_keyframe_steps`` schema metadata of a predictions file (its first file), or None."""
    schema = pq.read_schema(_files(Path(path))[0])
    raw = (schema.metadata or {}).get(KEYFRAME_STEPS_KEY)
    if raw is None:
        return None
    try:
        steps = json.loads(raw)
        return tuple(int(s) for s in steps)
    except (ValueError, TypeError) as exc:
        raise VizError(f"{path}: schema metadata {KEYFRAME_STEPS_KEY.decode()} is not a JSON list of integers "
                       f"({raw[:40]!r})") from exc


def _point_steps(path: Path, view: SceneView, length: int, track: object) -> np.ndarray:
    f = view.num_future
    if length == f:
        return np.arange(f)
    if view.dataset == "womd" and f == WOMD_FUTURE and length == len(WOMD_2HZ):
        return WOMD_2HZ
    want = f"{f}" + (f" or {len(WOMD_2HZ)}" if view.dataset == "womd" and f == WOMD_FUTURE else "")
    raise VizError(f"{path}: trajectory of {length} points for track {track} of scenario {view.scenario_id!r}, "
                   f"which has {f} future steps (expected {want} points); the predictions do not match it")


@overload
def read_scenario_predictions(path: str | os.PathLike[str], views: Sequence[SceneView], *,
                              keyframe_steps: Sequence[int] | None = None,
                              require: Literal[True] = True) -> list[ScenarioPredictions]: ...
@overload
def read_scenario_predictions(path: str | os.PathLike[str], views: Sequence[SceneView], *,
                              keyframe_steps: Sequence[int] | None = None,
                              require: bool) -> list[ScenarioPredictions | None]: ...
def read_scenario_predictions(path: str | os.PathLike[str], views: Sequence[SceneView], *,
                              keyframe_steps: Sequence[int] | None = None,
                              require: bool = True) -> list[ScenarioPredictions] | list[ScenarioPredictions | None]:
    """The predictions of each view's scenario from a predictions Parquet file (or folder of them).

    keyframe_steps: override the file's ``kemp_keyframe_steps`` metadata (an empty sequence: no keyframes).
    require: a scenario without predictions is an error (else None in its place). Every predicted track
    must be a track of the scenario, every trajectory of a length the scenario's horizon allows, and the
    coordinates and scores finite.
    """
    path = Path(path)
    files = _files(path)
    kf = tuple(int(s) for s in keyframe_steps) if keyframe_steps is not None else read_keyframe_steps(path)
    ids = [v.scenario_id for v in views]
    tables = []
    for f in files:
        try:
            names = pq.read_schema(f).names
            missing = [c for c in ("scenario_id", "track_id", "score", "x", "y") if c not in names]
            if missing:
                raise VizError(f"{f}: missing column(s) {', '.join(missing)}; not a predictions file "
                               f"(docs/scoring.md)")
            cols = ["scenario_id", "track_id", "score", "x", "y"] + (["mode"] if "mode" in names else [])
            t = pq.read_table(f, columns=cols)
        except VizError:
            raise
        except (OSError, ValueError, pa.ArrowException) as exc:
            raise VizError(f"{f}: cannot read it as Parquet predictions: {exc}") from exc
        sid = t.column("scenario_id")
        if pa.types.is_dictionary(sid.type):
            sid = sid.cast(pa.string())
        t = t.set_column(0, "scenario_id", sid).filter(pc.is_in(sid, value_set=pa.array(ids, pa.string())))
        tables.append(t)
    table = pa.concat_tables(tables, promote_options="permissive") if len(tables) > 1 else tables[0]
    by_scenario: dict[str, list[int]] = {}
    for i, s in enumerate(table.column("scenario_id").to_pylist()):
        by_scenario.setdefault(s, []).append(i)
    tid = table.column("track_id").to_pylist()
    score = np.asarray(table.column("score").to_numpy(zero_copy_only=False), np.float64)
    xs, ys = table.column("x").to_pylist(), table.column("y").to_pylist()
    mode = table.column("mode").to_pylist() if "mode" in table.column_names else list(range(table.num_rows))
    out: list[ScenarioPredictions | None] = []
    for view in views:
        rows = by_scenario.get(view.scenario_id)
        if not rows:
            if require:
                raise VizError(f"{path}: no predictions for scenario {view.scenario_id!r} (of {view.source})")
            out.append(None)
            continue
        index_of: dict[int | str, int] = (
            {n: i for i, n in enumerate(view.track_name)} if view.track_name and isinstance(tid[rows[0]], str)
            else {int(t): i for i, t in enumerate(view.track_id)})
        agents: dict[int | str, list[int]] = {}  # track id: row numbers
        for r in rows:
            agents.setdefault(tid[r], []).append(r)
        found = []
        for track, agent_rows in agents.items():
            key = track if isinstance(track, str) else int(track)
            if key not in index_of:
                raise VizError(f"{path}: scenario {view.scenario_id!r} has no track {track!r} "
                               f"(of {view.source}); the predictions do not match the scenario")
            agent_rows = sorted(agent_rows, key=lambda r: mode[r])
            lengths = {len(xs[r]) for r in agent_rows} | {len(ys[r]) for r in agent_rows}
            if len(lengths) != 1:
                raise VizError(f"{path}: trajectories of different lengths for track {track!r} of scenario "
                               f"{view.scenario_id!r}")
            xy = np.stack([np.stack([np.asarray(xs[r], np.float64), np.asarray(ys[r], np.float64)], -1)
                           for r in agent_rows])
            sc = score[agent_rows]
            if not (np.isfinite(xy).all() and np.isfinite(sc).all()):
                raise VizError(f"{path}: NaN or inf in the predictions of track {track!r} of scenario "
                               f"{view.scenario_id!r}")
            steps = _point_steps(path, view, xy.shape[1], track)
            found.append(AgentPredictions(index_of[key], xy, sc, steps))
        if kf and max(kf) >= view.num_future:
            raise VizError(f"{path}: keyframe step {max(kf)} is past the {view.num_future} future steps of "
                           f"scenario {view.scenario_id!r}")
        out.append(ScenarioPredictions(str(path), view.scenario_id, tuple(found), kf or None))
    return out
