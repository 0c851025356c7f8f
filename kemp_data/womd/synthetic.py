"""Synthetic but realistic WOMD scenarios, written through kemp's own schema and TFRecord writer.

Used for the committed fixtures (fixtures/generate.py), the tests and the benchmarks. A scenario has a
road network (straight and curved lanes at ~0.5 m spacing with gaps, road lines, road edges, a
crosswalk, a speed bump, a driveway, stop signs), agents of every type driving or walking along it
(with missing steps, late appearances, parked cars), signals on some lanes, and tracks_to_predict.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from kemp_data.io.tfrecord import write_tfrecord
from kemp_data.womd.proto import message_class

NUM_STEPS = 91
CURRENT = 10
DT = 0.1


def _lane_paths(rng: np.random.Generator, num_points: int, extent: float) -> list[np.ndarray]:
    """Lane centre polylines (x, y) at ~0.5 m spacing, about num_points points in all, starting within
    +-extent metres of the origin."""
    paths = []
    total = 0
    while total < num_points:
        kind = rng.integers(0, 3)
        length = rng.uniform(20, 80)
        n = max(int(length / 0.5), 4)
        start = rng.uniform(-extent, extent, size=2)
        heading = rng.uniform(-np.pi, np.pi)
        s = np.arange(n) * 0.5
        if kind == 0:  # straight
            h = np.full(n, heading)
        elif kind == 1:  # constant-curvature turn
            h = heading + s * rng.choice([-1, 1]) * rng.uniform(0.005, 0.03)
        else:  # gentle S-curve
            h = heading + 0.3 * np.sin(s / rng.uniform(15, 40))
        steps = np.stack([np.cos(h), np.sin(h)], -1) * 0.5
        xy = start + np.cumsum(steps, axis=0)
        paths.append(xy)
        total += n
    return paths


def _point(mp: Any, x: float, y: float, z: float) -> None:
    mp.x, mp.y, mp.z = float(x), float(y), float(z)


def make_scenario(seed: int, *, num_tracks: int = 80, num_map_points: int = 20_000, scenario_id: str | None = None,
                  num_to_predict: int = 4) -> Any:
    """A Scenario message. Deterministic for a given seed and numpy version."""
    rng = np.random.default_rng(seed)
    sc = message_class("Scenario")()
    sc.scenario_id = scenario_id or f"synth{seed:011d}"
    sc.timestamps_seconds.extend((np.arange(NUM_STEPS) * DT).tolist())
    sc.current_time_index = CURRENT

    # A third of the points on lane centres, the rest on the road line and the road edge beside each lane, all at
    # the ~0.5 m spacing of real WOMD polylines (so they split into 20-point segments as real maps do).
    # A smaller map covers a smaller area (the full 20,000 points: +-150 m, about a WOMD scenario's).
    extent = 150.0 * min(1.0, np.sqrt(num_map_points / 20_000))
    lanes = _lane_paths(rng, int(num_map_points / 3), extent)
    fid = 100
    lane_ids = []
    for i, xy in enumerate(lanes):
        f = sc.map_features.add()
        f.id = fid
        lane_ids.append(fid)
        fid += 1
        lane = f.lane
        lane.type = int(rng.choice([1, 2, 2, 2, 3]))
        lane.speed_limit_mph = float(rng.choice([25, 35, 45, 65]))
        pts = xy
        if i % 7 == 3 and len(xy) > 40:  # a gap > 1 m inside the lane, to exercise polyline breaking
            cut = len(xy) // 2
            pts = np.concatenate([xy[:cut], xy[cut + 4 :]])
        z = rng.normal(0, 0.05)
        for x, y in pts:
            _point(lane.polyline.add(), x, y, z)
        if i > 0:
            lane.entry_lanes.append(lane_ids[i - 1])
        if i + 1 < len(lanes):
            lane.exit_lanes.append(fid)
        # road lines and edges offset to both sides of the lane
        d = np.gradient(xy, axis=0)
        normal = np.stack([-d[:, 1], d[:, 0]], -1) / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        for side, member in ((1.8, "road_line"), (-1.8, "road_edge")):
            g = sc.map_features.add()
            g.id = fid
            fid += 1
            line = getattr(g, member)
            line.type = int(rng.integers(0, 9 if member == "road_line" else 3))
            for x, y in xy + side * normal:
                _point(line.polyline.add(), x, y, z)
    for member, n in (("crosswalk", 2), ("speed_bump", 1), ("driveway", 1)):
        for _ in range(n):
            g = sc.map_features.add()
            g.id = fid
            fid += 1
            cx, cy = rng.uniform(-extent, extent, 2) * (2 / 3)
            w, h, a = rng.uniform(3, 12), rng.uniform(2, 5), rng.uniform(-np.pi, np.pi)
            corners = np.array([[-w, -h], [w, -h], [w, h], [-w, h]]) / 2
            rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            for x, y in corners @ rot.T + (cx, cy):
                _point(getattr(g, member).polygon.add(), x, y, 0.0)
    for k in range(3):
        g = sc.map_features.add()
        g.id = fid
        fid += 1
        lane_xy = lanes[k % len(lanes)]
        g.stop_sign.lane.append(lane_ids[k % len(lanes)])
        stop_x, stop_y = lane_xy[-1] + 1.0
        _point(g.stop_sign.position, stop_x, stop_y, 0.0)

    types = rng.choice([1, 1, 1, 1, 2, 2, 3, 4], size=num_tracks)
    for a in range(num_tracks):
        tr = sc.tracks.add()
        tr.id = int(1000 + a * 3 + rng.integers(0, 3))
        tr.object_type = int(types[a])
        path = lanes[rng.integers(0, len(lanes))]
        speed = {1: rng.uniform(0, 15), 2: rng.uniform(0.3, 1.8), 3: rng.uniform(2, 7), 4: rng.uniform(0, 3)}[
            int(types[a])]
        if rng.random() < 0.1:
            speed = 0.0  # parked
        s0 = rng.uniform(0, 0.5 * len(path) * 0.5)
        s = s0 + speed * np.arange(NUM_STEPS) * DT + np.cumsum(rng.normal(0, 0.02, NUM_STEPS))
        idx = np.clip((s / 0.5).astype(int), 0, len(path) - 2)
        frac = np.clip(s / 0.5 - idx, 0, 1)[:, None]
        xy = path[idx] * (1 - frac) + path[idx + 1] * frac + rng.normal(0, 0.05, (NUM_STEPS, 2))
        lateral = rng.normal(0, 1.0 if types[a] != 1 else 0.3)
        d = path[idx + 1] - path[idx]
        heading = np.arctan2(d[:, 1], d[:, 0])
        xy += lateral * np.stack([-np.sin(heading), np.cos(heading)], -1)
        vel = np.gradient(xy, DT, axis=0)
        size = {1: (4.6, 1.9, 1.6), 2: (0.6, 0.6, 1.7), 3: (1.8, 0.7, 1.6), 4: (1.0, 1.0, 1.0)}[int(types[a])]
        valid = np.ones(NUM_STEPS, bool)
        if a >= num_to_predict + 1:
            r = rng.random()
            if r < 0.15:
                valid[: rng.integers(1, 60)] = False  # appears late
            elif r < 0.3:
                valid[rng.integers(20, 90) :] = False  # leaves early
            valid &= rng.random(NUM_STEPS) > 0.03  # sporadic missing steps
        else:
            valid[CURRENT] = True
            if a == 1:
                valid[rng.integers(CURRENT + 1, NUM_STEPS, size=5)] = False  # gaps in a target's future
        for t in range(NUM_STEPS):
            st = tr.states.add()
            if not valid[t]:
                st.valid = False
                continue
            st.center_x, st.center_y, st.center_z = float(xy[t, 0]), float(xy[t, 1]), 0.8
            st.length, st.width, st.height = size
            st.heading = float(heading[t])
            st.velocity_x, st.velocity_y = float(vel[t, 0]), float(vel[t, 1])
            st.valid = True
    sc.sdc_track_index = 0
    for k in range(min(num_to_predict, num_tracks - 1)):
        r = sc.tracks_to_predict.add()
        r.track_index = k + 1
        r.difficulty = int(rng.integers(1, 3))
    if num_tracks > 3:
        sc.objects_of_interest.extend([sc.tracks[1].id, sc.tracks[2].id])

    signal_lanes = lane_ids[: min(6, len(lane_ids))]
    for t in range(NUM_STEPS):
        dyn = sc.dynamic_map_states.add()
        for j, lid in enumerate(signal_lanes):
            if (t + j) % 17 == 0:
                continue  # a lane missing from some steps
            ls = dyn.lane_states.add()
            ls.lane = lid
            ls.state = int([4, 5, 6, 1, 3, 0][(t // 30 + j) % 6])
            end = lanes[j][-1]
            _point(ls.stop_point, end[0], end[1], 0.0)
    return sc


def write_synthetic_file(path: Any, seeds: list[int], **kwargs: Any) -> int:
    """Write one TFRecord file with a synthetic scenario per seed. Returns the bytes written."""
    write_tfrecord(path, (make_scenario(s, **kwargs).SerializeToString() for s in seeds), overwrite=True)
    return Path(path).stat().st_size


def warm_up_payload(num_to_predict: int = 2) -> bytes:
    """One tiny serialized Scenario (12 tracks, ~400 map points): what the warm-ups run kemp's kernels on
    (kemp-preprocess's and kemp-score's compile-ahead helper, kemp-score's decode workers' fork server)."""
    return make_scenario(0, num_tracks=12, num_map_points=400, num_to_predict=num_to_predict).SerializeToString()
