"""Typed public API of the Argoverse 1 / Argoverse 2 forecasting metrics over pooled arrays (spec §2, §4).

Input form
----------
One row per scored agent: ``Forecasts`` holds its M predicted trajectories (padded to the most modes of any
agent, ``num_modes`` saying how many are real) and optionally their probabilities; ``GroundTruthFutures``
holds the agent's future in the same row. Everything is in the world (city) frame, metres. The metrics
never read files (`kemp_metrics.io.argoverse` does).

Multi-world (AV2 2023+): ``WorldForecasts`` pools the scored actors of every scenario; scenario ``s`` owns
actor rows ``scenario_offsets[s]:scenario_offsets[s + 1]``, and world ``w`` of a scenario is slot ``w`` of
each of its actors, with one probability per (scenario, world).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import partial

import numpy as np

from kemp_data.jit import run_split
from kemp_metrics.argoverse import _kernels as K
from kemp_metrics.argoverse.config import ForecastingConfig
from kemp_metrics.argoverse.reference import point_in_polygon
from kemp_metrics.errors import GroundTruthError, MetricsError, PredictionError

__all__ = [
    "DrivablePolygons",
    "DrivableRaster",
    "DrivableRasters",
    "Forecasts",
    "ForecastingMetrics",
    "GroundTruthFutures",
    "KMetrics",
    "MultiWorldKMetrics",
    "MultiWorldMetrics",
    "PerAgentValues",
    "PerScenarioWorldValues",
    "WorldForecasts",
    "compute_forecasting_metrics",
    "compute_multi_world_metrics",
    "trajectory_errors",
]


def _float_array(name: str, value, error: type[MetricsError], ndim: int) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiub":
        raise error(f"{name} must be a float array, got {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float64)
    if arr.ndim != ndim:
        raise error(f"{name} must have {ndim} dimensions, got shape {arr.shape}")
    return arr


def _int_array(name: str, value, error: type[MetricsError], shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "iu":
        raise error(f"{name} must be an integer array, got {arr.dtype}")
    if arr.shape != shape:
        raise error(f"{name} must have shape {shape}, got {arr.shape}")
    return np.ascontiguousarray(arr, dtype=np.int64)


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask.reshape(mask.shape[0], -1).any(axis=1))[0])


def _check_probabilities(probs: np.ndarray, num_modes: np.ndarray, what: str) -> None:
    """Finite, >= 0 and a positive largest value per row (the top-K sum is then > 0 for every K)."""
    used = np.arange(probs.shape[1])[None, :] < num_modes[:, None]
    bad = ~np.isfinite(probs) & used
    if bad.any():
        raise PredictionError(f"probabilities of {what} {_first(bad)} are NaN or inf")
    bad = (probs < 0) & used
    if bad.any():
        r = _first(bad)
        raise PredictionError(f"probabilities of {what} {r} are negative ({float(probs[r][bad[r]][0])!r}); "
                              f"they must be >= 0")
    top = np.where(used, probs, 0.0).max(axis=1)
    if (top <= 0).any():
        r = int(np.flatnonzero(top <= 0)[0])
        raise PredictionError(f"probabilities of {what} {r} are all 0: the top-K probabilities cannot be "
                              f"renormalised (the official code divides by their sum)")


# ------------------------------------------------------------------------------------------------
# Inputs
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Forecasts:
    """The predicted trajectories of U scored agents, world frame.

    trajectories: (U, M, T, 2) float, x, y in metres at the T future steps (AV1 30, AV2 60); slots past an
        agent's num_modes are padding (any finite value).
    probabilities: (U, M) float >= 0, one per mode, or None (then the first K modes in list order are
        used and the p- and brier- metrics are undefined). Need not sum to 1: the kept top-K are
        renormalised (spec §2.2).
    num_modes: (U,) int in 1..M, the agent's modes in list order (default: all M).
    """

    trajectories: np.ndarray
    probabilities: np.ndarray | None = None
    num_modes: np.ndarray | None = None

    def __post_init__(self) -> None:
        err = PredictionError
        traj = _float_array("trajectories", self.trajectories, err, 4)
        u, m = traj.shape[:2]
        if traj.shape[3] != 2 or u == 0 or m == 0 or traj.shape[2] == 0:
            raise err(f"trajectories must have shape (U, M, T, 2) with U, M, T >= 1, got {traj.shape}")
        num_modes = (np.full(u, m, np.int64) if self.num_modes is None
                     else _int_array("num_modes", self.num_modes, err, (u,)))
        if num_modes.min() < 1 or num_modes.max() > m:
            r = int(np.flatnonzero((num_modes < 1) | (num_modes > m))[0])
            raise err(f"num_modes of agent {r} is {num_modes[r]}, must be in 1..{m}")
        used = np.arange(m)[None, :] < num_modes[:, None]
        bad = ~np.isfinite(traj).all(axis=(2, 3)) & used
        if bad.any():
            raise err(f"trajectories of agent {_first(bad)} contain NaN or inf")
        probs = None
        if self.probabilities is not None:
            probs = _float_array("probabilities", self.probabilities, err, 2)
            if probs.shape != (u, m):
                raise err(f"probabilities must have shape {(u, m)}, got {probs.shape}")
            _check_probabilities(probs, num_modes, "agent")
        object.__setattr__(self, "trajectories", traj)
        object.__setattr__(self, "probabilities", probs)
        object.__setattr__(self, "num_modes", num_modes)

    @property
    def num_agents(self) -> int:
        return int(self.trajectories.shape[0])

    @property
    def num_steps(self) -> int:
        return int(self.trajectories.shape[2])


@dataclass(frozen=True, eq=False)
class GroundTruthFutures:
    """The true futures of the same U agents (or A actors), world frame.

    trajectories: (U, T, 2) float, finite where valid (fill the rest with anything finite, e.g. 0).
    valid: (U, T) bool or None (all valid, the official setting). With gaps, ADE averages the valid steps and
        FDE uses the last valid step below the horizon; an agent needs one valid step there.
    """

    trajectories: np.ndarray
    valid: np.ndarray | None = None

    def __post_init__(self) -> None:
        err = GroundTruthError
        gt = _float_array("ground-truth trajectories", self.trajectories, err, 3)
        if gt.shape[2] != 2 or gt.shape[0] == 0:
            raise err(f"ground-truth trajectories must have shape (U, T, 2) with U >= 1, got {gt.shape}")
        if self.valid is None:
            valid = np.ones(gt.shape[:2], np.bool_)
        else:
            valid = np.ascontiguousarray(np.asarray(self.valid))
            if valid.dtype != np.bool_ or valid.shape != gt.shape[:2]:
                raise err(f"valid must be bool with shape {gt.shape[:2]}, got {valid.dtype} {valid.shape}")
        bad = ~np.isfinite(gt).all(axis=2) & valid
        if bad.any():
            raise err(f"ground truth of agent {_first(bad)} is NaN or inf at a valid step")
        object.__setattr__(self, "trajectories", gt)
        object.__setattr__(self, "valid", valid)

    def check_horizon(self, horizon: int) -> None:
        if self.valid is None:  # __post_init__ sets it on every built GroundTruthFutures
            raise GroundTruthError("ground-truth valid is None: the GroundTruthFutures was not built by its "
                                   "constructor")
        empty = ~self.valid[:, :horizon].any(axis=1)
        if empty.any():
            raise GroundTruthError(f"agent {int(np.flatnonzero(empty)[0])} has no valid ground-truth step in the "
                                   f"first {horizon} future steps")


def _check_pair(forecasts_steps: int, gt: GroundTruthFutures, rows: int, horizon: int) -> None:
    if gt.trajectories.shape[0] != rows:
        raise MetricsError(f"ground truth has {gt.trajectories.shape[0]} agents, forecasts {rows}")
    if forecasts_steps < horizon or gt.trajectories.shape[1] < horizon:
        raise MetricsError(f"horizon {horizon} exceeds the forecasts' {forecasts_steps} steps or the ground "
                           f"truth's {gt.trajectories.shape[1]}")
    gt.check_horizon(horizon)


# ------------------------------------------------------------------------------------------------
# Drivable areas (DAC, spec §2.3)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class DrivableRaster:
    """One city's drivable-area raster as released with the AV1 maps (spec §1.5).

    mask: (H, W) array, drivable where == 1.0, indexed [row = image y, col = image x] at 1 m per pixel.
    image_T_city: (3, 3) SE(2) matrix taking city x, y to image col, row (the release's
        ``*_npyimage_to_city_se2_*.npy``, which despite its name maps city to image).
    """

    mask: np.ndarray
    image_T_city: np.ndarray
    drivable: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask)
        if mask.ndim != 2 or mask.dtype.kind not in "fiub":
            raise MetricsError(f"drivable-area mask must be a 2-D numeric array, got {mask.dtype} {mask.shape}")
        se2 = np.asarray(self.image_T_city, dtype=np.float64)
        if se2.shape != (3, 3) or not np.isfinite(se2).all():
            raise MetricsError(f"image_T_city must be a finite (3, 3) matrix, got shape {se2.shape}")
        object.__setattr__(self, "image_T_city", se2)
        object.__setattr__(self, "drivable", np.ascontiguousarray(mask == 1.0))

    def is_drivable(self, points: np.ndarray) -> np.ndarray:
        """(N, 2) city x, y → (N,) bool, exactly as argoverse-api's get_raster_layer_points_boolean."""
        city = np.round(np.asarray(points, dtype=np.float64)[:, :2]).astype(np.int64)
        img = (city @ self.image_T_city[:2, :2].T + self.image_T_city[:2, 2]).astype(np.int64)
        h, w = self.drivable.shape
        ok = (img[:, 1] > 0) & (img[:, 1] < h) & (img[:, 0] > 0) & (img[:, 0] < w)
        out = np.zeros(len(img), np.bool_)
        out[ok] = self.drivable[img[ok, 1], img[ok, 0]]
        return out


@dataclass(frozen=True, eq=False)
class DrivableRasters:
    """Each agent's city raster: rasters (one per city) and unit_raster (U,) indices into them."""

    rasters: tuple[DrivableRaster, ...]
    unit_raster: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "rasters", tuple(self.rasters))
        r = np.asarray(self.unit_raster)
        if r.ndim != 1 or r.dtype.kind not in "iu":
            raise MetricsError("unit_raster must be a 1-D integer array")
        if r.size and (r.min() < 0 or r.max() >= len(self.rasters)):
            raise MetricsError(f"unit_raster must index the {len(self.rasters)} rasters")
        object.__setattr__(self, "unit_raster", np.ascontiguousarray(r, dtype=np.int64))

    def compliance(self, forecasts: Forecasts, k: int) -> np.ndarray:
        """(U,) the fraction of the first min(k, m) modes (list order) whose points are all drivable."""
        _check_units(self.unit_raster, forecasts)
        out = np.empty(forecasts.num_agents)
        for i, raster in enumerate(self.rasters):
            units = np.flatnonzero(self.unit_raster == i)
            if not units.size:
                continue
            part = np.empty(units.size)
            se2 = raster.image_T_city
            rot, trans = np.ascontiguousarray(se2[:2, :2]), np.ascontiguousarray(se2[:2, 2])
            run_split(partial(K.raster_compliance, forecasts.trajectories, units, forecasts.num_modes, k,
                              raster.drivable, rot, trans, part), units.size)
            out[units] = part
        return out


@dataclass(frozen=True, eq=False)
class DrivablePolygons:
    """Drivable-area polygons (e.g. the DRIVABLE_AREA features of each scenario's map), pooled.

    points: (V, 2) float, world frame. ring_offsets: (R + 1,) polygon r is points[ring_offsets[r]:[r + 1]],
        implicitly closed. set_offsets: (S + 1,) polygon set s is rings set_offsets[s]:set_offsets[s + 1].
    unit_set: (U,) the polygon set each agent is checked against. A point is drivable iff it is inside
        (even-odd rule) some polygon of the set.
    """

    points: np.ndarray
    ring_offsets: np.ndarray
    set_offsets: np.ndarray
    unit_set: np.ndarray
    ring_box: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        pts = _float_array("polygon points", self.points, MetricsError, 2)
        if pts.shape[1] != 2:
            pts = np.ascontiguousarray(pts[:, :2])
        rings = np.ascontiguousarray(np.asarray(self.ring_offsets, dtype=np.int64))
        sets = np.ascontiguousarray(np.asarray(self.set_offsets, dtype=np.int64))
        if rings.ndim != 1 or rings[0] != 0 or rings[-1] != len(pts) or (np.diff(rings) < 3).any():
            raise MetricsError("ring_offsets must go from 0 to the number of points, >= 3 points per polygon")
        if sets.ndim != 1 or sets[0] != 0 or sets[-1] != len(rings) - 1 or (np.diff(sets) < 0).any():
            raise MetricsError("set_offsets must go from 0 to the number of polygons, non-decreasing")
        unit_set = np.ascontiguousarray(np.asarray(self.unit_set, dtype=np.int64))
        if unit_set.ndim != 1 or (unit_set.size and (unit_set.min() < 0 or unit_set.max() >= len(sets) - 1)):
            raise MetricsError(f"unit_set must index the {len(sets) - 1} polygon sets")
        if not np.isfinite(pts).all():
            raise MetricsError("polygon points contain NaN or inf")
        starts = rings[:-1]
        if len(starts):
            box = np.stack([np.minimum.reduceat(pts[:, 0], starts), np.minimum.reduceat(pts[:, 1], starts),
                            np.maximum.reduceat(pts[:, 0], starts), np.maximum.reduceat(pts[:, 1], starts)], axis=1)
        else:
            box = np.zeros((0, 4))
        for name, value in (("points", pts), ("ring_offsets", rings), ("set_offsets", sets), ("unit_set", unit_set),
                            ("ring_box", box)):
            object.__setattr__(self, name, value)

    def is_drivable(self, points: np.ndarray, set_index: int) -> np.ndarray:
        """(N, 2) → (N,) bool for one polygon set (numpy, for checks and plots)."""
        pts = np.asarray(points, dtype=np.float64)
        out = np.zeros(len(pts), np.bool_)
        for r in range(self.set_offsets[set_index], self.set_offsets[set_index + 1]):
            ring = self.points[self.ring_offsets[r] : self.ring_offsets[r + 1]]
            out |= np.array([point_in_polygon(ring, x, y) for x, y in pts], np.bool_)
        return out

    def compliance(self, forecasts: Forecasts, k: int) -> np.ndarray:
        _check_units(self.unit_set, forecasts)
        out = np.empty(forecasts.num_agents)
        run_split(partial(K.polygon_compliance, forecasts.trajectories, np.arange(forecasts.num_agents),
                          forecasts.num_modes, k, self.unit_set, self.set_offsets, self.ring_offsets, self.ring_box,
                          self.points, out), forecasts.num_agents)
        return out


def _check_units(index: np.ndarray, forecasts: Forecasts) -> None:
    if index.shape != (forecasts.num_agents,):
        raise MetricsError(f"the drivable areas are given for {index.shape[0]} agents, forecasts have "
                           f"{forecasts.num_agents}")


DrivableAreas = DrivableRasters | DrivablePolygons


# ------------------------------------------------------------------------------------------------
# Single-agent metrics (AV1 leaderboard; AV2 single-agent leaderboard)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PerAgentValues:
    """Per-agent values of one K, (U,) each; the p-/brier- arrays are NaN without probabilities, dac without
    drivable areas.

    best_mode: the mode slot (list order) of the min-FDE trajectory among the top-min(K, m).
    probability: its probability renormalised over those modes (p*).
    """

    k: int
    best_mode: np.ndarray
    min_ade: np.ndarray
    min_fde: np.ndarray
    miss: np.ndarray
    probability: np.ndarray
    p_min_ade: np.ndarray
    p_min_fde: np.ndarray
    p_miss: np.ndarray
    brier_min_ade: np.ndarray
    brier_min_fde: np.ndarray
    dac: np.ndarray


@dataclass(frozen=True)
class KMetrics:
    """The means over agents for one K (None where not computed)."""

    k: int
    min_ade: float
    min_fde: float
    miss_rate: float
    num_objects: int
    brier_min_fde: float | None = None
    brier_min_ade: float | None = None
    p_min_ade: float | None = None
    p_min_fde: float | None = None
    p_miss_rate: float | None = None
    dac: float | None = None

    def to_dict(self) -> dict:
        out: dict = {"k": self.k, "min_ade": self.min_ade, "min_fde": self.min_fde, "miss_rate": self.miss_rate}
        for name in ("brier_min_fde", "brier_min_ade", "p_min_ade", "p_min_fde", "p_miss_rate", "dac"):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        out["num_objects"] = self.num_objects
        return out


@dataclass(frozen=True, eq=False)
class ForecastingMetrics:
    """The result: one `KMetrics` per configured K (config order) and the per-agent values behind them."""

    config: ForecastingConfig
    breakdowns: tuple[KMetrics, ...]
    per_agent: tuple[PerAgentValues, ...]

    @property
    def dataset(self) -> str:
        return self.config.dataset

    def for_k(self, k: int) -> KMetrics:
        for b in self.breakdowns:
            if b.k == k:
                return b
        raise KeyError(f"no breakdown for K = {k} (configured: {self.config.ks})")

    def to_dict(self) -> dict:
        """{"dataset": "av1", "metrics": [{"k": 6, "min_ade": ..., ..., "num_objects": ...}, {"k": 1, ...}]}."""
        return {"dataset": self.dataset, "metrics": [b.to_dict() for b in self.breakdowns]}


def trajectory_errors(forecasts: Forecasts, ground_truth: GroundTruthFutures,
                      horizon: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(U, M) ADE and FDE of every mode (NaN in padding slots): av2's compute_ade / compute_fde per agent."""
    horizon = forecasts.num_steps if horizon is None else int(horizon)
    _check_pair(forecasts.num_steps, ground_truth, forecasts.num_agents, horizon)
    ade = np.empty(forecasts.trajectories.shape[:2])
    fde = np.empty_like(ade)
    run_split(partial(K.trajectory_errors, forecasts.trajectories, ground_truth.trajectories, ground_truth.valid,
                      forecasts.num_modes, horizon, ade, fde), forecasts.num_agents)
    return ade, fde


def _mean(values: np.ndarray) -> float:
    return float(np.mean(values))


def compute_forecasting_metrics(
    forecasts: Forecasts,
    ground_truth: GroundTruthFutures,
    config: ForecastingConfig | None = None,
    *,
    drivable: DrivableAreas | None = None,
) -> ForecastingMetrics:
    """minADE, minFDE, MR, p-minADE, p-minFDE, p-MR, brier-minADE, brier-minFDE (and DAC) for each K.

    Per agent and K, as argoverse-api's get_displacement_errors_and_miss_rate (spec §2.2): n = min(K, m)
    candidates, the n most probable (stable on ties, renormalised to sum 1) or the first n without
    probabilities; best = argmin FDE (first wins); minADE is the ADE of that trajectory; a miss is
    FDE > miss_threshold_m; with p* its renormalised probability, p-minADE = ADE + min(-ln p*, -ln 0.05),
    p-MR = 1 if missed else 1 - p*, brier-minADE = ADE + (1 - p*)² (FDE likewise). DAC takes the first n in
    list order, ignoring probabilities (spec §2.3). Each metric is the mean over agents.
    """
    config = config or ForecastingConfig()
    horizon = int(config.horizon)
    _check_pair(forecasts.num_steps, ground_truth, forecasts.num_agents, horizon)
    u, m = forecasts.trajectories.shape[:2]
    has_probs = forecasts.probabilities is not None
    probs = forecasts.probabilities if has_probs else np.zeros((u, m))
    clip = -np.log(config.low_prob_threshold)
    breakdowns, per_agent = [], []
    for k in config.ks:
        best = np.empty(u, np.int64)
        ade, fde, p = np.empty(u), np.empty(u), np.empty(u)
        run_split(partial(K.single_agent, forecasts.trajectories, ground_truth.trajectories, ground_truth.valid,
                          probs, has_probs, forecasts.num_modes, k, horizon, best, ade, fde, p), u)
        miss = fde > config.miss_threshold_m
        with np.errstate(divide="ignore"):
            penalty = np.minimum(-np.log(p), clip)  # p* = 0 gives -ln 0 = inf, clipped
        p_miss = np.where(miss, 1.0, 1.0 - p)
        brier = (1.0 - p) ** 2
        dac = drivable.compliance(forecasts, k) if drivable is not None else np.full(u, np.nan)
        values = PerAgentValues(k=k, best_mode=best, min_ade=ade, min_fde=fde, miss=miss, probability=p,
                                p_min_ade=ade + penalty, p_min_fde=fde + penalty, p_miss=p_miss,
                                brier_min_ade=ade + brier, brier_min_fde=fde + brier, dac=dac)
        per_agent.append(values)
        prob = has_probs
        breakdowns.append(KMetrics(
            k=k, min_ade=_mean(ade), min_fde=_mean(fde), miss_rate=_mean(miss), num_objects=u,
            brier_min_fde=_mean(values.brier_min_fde) if prob else None,
            brier_min_ade=_mean(values.brier_min_ade) if prob else None,
            p_min_ade=_mean(values.p_min_ade) if prob and config.p_metrics else None,
            p_min_fde=_mean(values.p_min_fde) if prob and config.p_metrics else None,
            p_miss_rate=_mean(p_miss) if prob and config.p_metrics else None,
            dac=_mean(dac) if drivable is not None else None,
        ))
    return ForecastingMetrics(config=config, breakdowns=tuple(breakdowns), per_agent=tuple(per_agent))


# ------------------------------------------------------------------------------------------------
# Multi-world metrics (AV2 multi-agent leaderboard, spec §4.1, §4.3)
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class WorldForecasts:
    """Joint predictions of the scored actors of S scenarios, world frame.

    trajectories: (A, W, T, 2) float: actor a's trajectory in world slot w.
    scenario_offsets: (S + 1,) int: scenario s owns actors offsets[s]:offsets[s + 1] (at least one each).
    probabilities: (S, W) float >= 0, one per (scenario, world), or None (first K worlds, no brier).
    num_worlds: (S,) int in 1..W (default: all W).
    """

    trajectories: np.ndarray
    scenario_offsets: np.ndarray
    probabilities: np.ndarray | None = None
    num_worlds: np.ndarray | None = None

    def __post_init__(self) -> None:
        err = PredictionError
        traj = _float_array("trajectories", self.trajectories, err, 4)
        a, w = traj.shape[:2]
        if traj.shape[3] != 2 or a == 0 or w == 0 or traj.shape[2] == 0:
            raise err(f"trajectories must have shape (A, W, T, 2) with A, W, T >= 1, got {traj.shape}")
        offsets = np.asarray(self.scenario_offsets)
        if offsets.ndim != 1 or offsets.dtype.kind not in "iu" or offsets.size < 2:
            raise err("scenario_offsets must be a 1-D integer array of S + 1 >= 2 entries")
        offsets = np.ascontiguousarray(offsets, dtype=np.int64)
        if offsets[0] != 0 or offsets[-1] != a or (np.diff(offsets) < 1).any():
            raise err(f"scenario_offsets must go from 0 to {a} with at least one actor per scenario")
        s = offsets.size - 1
        num_worlds = (np.full(s, w, np.int64) if self.num_worlds is None
                      else _int_array("num_worlds", self.num_worlds, err, (s,)))
        if num_worlds.min() < 1 or num_worlds.max() > w:
            raise err(f"num_worlds must be in 1..{w}")
        actor_worlds = np.repeat(num_worlds, np.diff(offsets))
        used = np.arange(w)[None, :] < actor_worlds[:, None]
        bad = ~np.isfinite(traj).all(axis=(2, 3)) & used
        if bad.any():
            raise err(f"trajectories of actor {_first(bad)} contain NaN or inf")
        probs = None
        if self.probabilities is not None:
            probs = _float_array("probabilities", self.probabilities, err, 2)
            if probs.shape != (s, w):
                raise err(f"probabilities must have shape {(s, w)}, got {probs.shape}")
            _check_probabilities(probs, num_worlds, "scenario")
        for name, value in (("trajectories", traj), ("scenario_offsets", offsets), ("probabilities", probs),
                            ("num_worlds", num_worlds)):
            object.__setattr__(self, name, value)

    @property
    def num_scenarios(self) -> int:
        return int(self.scenario_offsets.size - 1)

    @property
    def num_actors(self) -> int:
        return int(self.trajectories.shape[0])


@dataclass(frozen=True, eq=False)
class PerScenarioWorldValues:
    """Values of one K: per scenario (S,) the best world and its metrics, per actor (A,) in that world."""

    k: int
    best_world: np.ndarray
    min_ade: np.ndarray
    min_fde: np.ndarray
    probability: np.ndarray
    brier_min_fde: np.ndarray
    actor_ade: np.ndarray
    actor_fde: np.ndarray
    actor_miss: np.ndarray
    actor_collided: np.ndarray


@dataclass(frozen=True)
class MultiWorldKMetrics:
    """avgMinADE/avgMinFDE/avgBrierMinFDE: means over scenarios of the best world's mean over actors;
    actorMR/actorCR: fractions of all scored actors missed / colliding in their scenario's best world."""

    k: int
    avg_min_ade: float
    avg_min_fde: float
    actor_miss_rate: float
    actor_collision_rate: float
    num_scenarios: int
    num_actors: int
    avg_brier_min_fde: float | None = None

    def to_dict(self) -> dict:
        out: dict = {"k": self.k, "avg_min_ade": self.avg_min_ade, "avg_min_fde": self.avg_min_fde,
                     "actor_miss_rate": self.actor_miss_rate, "actor_collision_rate": self.actor_collision_rate}
        if self.avg_brier_min_fde is not None:
            out["avg_brier_min_fde"] = self.avg_brier_min_fde
        out["num_scenarios"] = self.num_scenarios
        out["num_actors"] = self.num_actors
        return out


@dataclass(frozen=True, eq=False)
class MultiWorldMetrics:
    config: ForecastingConfig
    breakdowns: tuple[MultiWorldKMetrics, ...]
    per_scenario: tuple[PerScenarioWorldValues, ...]

    @property
    def dataset(self) -> str:
        return self.config.dataset

    def for_k(self, k: int) -> MultiWorldKMetrics:
        for b in self.breakdowns:
            if b.k == k:
                return b
        raise KeyError(f"no breakdown for K = {k} (configured: {self.config.ks})")

    def to_dict(self) -> dict:
        return {"dataset": self.dataset, "task": "multi_world", "metrics": [b.to_dict() for b in self.breakdowns]}


def compute_multi_world_metrics(
    forecasts: WorldForecasts, ground_truth: GroundTruthFutures, config: ForecastingConfig | None = None
) -> MultiWorldMetrics:
    """The AV2 multi-world metrics for each K (spec §4.3): per scenario, the best of the top-min(K, W) worlds is
    the one with the lowest mean FDE over its actors (av2's compute_world_fde; first wins); avgMinFDE, avgMinADE
    and avgBrierMinFDE (mean FDE + (1 - p*)², p* renormalised over the kept worlds) are its values, averaged
    over scenarios; actorMR (FDE > miss threshold) and actorCR (av2's compute_world_collisions in that world)
    are averaged over all actors."""
    config = config or ForecastingConfig.for_dataset("av2")
    horizon = int(config.horizon)
    _check_pair(forecasts.trajectories.shape[2], ground_truth, forecasts.num_actors, horizon)
    s, w = forecasts.num_scenarios, forecasts.trajectories.shape[1]
    a = forecasts.num_actors
    has_probs = forecasts.probabilities is not None
    probs = forecasts.probabilities if has_probs else np.zeros((s, w))
    breakdowns, per = [], []
    for k in config.ks:
        best = np.empty(s, np.int64)
        w_ade, w_fde, p = np.empty(s), np.empty(s), np.empty(s)
        a_ade, a_fde, a_col = np.empty(a), np.empty(a), np.empty(a, np.bool_)
        run_split(partial(K.multi_world, forecasts.trajectories, ground_truth.trajectories, ground_truth.valid,
                          probs, has_probs, forecasts.num_worlds, forecasts.scenario_offsets, k, horizon,
                          config.collision_threshold_m, best, w_ade, w_fde, p, a_ade, a_fde, a_col), s)
        brier = w_fde + (1.0 - p) ** 2
        miss = a_fde > config.miss_threshold_m
        per.append(PerScenarioWorldValues(k=k, best_world=best, min_ade=w_ade, min_fde=w_fde, probability=p,
                                          brier_min_fde=brier, actor_ade=a_ade, actor_fde=a_fde, actor_miss=miss,
                                          actor_collided=a_col))
        breakdowns.append(MultiWorldKMetrics(
            k=k, avg_min_ade=_mean(w_ade), avg_min_fde=_mean(w_fde), actor_miss_rate=_mean(miss),
            actor_collision_rate=_mean(a_col), num_scenarios=s, num_actors=a,
            avg_brier_min_fde=_mean(brier) if has_probs else None,
        ))
    return MultiWorldMetrics(config=config, breakdowns=tuple(breakdowns), per_scenario=tuple(per))
