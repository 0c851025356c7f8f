"""`SceneView`: everything one picture shows of a scenario, in the world frame (metres, radians).

Built from a `kemp_data.scene.Scene` (raw WOMD / Argoverse files: every track and map feature) or from a
kemp shard folder (`from_shards`: the ground-truth table's tracks and the samples' map segments, taken back
from each sample's agent frame to the world frame with its origin).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from kemp_data.scene import POLYGON_KINDS, Scene

# Feature order of `SceneView.states`.
STATE_FEATURES = ("x", "y", "length", "width", "heading")


@dataclass(frozen=True, eq=False)
class SceneView:
    """One scenario to draw. A tracks, T steps, F map polylines; world frame.

    states: (A, T, 5) float64, STATE_FEATURES: box centre x, y (m), length, width (m), heading (rad, CCW from +x).
    valid: (A, T) bool. targets: (N,) int64 indices into the tracks (the prediction targets, highlighted).
    map_type: (F,) int8 PolylineType codes; map_points: F arrays (n_i, 2) float64; map_closed: (F,) bool,
    a polygon whose closing edge is implicit (a Scene's crosswalks and speed bumps).
    track_name: (A,) the dataset's own track id strings (Argoverse), or empty.
    """

    dataset: str
    scenario_id: str
    current_index: int
    track_id: np.ndarray
    object_type: np.ndarray
    states: np.ndarray
    valid: np.ndarray
    targets: np.ndarray
    sdc_index: int = -1
    map_type: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))
    map_points: tuple[np.ndarray, ...] = ()
    map_closed: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    track_name: tuple[str, ...] = ()
    source: str = ""

    def __post_init__(self) -> None:
        a = len(self.track_id)
        if self.states.shape[:1] != (a,) or self.states.shape[2:] != (5,) or self.valid.shape != self.states.shape[:2]:
            raise ValueError(f"scenario {self.scenario_id!r}: inconsistent track arrays {self.states.shape}, "
                             f"{self.valid.shape} for {a} tracks")
        if not 0 <= self.current_index < self.num_steps:
            raise ValueError(f"scenario {self.scenario_id!r}: current index {self.current_index} outside the "
                             f"{self.num_steps} steps")
        if len(self.map_type) != len(self.map_points) or len(self.map_closed) != len(self.map_points):
            raise ValueError(f"scenario {self.scenario_id!r}: inconsistent map arrays")

    @property
    def num_tracks(self) -> int:
        return len(self.track_id)

    @property
    def num_steps(self) -> int:
        return int(self.valid.shape[1])

    @property
    def num_future(self) -> int:
        """F, the steps after the current one."""
        return self.num_steps - self.current_index - 1

    def current_xy(self, index: int) -> np.ndarray:
        """(2,) world position of track `index` at the current step."""
        return self.states[index, self.current_index, :2]

    def history(self, index: int) -> np.ndarray:
        """(n, 2) the valid positions of track `index` up to and including the current step."""
        c = self.current_index
        return self.states[index, : c + 1, :2][self.valid[index, : c + 1]]

    def future(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(future indices (n,), positions (n, 2)) of the valid steps after the current one (index 0 = the
        first step after the current one)."""
        c = self.current_index
        ok = self.valid[index, c + 1 :]
        return np.flatnonzero(ok), self.states[index, c + 1 :, :2][ok]


def view_from_scene(scene: Scene, source: str = "") -> SceneView:
    """Every track and map feature of a Scene (world frame)."""
    tr, m = scene.tracks, scene.map
    states = np.concatenate([tr.position[:, :, :2], tr.size[:, :, :2].astype(np.float64),
                             tr.heading[:, :, None].astype(np.float64)], axis=-1)
    points = tuple(m.feature_points(i)[:, :2].astype(np.float64) for i in range(m.num_features))
    closed = np.array([int(k) in {int(x) for x in POLYGON_KINDS} for k in m.kind], bool)
    return SceneView(
        dataset=scene.dataset, scenario_id=scene.scenario_id, current_index=scene.current_index,
        track_id=tr.ids.copy(), object_type=tr.object_type.copy(), states=states, valid=tr.valid.copy(),
        targets=scene.tracks_to_predict.astype(np.int64), sdc_index=scene.sdc_index,
        map_type=m.polyline_type.copy(), map_points=points, map_closed=closed,
        track_name=tuple(scene.track_names), source=source,
    )


def agent_to_world(xy: np.ndarray, origin_x: float, origin_y: float, origin_heading: float) -> np.ndarray:
    """(..., 2) agent-frame points (origin at the target now, +x along its heading) → world frame, float64."""
    c, s = np.cos(origin_heading), np.sin(origin_heading)
    p = np.asarray(xy, np.float64)
    return np.stack([c * p[..., 0] - s * p[..., 1] + origin_x, s * p[..., 0] + c * p[..., 1] + origin_y], -1)


def map_from_samples(samples: dict[str, np.ndarray]) -> tuple[np.ndarray, tuple[np.ndarray, ...], np.ndarray]:
    """The map segments of a scenario's samples (shard columns map_xy, map_valid, map_type, map_feature_id,
    origin_*), in the world frame, each segment once (samples near each other share most of them).
    → (types (F,), points F × (n, 2), closed (F,) all False: a shard's polygon segments repeat their first point)."""
    types, pts, seen = [], [], set()
    for i in range(len(samples["map_type"])):
        world = agent_to_world(samples["map_xy"][i], float(samples["origin_x"][i]), float(samples["origin_y"][i]),
                               float(samples["origin_heading"][i]))  # (M, P, 2)
        for j in np.flatnonzero(samples["map_type"][i] > 0):
            p = world[j][samples["map_valid"][i, j]]
            if len(p) == 0:
                continue
            key = (int(samples["map_feature_id"][i, j]), len(p), *np.round(p[0], 1).tolist(),
                   *np.round(p[-1], 1).tolist())
            if key in seen:
                continue
            seen.add(key)
            types.append(int(samples["map_type"][i, j]))
            pts.append(p)
    return np.array(types, np.int8), tuple(pts), np.zeros(len(pts), bool)
