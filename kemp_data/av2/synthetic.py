"""Synthetic Argoverse 2 scenarios in the release's formats (scenario parquet + map JSON).

For tests and benchmarks. Sized like the real scenario in shared/data (spec §5): 58 tracks (focal, AV,
1 scored, 4 unscored, 51 fragments of 10-60 steps), ~2,500 rows over 110 steps; a map of ~70 lane
segments with boundaries and centerlines, 2 drivable areas and 6 pedestrian crossings (the real map
JSON is 100 kB). Written through the project's own writers (`writer.py`, `map_json.write_map_json`).
"""

from __future__ import annotations

import os
import uuid
from pathlib import Path

import numpy as np

from kemp_data.av2.map_json import lane_segment_dict, write_map_json
from kemp_data.av2.writer import TrackRows, scenario_table, write_scenario_parquet

_TYPES = ["vehicle"] * 32 + ["pedestrian"] * 12 + ["static"] * 8 + ["riderless_bicycle"] * 4 + ["background"] * 2
_MARKS = ["NONE", "NONE", "DASHED_WHITE", "SOLID_WHITE", "DASHED_YELLOW", "DOUBLE_SOLID_YELLOW"]


def synthetic_tracks(rng: np.random.Generator, *, num_tracks: int = 58, num_steps: int = 110,
                     sparse_fraction: float = 0.0) -> tuple[list[TrackRows], str]:
    """Tracks and the focal track id. Track 0 is the focal (category 3), then "AV", 1 scored, 4 unscored,
    then fragments; `sparse_fraction` of the fragments lose random interior steps (rows absent)."""
    tracks = []
    ids = [str(100_000 + int(x)) for x in rng.choice(900_000, size=num_tracks - 1, replace=False)]
    focal = ids[0]
    for k in range(num_tracks):
        if k == 1:
            tid, otype, cat = "AV", "vehicle", 1
        else:
            j = k if k == 0 else k - 1
            tid = ids[j]
            otype = "vehicle" if k == 0 else _TYPES[k % len(_TYPES)]
            cat = 3 if k == 0 else 2 if k == 2 else 1 if k < 7 else 0
        if cat in (1, 2, 3):
            steps = np.arange(num_steps)
        else:
            n = int(rng.integers(10, 61))
            lo = int(rng.integers(0, num_steps - n + 1))
            steps = np.arange(lo, lo + n)
            if rng.random() < sparse_fraction and n > 4:
                keep = rng.random(n) > 0.3
                keep[[0, -1]] = True
                steps = steps[keep]
        speed = rng.uniform(0, 12) if otype == "vehicle" else rng.uniform(0, 1.5)
        ang = rng.uniform(-np.pi, np.pi)
        p0 = rng.normal(0, 40, 2)
        t = steps * 0.1
        vel = speed * np.array([np.cos(ang), np.sin(ang)])
        pos = p0 + np.outer(t, vel) + rng.normal(0, 0.02, (len(steps), 2))
        tracks.append(TrackRows(tid, otype, cat, steps, pos, np.full(len(steps), ang),
                                np.repeat(vel[None], len(steps), axis=0)))
    return tracks, focal


def synthetic_map(path: str | os.PathLike[str], rng: np.random.Generator, *, num_lanes: int = 70,
                  with_centerline: bool = True) -> Path:
    """A map JSON of parallel lanes (3.8 m wide, 20-60 m long) around the origin, neighbours sharing their
    boundary, plus 2 drivable areas (150-vertex rings) and 6 crossings."""
    lanes = []
    for k in range(num_lanes):
        row, col = divmod(k, 10)
        length = float(rng.uniform(20, 60))
        x0 = -200.0 + col * 40.0
        y_left, y_right = -100.0 + row * 30.0 + 3.8 * (k % 2) + 3.8, -100.0 + row * 30.0 + 3.8 * (k % 2)
        nl, nr = int(rng.integers(2, 12)), int(rng.integers(2, 12))
        left = np.stack([np.linspace(x0, x0 + length, nl), np.full(nl, y_left), np.full(nl, 22.0)], 1)
        right = np.stack([np.linspace(x0, x0 + length, nr), np.full(nr, y_right), np.full(nr, 22.0)], 1)
        nc = max(2, int(length / 2))
        center = np.stack([np.linspace(x0, x0 + length, nc), np.full(nc, (y_left + y_right) / 2), np.zeros(nc)], 1)
        lanes.append(lane_segment_dict(
            200_000_000 + k, np.round(left, 2), np.round(right, 2),
            centerline=np.round(center, 2) if with_centerline else None,
            lane_type="BIKE" if k % 5 == 4 else "VEHICLE", is_intersection=bool(k % 3 == 0),
            left_mark=_MARKS[int(rng.integers(len(_MARKS)))], right_mark=_MARKS[int(rng.integers(len(_MARKS)))],
            left_neighbor_id=200_000_000 + k + 1 if k % 2 == 0 and k + 1 < num_lanes else None,
            right_neighbor_id=200_000_000 + k - 1 if k % 2 == 1 else None,
            predecessors=[200_000_000 + k - 10] if k >= 10 else [300_000_000 + k],  # some outside the map
            successors=[200_000_000 + k + 10] if k + 10 < num_lanes else [],
        ))
    areas = []
    for i in range(2):
        a = np.linspace(0, 2 * np.pi, 150, endpoint=False)
        ring = np.stack([150 * np.cos(a) + 100 * i, 120 * np.sin(a), np.full(150, 22.0)], 1)
        areas.append((11_000_000 + i, np.round(np.concatenate([ring, ring[:1]]), 2)))
    crossings = []
    for i in range(6):
        x = -100.0 + 40 * i
        crossings.append((13_000_000 + i, np.array([[x, -20, 22], [x, -5, 22]]), np.array([[x + 4, -20, 22],
                                                                                           [x + 4, -5, 22]])))
    return write_map_json(path, lanes, areas, crossings)


def write_synthetic_scenario(root: str | os.PathLike[str], rng: np.random.Generator, *,
                             scenario_id: str | None = None, num_tracks: int = 58, sparse_fraction: float = 0.2,
                             test_split: bool = False, with_centerline: bool = True) -> Path:
    """Write `<root>/<id>/scenario_<id>.parquet` and its map JSON; returns the scenario folder."""
    sid = scenario_id or str(uuid.UUID(int=int(rng.integers(0, 2**62)) << 64 | int(rng.integers(0, 2**62))))
    folder = Path(root) / sid
    folder.mkdir(parents=True, exist_ok=True)
    tracks, focal = synthetic_tracks(rng, num_tracks=num_tracks, sparse_fraction=sparse_fraction)
    if test_split:  # only the history is released
        tracks = [TrackRows(t.track_id, t.object_type, t.category, t.timesteps[t.timesteps < 50],
                            t.position[t.timesteps < 50], t.heading[t.timesteps < 50], t.velocity[t.timesteps < 50])
                  for t in tracks]
        tracks = [t for t in tracks if len(t.timesteps)]
    write_scenario_parquet(folder / f"scenario_{sid}.parquet",
                           scenario_table(sid, tracks, focal_track_id=focal, city="austin", map_id=74806))
    synthetic_map(folder / f"log_map_archive_{sid}.json", rng, with_centerline=with_centerline)
    return folder


def write_synthetic_split(root: str | os.PathLike[str], count: int, *, seed: int = 0, **kw: object) -> list[Path]:
    """Write `count` synthetic scenario folders under root."""
    rng = np.random.default_rng(seed)
    return [write_synthetic_scenario(root, rng, **kw) for _ in range(count)]  # type: ignore[arg-type]
