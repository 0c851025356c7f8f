"""Vectorization settings. Defaults follow the practice surveyed in shared/specs/peers.md §4 (see docs/shards.md)."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

from kemp_data.scene import ObjectType

TargetSelection = Literal["tracks_to_predict", "all"]

# Per dataset: (history steps including the current one, future steps). WOMD: 1.1 s + 8 s at 10 Hz;
# Argoverse 1: 2 s + 3 s; Argoverse 2: 5 s + 6 s.
DATASET_HORIZONS = {"womd": (11, 80), "av1": (20, 30), "av2": (50, 60)}


@dataclass(frozen=True)
class VectorizeConfig:
    num_history: int = 11  # steps up to and including the current one
    num_future: int = 80  # steps after the current one
    targets: TargetSelection = "tracks_to_predict"  # or every agent valid at the current step
    target_types: tuple[ObjectType, ...] = ()  # empty: any type
    max_neighbors: int = 64  # nearest other agents kept (UniTraj/MTR-style cap)
    max_polylines: int = 256  # nearest map segments kept (MTR's decoder set; UniTraj autobot)
    points_per_polyline: int = 20  # MTR, UniTraj: 20 points (~10 m at WOMD's 0.5 m spacing)
    break_distance_m: float = 1.0  # split a feature where consecutive points are farther apart (MTR)
    map_center_offset_m: tuple[float, float] = (30.0, 0.0)  # map query point in the agent frame (MTR)
    max_signals: int = 16  # nearest signalized lanes kept

    def __post_init__(self) -> None:
        if self.num_history < 1 or self.num_future < 0:
            raise ValueError("num_history must be >= 1 and num_future >= 0")
        for name in ("max_neighbors", "max_polylines", "max_signals"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0")
        if self.points_per_polyline < 2:
            raise ValueError("points_per_polyline must be >= 2")
        if not self.break_distance_m > 0:
            raise ValueError("break_distance_m must be > 0")
        if self.targets not in ("tracks_to_predict", "all"):
            raise ValueError(f"targets must be 'tracks_to_predict' or 'all', not {self.targets!r}")
        object.__setattr__(self, "target_types", tuple(ObjectType(t) for t in self.target_types))
        object.__setattr__(self, "map_center_offset_m", tuple(float(v) for v in self.map_center_offset_m))

    @classmethod
    def for_dataset(cls, dataset: str, **overrides: Any) -> VectorizeConfig:
        hist, fut = DATASET_HORIZONS[dataset]
        return cls(**{"num_history": hist, "num_future": fut, **overrides})

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VectorizeConfig:
        """The inverse of `to_dict` (a manifest's "config")."""
        return cls(**{**d, "target_types": tuple(ObjectType[t] for t in d.get("target_types", ())),
                      "map_center_offset_m": tuple(d.get("map_center_offset_m", (30.0, 0.0)))})

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["target_types"] = [ObjectType(t).name for t in self.target_types]
        d["map_center_offset_m"] = list(self.map_center_offset_m)
        return d
