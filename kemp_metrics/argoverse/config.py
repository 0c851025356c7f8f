"""The Argoverse forecasting-metrics configuration (Argoverse spec §2.1, §2.3, §4.3), as a frozen dataclass."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from kemp_metrics.errors import ConfigError

__all__ = ["AV1_FUTURE_STEPS", "AV2_FUTURE_STEPS", "Dataset", "ForecastingConfig", "LOW_PROB_THRESHOLD_FOR_METRICS"]

Dataset = Literal["av1", "av2"]
AV1_FUTURE_STEPS = 30  # 3 s at 10 Hz (spec §1.3)
AV2_FUTURE_STEPS = 60  # 6 s at 10 Hz (spec §3.1)
# argoverse-api eval_forecasting.py: -ln p is clipped at -ln 0.05 in the p-metrics only (spec §2.2 step 7).
LOW_PROB_THRESHOLD_FOR_METRICS = 0.05


@dataclass(frozen=True)
class ForecastingConfig:
    """What the Argoverse leaderboards use, by default (`for_dataset`).

    dataset: "av1" or "av2" (names the result; sets the defaults below).
    ks: the K of each reported breakdown, in report order (leaderboards: 6 and 1).
    horizon: future steps scored, counted from the first predicted step (AV1 30, AV2 60); trajectories
        are truncated to ``[:horizon]`` as the official code does.
    miss_threshold_m: a miss is FDE > threshold, strictly (2.0 on both leaderboards; AV1's unit tests use 1.0).
    low_prob_threshold: the p-metrics use min(-ln p, -ln low_prob_threshold) (AV1: 0.05).
    p_metrics: report p-minADE, p-minFDE and p-MR (AV1 leaderboard: yes; AV2: no).
    collision_threshold_m: multi-world actor collisions, distance < threshold (av2: 1.0).
    """

    dataset: Dataset = "av1"
    ks: tuple[int, ...] = (6, 1)
    horizon: int = AV1_FUTURE_STEPS
    miss_threshold_m: float = 2.0
    low_prob_threshold: float = LOW_PROB_THRESHOLD_FOR_METRICS
    p_metrics: bool = True
    collision_threshold_m: float = 1.0

    @staticmethod
    def for_dataset(dataset: Dataset, **overrides: object) -> ForecastingConfig:
        """The leaderboard configuration of "av1" or "av2", with any field overridden."""
        if dataset == "av1":
            base: dict[str, object] = {"dataset": "av1", "horizon": AV1_FUTURE_STEPS, "p_metrics": True}
        elif dataset == "av2":
            base = {"dataset": "av2", "horizon": AV2_FUTURE_STEPS, "p_metrics": False}
        else:
            raise ConfigError(f"dataset must be 'av1' or 'av2', not {dataset!r}")
        return ForecastingConfig(**{**base, **overrides})  # type: ignore[arg-type]

    @property
    def num_future_steps(self) -> int:
        """Points of a predicted trajectory in this dataset (AV1 30, AV2 60)."""
        return AV1_FUTURE_STEPS if self.dataset == "av1" else AV2_FUTURE_STEPS

    def __post_init__(self) -> None:
        if self.dataset not in ("av1", "av2"):
            raise ConfigError(f"dataset must be 'av1' or 'av2', not {self.dataset!r}")
        object.__setattr__(self, "ks", tuple(int(k) for k in self.ks))
        if not self.ks or min(self.ks) < 1 or len(set(self.ks)) != len(self.ks):
            raise ConfigError(f"ks must be distinct integers >= 1, got {self.ks!r}")
        if not 1 <= int(self.horizon) <= self.num_future_steps:
            raise ConfigError(f"horizon must be in 1..{self.num_future_steps} for {self.dataset}, got {self.horizon!r}")
        for name in ("miss_threshold_m", "collision_threshold_m"):
            value = float(getattr(self, name))
            if not math.isfinite(value) or value < 0:
                raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
        if not 0.0 < float(self.low_prob_threshold) <= 1.0:
            raise ConfigError(f"low_prob_threshold must be in (0, 1], got {self.low_prob_threshold!r}")
