"""The predictions of one source as units: one row per MultimodalPrediction (WOMD spec §2, §9).

Every reader (`kemp_metrics.io.womd.predictions` for Parquet, `kemp_metrics.io.womd.submission` for the
leaderboard's own format) builds a `PredictionSet` through `plan_units` / `group_modes`, so both forms
are validated alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from kemp_metrics.errors import MAX_LISTED, PredictionError, listed

__all__ = ["NUM_POINTS", "NUM_POINTS_10HZ", "SUBSAMPLE_10HZ", "PredictionKind", "PredictionSet", "UnitPlan",
           "group_modes", "plan_units"]

NUM_POINTS = 16  # 2 Hz points of a WOMD trajectory: track steps 15, 20, ..., 90 (spec §2)
NUM_POINTS_10HZ = 80  # 10 Hz points: track steps 11, ..., 90
# Indices of the 2 Hz points inside an 80-point trajectory (the tutorial's [..., 4::5, :]).
SUBSAMPLE_10HZ = np.arange(4, NUM_POINTS_10HZ, 5)

PredictionKind = Literal["marginal", "joint"]


@dataclass(frozen=True, eq=False)
class PredictionSet:
    """Validated predictions of one source, one unit (MultimodalPrediction) per row.

    Units are sorted by scenario id, then by their first track id, so the same predictions give the same
    unit order (and the same numbers, to the last bit) whatever the file order or format.

    source: the file the predictions came from (for messages).
    kind: "marginal" (one agent per unit, N = 1) or "joint" (an interacting pair, N = 2).
    scenario_ids: (S,) the predicted scenarios, sorted.
    unit_scenario: (U,) int64 index into scenario_ids, non-decreasing.
    track_id: (U, N) int64, the agents' Track.id (the same agents for every mode of a unit).
    trajectories: (U, K, N, 16, 2) float32, world-frame x, y at track steps 15, 20, ..., 90; K = the most
        modes of any unit, slots past a unit's num_modes are zero padding.
    scores: (U, K) float32 >= 0, the raw confidence of each mode (padding 0).
    num_modes: (U,) int64 in 1..K, the unit's modes in list order.
    metadata: the submission's metadata fields when read from a MotionChallengeSubmission.
    """

    source: str
    kind: PredictionKind
    scenario_ids: tuple[str, ...]
    unit_scenario: np.ndarray
    track_id: np.ndarray
    trajectories: np.ndarray
    scores: np.ndarray
    num_modes: np.ndarray
    metadata: dict | None = None
    scenario_offsets: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        err = PredictionError
        where = self.source
        traj = self.trajectories
        if traj.dtype != np.float32 or traj.ndim != 5 or traj.shape[3:] != (NUM_POINTS, 2):
            raise err(f"{where}: trajectories must be float32 (U, K, N, {NUM_POINTS}, 2), got {traj.dtype} "
                      f"{traj.shape}")
        u, k, n = traj.shape[:3]
        if self.kind not in ("marginal", "joint") or n != (1 if self.kind == "marginal" else 2):
            raise err(f"{where}: kind {self.kind!r} with {n} agents per unit")
        if self.scores.shape != (u, k) or self.track_id.shape != (u, n) or self.num_modes.shape != (u,):
            raise err(f"{where}: inconsistent shapes scores {self.scores.shape}, track_id {self.track_id.shape}")
        if self.unit_scenario.shape != (u,):
            raise err(f"{where}: unit_scenario must have shape ({u},)")
        if u and (np.diff(self.unit_scenario) < 0).any():
            raise err(f"{where}: units must be sorted by scenario")
        if list(self.scenario_ids) != sorted(set(self.scenario_ids)):
            raise err(f"{where}: scenario_ids must be sorted and unique")
        s = len(self.scenario_ids)
        if u and (self.unit_scenario.min() < 0 or self.unit_scenario.max() >= s):
            raise err(f"{where}: unit_scenario out of range")
        offsets = np.searchsorted(self.unit_scenario, np.arange(s + 1), side="left").astype(np.int64)
        object.__setattr__(self, "scenario_offsets", offsets)
        if u == 0:
            raise err(f"{where}: no predictions")

    @property
    def num_units(self) -> int:
        return int(self.track_id.shape[0])

    @property
    def num_scenarios(self) -> int:
        return len(self.scenario_ids)

    @property
    def num_agents(self) -> int:
        return int(self.track_id.shape[1])

    def units_of(self, scenario_index: int) -> slice:
        """The units of one scenario (contiguous)."""
        return slice(int(self.scenario_offsets[scenario_index]), int(self.scenario_offsets[scenario_index + 1]))


# ------------------------------------------------------------------------------------------------
# Grouping rows (one per mode) into units
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class UnitPlan:
    """Where every mode row goes: units sorted by (scenario id, track id), modes by their order key.

    dest_unit, dest_slot: (R,) the unit and the mode slot of each input row.
    """

    scenario_ids: tuple[str, ...]
    unit_scenario: np.ndarray  # (U,)
    track_id: np.ndarray  # (U,)
    num_modes: np.ndarray  # (U,)
    dest_unit: np.ndarray  # (R,)
    dest_slot: np.ndarray  # (R,)

    @property
    def shape(self) -> tuple[int, int]:
        """(U, K)."""
        return int(self.num_modes.size), int(self.num_modes.max()) if self.num_modes.size else 0

    def build(self, source: str, scores: np.ndarray, trajectories: np.ndarray,
              metadata: dict | None = None) -> PredictionSet:
        return PredictionSet(
            source=source,
            kind="marginal",
            scenario_ids=self.scenario_ids,
            unit_scenario=self.unit_scenario,
            track_id=self.track_id[:, None].astype(np.int64),
            trajectories=trajectories,
            scores=scores,
            num_modes=self.num_modes.astype(np.int64),
            metadata=metadata,
        )


def plan_units(
    source: str,
    names: Sequence[str],
    scenario_code: np.ndarray,
    track_id: np.ndarray,
    mode_key: np.ndarray,
    *,
    row_label: np.ndarray | None = None,
    has_mode_column: bool = False,
) -> UnitPlan:
    """Group marginal mode rows into units (raises on duplicate (scenario, track, mode) rows).

    names: the distinct scenario ids (any order); scenario_code: (R,) index into names; track_id: (R,);
    mode_key: (R,) int64, the order of modes within an agent (the `mode` column, or the row number).
    row_label: (R,) numbers used in messages (default: 0..R-1).
    """
    rows = row_label if row_label is not None else np.arange(len(track_id))
    order_names = np.argsort(np.array(names, dtype=object), kind="stable")
    rank = np.empty(len(names), dtype=np.int64)
    rank[order_names] = np.arange(len(names))
    sid = rank[scenario_code]
    order = np.lexsort((mode_key, track_id, sid))
    sid, tid, key = sid[order], track_id[order], mode_key[order]
    same_agent = (sid[1:] == sid[:-1]) & (tid[1:] == tid[:-1])
    if has_mode_column:
        dup = np.flatnonzero(same_agent & (key[1:] == key[:-1]))
        if dup.size:
            sorted_names = [names[i] for i in order_names]
            examples = [
                f"rows {rows[order[i]]} and {rows[order[i + 1]]} (scenario {sorted_names[sid[i]]!r}, "
                f"track {tid[i]}, mode {key[i]})"
                for i in dup[:MAX_LISTED]
            ]
            raise PredictionError(
                f"{source}: duplicate rows for the same (scenario, track, mode): {listed(examples, dup.size)}"
            )
    del key
    start = np.flatnonzero(np.r_[True, ~same_agent])
    counts = np.diff(np.r_[start, len(sid)])
    unit_of_sorted = np.repeat(np.arange(len(start)), counts)
    # Destinations of the input rows, so the points are scattered without a sorted copy of them.
    dest_unit = np.empty(len(sid), np.int64)
    dest_unit[order] = unit_of_sorted
    dest_slot = np.empty(len(sid), np.int64)
    dest_slot[order] = np.arange(len(sid)) - start[unit_of_sorted]
    return UnitPlan(
        scenario_ids=tuple(names[i] for i in order_names),
        unit_scenario=sid[start],
        track_id=tid[start],
        num_modes=counts,
        dest_unit=dest_unit,
        dest_slot=dest_slot,
    )


def group_modes(
    source: str,
    names: Sequence[str],
    scenario_code: np.ndarray,
    track_id: np.ndarray,
    mode_key: np.ndarray,
    scores: np.ndarray,
    xy: np.ndarray,
    *,
    row_label: np.ndarray | None = None,
    has_mode_column: bool = False,
    metadata: dict | None = None,
) -> PredictionSet:
    """Marginal rows (one per mode) → a `PredictionSet` (see `plan_units`); scores: (R,) float32,
    xy: (R, 16, 2) float32."""
    plan = plan_units(source, names, scenario_code, track_id, mode_key, row_label=row_label,
                      has_mode_column=has_mode_column)
    u, k = plan.shape
    trajectories = np.zeros((u, k, 1, NUM_POINTS, 2), np.float32)
    trajectories[plan.dest_unit, plan.dest_slot, 0] = xy
    unit_scores = np.zeros((u, k), np.float32)
    unit_scores[plan.dest_unit, plan.dest_slot] = scores
    return plan.build(source, unit_scores, trajectories, metadata)
