"""The dataset-neutral in-memory scene: what every adapter (WOMD, Argoverse 1, Argoverse 2) produces.

All coordinates are in the dataset's world frame (metres); headings in radians, counter-clockwise from +x.
Every padded or per-step array travels with a validity mask. Containers validate shapes, dtypes and
invariants at construction, so a converter's output is checked before anything is vectorized or written.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import numpy as np

from kemp_data.jit import njit
from kemp_data.sorting import sorted_copy


class SceneError(ValueError):
    """A scene violates an invariant (shape, dtype, range or finiteness); the message names the scenario."""


class ObjectType(IntEnum):
    """Canonical agent type; integer codes equal WOMD's Track.ObjectType."""

    UNSET = 0
    VEHICLE = 1
    PEDESTRIAN = 2
    CYCLIST = 3
    OTHER = 4


class Difficulty(IntEnum):
    """WOMD RequiredPrediction.DifficultyLevel (other datasets use NONE)."""

    NONE = 0
    LEVEL_1 = 1
    LEVEL_2 = 2


class MapKind(IntEnum):
    """What a map feature is."""

    LANE = 1
    ROAD_LINE = 2
    ROAD_EDGE = 3
    STOP_SIGN = 4
    CROSSWALK = 5
    SPEED_BUMP = 6
    DRIVEWAY = 7
    DRIVABLE_AREA = 8


POLYGON_KINDS = frozenset({MapKind.CROSSWALK, MapKind.SPEED_BUMP, MapKind.DRIVEWAY, MapKind.DRIVABLE_AREA})


class PolylineType(IntEnum):
    """Per-feature map type stored in the shards. Stable on-disk codes.

    Codes follow the convention MTR made common for WOMD (lanes 1-3, road lines 6-13, road edges 15-16,
    stop sign 17, crosswalk 18, speed bump 19), with the values MTR leaves undefined given their own codes.
    """

    PAD = 0
    LANE_FREEWAY = 1
    LANE_SURFACE_STREET = 2
    LANE_BIKE = 3
    LANE_UNDEFINED = 4
    ROAD_LINE_UNKNOWN = 5
    ROAD_LINE_BROKEN_SINGLE_WHITE = 6
    ROAD_LINE_SOLID_SINGLE_WHITE = 7
    ROAD_LINE_SOLID_DOUBLE_WHITE = 8
    ROAD_LINE_BROKEN_SINGLE_YELLOW = 9
    ROAD_LINE_BROKEN_DOUBLE_YELLOW = 10
    ROAD_LINE_SOLID_SINGLE_YELLOW = 11
    ROAD_LINE_SOLID_DOUBLE_YELLOW = 12
    ROAD_LINE_PASSING_DOUBLE_YELLOW = 13
    ROAD_EDGE_UNKNOWN = 14
    ROAD_EDGE_BOUNDARY = 15
    ROAD_EDGE_MEDIAN = 16
    STOP_SIGN = 17
    CROSSWALK = 18
    SPEED_BUMP = 19
    DRIVEWAY = 20
    DRIVABLE_AREA = 21


class LaneFlag(IntFlag):
    """Per-lane attribute bits (`MapFeatures.lane_flags`); 0 where a dataset does not say.

    Argoverse 1 gives all four (`is_intersection`, `has_traffic_control`, `turn_direction`), Argoverse 2
    gives `is_intersection`; WOMD lanes carry none of them here.
    """

    NONE = 0
    INTERSECTION = 1
    TRAFFIC_CONTROL = 2
    TURN_LEFT = 4
    TURN_RIGHT = 8


class TrackCategory(IntEnum):
    """Scoring role of a track; codes equal Argoverse 2's TrackCategory (`Scene.track_category`).

    Argoverse 1 maps AGENT to FOCAL_TRACK and AV, OTHERS to UNSCORED_TRACK; WOMD leaves it empty.
    """

    TRACK_FRAGMENT = 0
    UNSCORED_TRACK = 1
    SCORED_TRACK = 2
    FOCAL_TRACK = 3


class SignalState(IntEnum):
    """Traffic-signal lane state; codes equal WOMD's TrafficSignalLaneState.State."""

    UNKNOWN = 0
    ARROW_STOP = 1
    ARROW_CAUTION = 2
    ARROW_GO = 3
    STOP = 4
    CAUTION = 5
    GO = 6
    FLASHING_STOP = 7
    FLASHING_CAUTION = 8


@njit
def _count_nonfinite(bits, exponent):
    """How many of the floats whose bit patterns are `bits` (1-D uint) are inf or NaN: those whose exponent
    bits are all set (integer operations only, which vectorize)."""
    n = 0
    for i in range(bits.shape[0]):
        n += (bits[i] & exponent) == exponent
    return n


_EXPONENT_BITS = {np.dtype(np.float64): (np.uint64, np.uint64(0x7FF0000000000000)),
                  np.dtype(np.float32): (np.uint32, np.uint32(0x7F800000))}


@njit
def _count_beyond(bits, abs_mask, limit):
    """How many of the floats whose bit patterns are `bits` (1-D uint) have a magnitude above the float whose
    bits are `limit` (NaN included): the sign bit masked off, IEEE floats order as their bit patterns."""
    n = 0
    for i in range(bits.shape[0]):
        n += (bits[i] & abs_mask) > limit
    return n


# The largest float32, as float64 bits: float64 values beyond it (finite or not) would be inf once stored in the
# shards' float32 columns.
FLOAT32_MAX = float(np.finfo(np.float32).max)
_F64_ABS = np.uint64(0x7FFFFFFFFFFFFFFF)
_F32_MAX_BITS = np.array([FLOAT32_MAX]).view(np.uint64)[0]


def _all_storable(a: np.ndarray) -> bool:
    """Every value of a float64 array finite and within float32's range (what a float32 column can hold)."""
    if a.size == 0:
        return True
    return int(_count_beyond(np.ascontiguousarray(a).reshape(-1).view(np.uint64), _F64_ABS, _F32_MAX_BITS)) == 0


def _unstorable(value: float) -> str:
    """'a non-finite' or 'an out-of-range (...)': what is wrong with a value that a float32 column cannot hold."""
    if not np.isfinite(value):
        return "a non-finite"
    return f"an out-of-range ({value:g}: beyond float32's ±{FLOAT32_MAX:.4g}, the shards' type)"


def _all_finite(a: np.ndarray) -> bool:
    """np.isfinite(a).all() for a float array, without the temporary mask (a scene has ~100,000 values)."""
    if a.size == 0:
        return True
    if a.dtype not in _EXPONENT_BITS:
        return bool(np.isfinite(a).all())
    uint, exponent = _EXPONENT_BITS[a.dtype]
    return int(_count_nonfinite(a.reshape(-1).view(uint), exponent)) == 0


@njit
def _within(a, lo, hi):
    """lo <= a <= hi everywhere (1-D integer array): one pass, no temporaries (a scene has ~20 such checks;
    the numpy expression costs ~10 us each, this ~0.3 us)."""
    for i in range(a.shape[0]):
        if a[i] < lo or a[i] > hi:
            return False
    return True


def _codes_within(a: np.ndarray, lo: int, hi: int) -> bool:
    """`_within` for int8 or int32 codes (the callers have checked the dtype), compiled once, for int32: int8 codes
    are widened first (a copy of a few hundred bytes, ~1 us) where a second specialization would cost a first
    run ~0.1 s of compiling."""
    if a.dtype.itemsize > 4:
        raise TypeError(f"codes of {a.dtype}: at most 32 bits")
    return bool(_within(a.astype(np.int32, copy=False), lo, hi))


@njit
def _non_decreasing(a):
    for i in range(1, a.shape[0]):
        if a[i] < a[i - 1]:
            return False
    return True


@njit
def _distinct(a):
    s = sorted_copy(a)
    for i in range(1, s.shape[0]):
        if s[i] == s[i - 1]:
            return False
    return True


# Code ranges of the enums, looked up once (iterating an enum costs microseconds, per check).
_MAP_KIND_MIN, _MAP_KIND_MAX = int(min(MapKind)), int(max(MapKind))
_POLYLINE_TYPE_MAX = int(max(PolylineType))
_TRACK_CATEGORY_MAX = int(max(TrackCategory))


def _check(cond: bool, where: str, msg: str) -> None:
    if not cond:
        raise SceneError(f"{where}: {msg}")


def _check_array(where: str, name: str, a: object, dtype: type, shape: tuple[int | None, ...]) -> None:
    ok = isinstance(a, np.ndarray) and a.dtype == dtype and a.ndim == len(shape)
    if ok and isinstance(a, np.ndarray):
        for got, want in zip(a.shape, shape, strict=True):  # (a plain loop: ~30 arrays per scene)
            if want is not None and got != want:
                ok = False
                break
    if not ok:
        got = f"{a.dtype} {a.shape}" if isinstance(a, np.ndarray) else type(a).__name__
        raise SceneError(f"{where}: {name} is {got}, expected {np.dtype(dtype)} with shape {shape}")


@dataclass(frozen=True, eq=False)
class Ragged:
    """A list of variable-length int64 arrays: item i is `values[offsets[i]:offsets[i + 1]]`."""

    offsets: np.ndarray  # (n + 1,) int64, offsets[0] == 0, non-decreasing
    values: np.ndarray  # (offsets[-1],) int64

    @staticmethod
    def empty(n: int) -> Ragged:
        return Ragged(np.zeros(n + 1, np.int64), np.zeros(0, np.int64))

    @staticmethod
    def from_lists(items: list[list[int]]) -> Ragged:
        offsets = np.zeros(len(items) + 1, np.int64)
        offsets[1:] = np.cumsum([len(x) for x in items])
        values = np.fromiter((v for x in items for v in x), np.int64, count=int(offsets[-1]))
        return Ragged(offsets, values)

    def __len__(self) -> int:
        return len(self.offsets) - 1

    def __getitem__(self, i: int) -> np.ndarray:
        return self.values[self.offsets[i] : self.offsets[i + 1]]

    def validate(self, where: str, n: int) -> None:
        _check_array(where, "ragged offsets", self.offsets, np.int64, (n + 1,))
        _check_array(where, "ragged values", self.values, np.int64, (None,))
        _check(self.offsets[0] == 0 and _non_decreasing(self.offsets), where, "ragged offsets not monotone")
        _check(int(self.offsets[-1]) == len(self.values), where, "ragged offsets do not match the values")


@dataclass(frozen=True, eq=False)
class Tracks:
    """A = number of tracks, T = number of steps. World frame."""

    ids: np.ndarray  # (A,) int64, unique
    object_type: np.ndarray  # (A,) int8, ObjectType
    position: np.ndarray  # (A, T, 3) float64, box centre x, y, z in m
    size: np.ndarray  # (A, T, 3) float32, length, width, height in m
    heading: np.ndarray  # (A, T) float32, rad
    velocity: np.ndarray  # (A, T, 2) float32, vx, vy in m/s
    valid: np.ndarray  # (A, T) bool

    @property
    def num_tracks(self) -> int:
        return len(self.ids)

    @property
    def num_steps(self) -> int:
        return self.valid.shape[1]

    def validate(self, where: str) -> None:
        a = len(self.ids)
        _check_array(where, "track ids", self.ids, np.int64, (a,))
        t = self.valid.shape[1] if self.valid.ndim == 2 else -1
        _check_array(where, "track valid", self.valid, np.bool_, (a, None))
        _check_array(where, "object_type", self.object_type, np.int8, (a,))
        _check_array(where, "position", self.position, np.float64, (a, t, 3))
        _check_array(where, "size", self.size, np.float32, (a, t, 3))
        _check_array(where, "heading", self.heading, np.float32, (a, t))
        _check_array(where, "velocity", self.velocity, np.float32, (a, t, 2))
        _check(_distinct(self.ids), where, "track ids are not unique")
        _check(_codes_within(self.object_type, 0, 4), where, "unknown object type code")
        for name, arr in (("position", self.position), ("size", self.size), ("heading", self.heading),
                          ("velocity", self.velocity)):
            # float64 positions must also fit the float32 columns of the samples (1e39 is finite, inf there)
            if _all_storable(arr) if arr.dtype == np.float64 else _all_finite(arr):  # the common case, no mask
                continue
            ok = np.abs(arr) <= FLOAT32_MAX  # False for NaN, inf and what float32 cannot hold
            bad = ~(ok.all(axis=-1) if arr.ndim == 3 else ok) & self.valid
            if bad.any():
                ti, si = np.argwhere(bad)[0]
                value = arr[ti, si][np.argmin(ok[ti, si])] if arr.ndim == 3 else arr[ti, si]
                raise SceneError(f"{where}: track id {self.ids[ti]} has {_unstorable(float(value))} {name} at "
                                 f"valid step {si}")


@dataclass(frozen=True, eq=False)
class MapFeatures:
    """F = number of features, P = total number of points. World frame.

    Feature i's points are `points[point_offsets[i]:point_offsets[i + 1]]`: a polyline for lanes, road
    lines and edges (in travel direction for lanes), a polygon (implicitly closed) for crosswalks, speed
    bumps, driveways and drivable areas, one point for a stop sign.
    """

    ids: np.ndarray  # (F,) int64
    kind: np.ndarray  # (F,) int8, MapKind
    polyline_type: np.ndarray  # (F,) int8, PolylineType
    point_offsets: np.ndarray  # (F + 1,) int64
    points: np.ndarray  # (P, 3) float64, x, y, z in m
    speed_limit_mph: np.ndarray  # (F,) float32, NaN where not given (non-lanes)
    entry_lanes: Ragged  # per feature: lane ids this lane can be entered from (empty for non-lanes)
    exit_lanes: Ragged  # per feature: lane ids this lane exits to
    controlled_lanes: Ragged  # per feature: for a stop sign, the lane ids it controls
    lane_flags: np.ndarray | None = None  # (F,) uint8, LaneFlag bits; None (the default) means all 0

    def __post_init__(self) -> None:
        if self.lane_flags is None:
            object.__setattr__(self, "lane_flags", np.zeros(len(self.ids), np.uint8))

    @staticmethod
    def empty() -> MapFeatures:
        z = np.zeros(0, np.int64)
        return MapFeatures(
            ids=z,
            kind=np.zeros(0, np.int8),
            polyline_type=np.zeros(0, np.int8),
            point_offsets=np.zeros(1, np.int64),
            points=np.zeros((0, 3)),
            speed_limit_mph=np.zeros(0, np.float32),
            entry_lanes=Ragged.empty(0),
            exit_lanes=Ragged.empty(0),
            controlled_lanes=Ragged.empty(0),
        )

    @property
    def num_features(self) -> int:
        return len(self.ids)

    def feature_points(self, i: int) -> np.ndarray:
        return self.points[self.point_offsets[i] : self.point_offsets[i + 1]]

    def validate(self, where: str) -> None:
        f = len(self.ids)
        _check_array(where, "map ids", self.ids, np.int64, (f,))
        _check_array(where, "map kind", self.kind, np.int8, (f,))
        _check_array(where, "map polyline_type", self.polyline_type, np.int8, (f,))
        _check_array(where, "map point_offsets", self.point_offsets, np.int64, (f + 1,))
        _check_array(where, "map points", self.points, np.float64, (None, 3))
        _check_array(where, "speed_limit_mph", self.speed_limit_mph, np.float32, (f,))
        _check(self.point_offsets[0] == 0 and int(self.point_offsets[-1]) == len(self.points), where,
               "map point offsets do not match the points")
        _check(_non_decreasing(self.point_offsets), where, "map point offsets not monotone")
        _check(_codes_within(self.kind, _MAP_KIND_MIN, _MAP_KIND_MAX), where, "unknown map kind code")
        _check(_codes_within(self.polyline_type, 0, _POLYLINE_TYPE_MAX), where, "unknown map polyline type code")
        if not _all_storable(self.points):  # finite, and within the range of the samples' float32 map columns
            j, k = np.argwhere(~(np.abs(self.points) <= FLOAT32_MAX))[0]
            i = int(np.searchsorted(self.point_offsets, j, "right") - 1)
            raise SceneError(f"{where}: map feature id {self.ids[i]} has {_unstorable(float(self.points[j, k]))} "
                             "point")
        for name in ("entry_lanes", "exit_lanes", "controlled_lanes"):
            getattr(self, name).validate(f"{where} ({name})", f)
        _check_array(where, "lane_flags", self.lane_flags, np.uint8, (f,))


@dataclass(frozen=True, eq=False)
class TrafficSignals:
    """Traffic-signal observations as a flat list: S = number of (step, lane) observations."""

    step: np.ndarray  # (S,) int32, time step index
    lane_id: np.ndarray  # (S,) int64, the controlled lane's map feature id
    state: np.ndarray  # (S,) int8, SignalState
    stop_point: np.ndarray  # (S, 3) float64, where objects must stop, world frame

    @staticmethod
    def empty() -> TrafficSignals:
        return TrafficSignals(np.zeros(0, np.int32), np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros((0, 3)))

    def validate(self, where: str, num_steps: int) -> None:
        s = len(self.step)
        _check_array(where, "signal step", self.step, np.int32, (s,))
        _check_array(where, "signal lane_id", self.lane_id, np.int64, (s,))
        _check_array(where, "signal state", self.state, np.int8, (s,))
        _check_array(where, "signal stop_point", self.stop_point, np.float64, (s, 3))
        _check(_codes_within(self.step, 0, num_steps - 1), where, "signal step out of range")
        _check(_codes_within(self.state, 0, 8), where, "unknown signal state code")
        if not _all_storable(self.stop_point):  # stop points go into the samples (float32)
            i, k = np.argwhere(~(np.abs(self.stop_point) <= FLOAT32_MAX))[0]
            raise SceneError(f"{where}: signal of lane id {self.lane_id[i]} at step {self.step[i]} has "
                             f"{_unstorable(float(self.stop_point[i, k]))} stop point")


def _frozen(a: np.ndarray) -> np.ndarray:
    """`a` as a read-only array that cannot be made writable again (its buffer is an immutable bytes object)."""
    return np.frombuffer(a.tobytes(), a.dtype).reshape(a.shape)


def _frozen_ragged() -> Ragged:
    return Ragged(_frozen(np.zeros(1, np.int64)), _frozen(np.zeros(0, np.int64)))


# The map and the signals of a tracks-only decode (kemp-score's ground truth: `decode_scenario(...,
# tracks_only=True)`), shared by every such scene and read-only; valid by construction
# (tests/data/womd/test_tf_example.py validates them), so `Scene.validate` skips them: no empty arrays built and
# checked per scene (docs/benchmarks.md: the ground-truth read's time per scenario). Not validated here: that would
# run kernels at import. Only tracks-only scenes get them: a read-only array given to a kernel is another type
# to numba, compiled once more, so the scenes the vectorizer sees keep writable arrays of their own.
_NO_MAP_EMPTY = MapFeatures.empty()
NO_MAP = MapFeatures(**{name: _frozen(getattr(_NO_MAP_EMPTY, name)) for name in (
    "ids", "kind", "polyline_type", "point_offsets", "points", "speed_limit_mph", "lane_flags")},
    entry_lanes=_frozen_ragged(), exit_lanes=_frozen_ragged(), controlled_lanes=_frozen_ragged())
NO_SIGNALS = TrafficSignals(*(_frozen(a) for a in (TrafficSignals.empty().step, TrafficSignals.empty().lane_id,
                                                   TrafficSignals.empty().state, TrafficSignals.empty().stop_point)))


@dataclass(frozen=True, eq=False)
class Scene:
    """One scenario. `validate()` runs at construction."""

    dataset: str  # "womd", "av1", "av2"
    scenario_id: str
    timestamps_s: np.ndarray  # (T,) float64
    current_index: int  # index of "now"; history is steps <= current_index
    tracks: Tracks
    tracks_to_predict: np.ndarray  # (N,) int32, indices into tracks
    predict_difficulty: np.ndarray  # (N,) int8, Difficulty
    sdc_index: int  # index of the autonomous vehicle's track, -1 if none
    objects_of_interest: np.ndarray  # (M,) int64, track ids (not indices)
    map: MapFeatures = field(default_factory=MapFeatures.empty)
    signals: TrafficSignals = field(default_factory=TrafficSignals.empty)
    city: str = ""
    # Optional per-track labels from the source dataset, aligned with `tracks` (A entries) or empty:
    track_names: tuple[str, ...] = ()  # the dataset's own track ids where they are not int64 (Argoverse)
    track_source_types: tuple[str, ...] = ()  # the dataset's own object-type label (AV1 "AGENT", AV2 "bus")
    track_category: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int8))  # (A,) or (0,), TrackCategory

    def __post_init__(self) -> None:
        self.validate()

    @property
    def where(self) -> str:
        return f"scenario {self.scenario_id!r}"

    def validate(self) -> None:
        w = self.where
        _check(isinstance(self.scenario_id, str) and self.scenario_id != "", w, "scenario_id is empty")
        self.tracks.validate(w)
        t = self.tracks.num_steps
        _check_array(w, "timestamps_s", self.timestamps_s, np.float64, (t,))
        _check(0 <= self.current_index < t, w, f"current index {self.current_index} outside 0..{t - 1}")
        n = len(self.tracks_to_predict)
        _check_array(w, "tracks_to_predict", self.tracks_to_predict, np.int32, (n,))
        _check_array(w, "predict_difficulty", self.predict_difficulty, np.int8, (n,))
        a = self.tracks.num_tracks
        _check(_codes_within(self.tracks_to_predict, 0, a - 1), w,
               f"tracks_to_predict index outside 0..{a - 1}")
        _check(_distinct(self.tracks_to_predict.astype(np.int64)), w, "tracks_to_predict lists a track twice")
        _check(-1 <= self.sdc_index < a, w, f"sdc index {self.sdc_index} outside -1..{a - 1}")
        _check_array(w, "objects_of_interest", self.objects_of_interest, np.int64, (None,))
        if self.map is not NO_MAP:
            self.map.validate(w)
        if self.signals is not NO_SIGNALS:
            self.signals.validate(w, t)
        for name in ("track_names", "track_source_types"):
            labels = getattr(self, name)
            _check(isinstance(labels, tuple) and all(isinstance(x, str) for x in labels), w,
                   f"{name} must be a tuple of str")
            _check(len(labels) in (0, a), w, f"{name} has {len(labels)} entries for {a} tracks")
        _check_array(w, "track_category", self.track_category, np.int8, (None,))
        _check(len(self.track_category) in (0, a), w,
               f"track_category has {len(self.track_category)} entries for {a} tracks")
        _check(_codes_within(self.track_category, 0, _TRACK_CATEGORY_MAX), w,
               "unknown track category code")
        if self.track_names:
            _check(len(set(self.track_names)) == a, w, "track_names are not unique")
