"""The WOMD motion-metrics configuration (WOMD spec §1), as a frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from kemp_metrics.errors import ConfigError

__all__ = ["MotionMetricsConfig", "StepConfig", "TrajectoryRules"]

TrajectoryRules = Literal["current", "2021"]
"""`ClassifyTrack` rule set (spec §5.1): ``"current"`` (2024 onward) or ``"2021"`` (2021–2023 challenges)."""


@dataclass(frozen=True)
class StepConfig:
    """One `MeasurementStepConfig`: a prediction index and its miss thresholds in metres."""

    measurement_step: int
    lateral_miss_threshold_m: float
    longitudinal_miss_threshold_m: float

    def __post_init__(self) -> None:
        if not isinstance(self.measurement_step, int | np.integer):
            raise ConfigError(f"measurement_step must be an int, got {self.measurement_step!r}")
        for name in ("lateral_miss_threshold_m", "longitudinal_miss_threshold_m"):
            value = float(getattr(self, name))
            if not np.isfinite(value) or value <= 0.0:
                raise ConfigError(f"{name} must be a finite positive number, got {value!r}")


def _challenge_steps() -> tuple[StepConfig, ...]:
    return (StepConfig(5, 1.0, 2.0), StepConfig(9, 1.8, 3.6), StepConfig(15, 3.0, 6.0))


@dataclass(frozen=True)
class MotionMetricsConfig:
    """`MotionMetricsConfig` with the challenge values as defaults (spec §1).

    Two fields are not in the official proto: ``trajectory_rules`` picks the ClassifyTrack rule set
    used for the mAP buckets (spec §5.1) and ``overlap_heading`` the predicted-box heading rule
    (spec §6: ``"circular"`` mean, the current official code, or the pre-March-2025 ``"arithmetic"`` mean).
    """

    track_steps_per_second: int = 10
    prediction_steps_per_second: int = 2
    track_history_samples: int = 10
    track_future_samples: int = 80
    speed_lower_bound: float = 1.4
    speed_upper_bound: float = 11.0
    speed_scale_lower: float = 0.5
    speed_scale_upper: float = 1.0
    step_configurations: tuple[StepConfig, ...] = field(default_factory=_challenge_steps)
    max_predictions: int = 6
    trajectory_rules: TrajectoryRules = "current"
    overlap_heading: Literal["circular", "arithmetic"] = "circular"

    def __post_init__(self) -> None:
        # Frozen dataclass: normalise a list of steps into a tuple once.
        object.__setattr__(self, "step_configurations", tuple(self.step_configurations))
        for name in ("track_steps_per_second", "prediction_steps_per_second", "max_predictions"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("track_history_samples", "track_future_samples"):
            if int(getattr(self, name)) < 0:
                raise ConfigError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        tsps, psps = self.track_steps_per_second, self.prediction_steps_per_second
        if psps > tsps or tsps % psps != 0:
            raise ConfigError(
                f"track_steps_per_second ({tsps}) must be a multiple of prediction_steps_per_second ({psps})"
            )
        if (self.track_future_samples * psps) % tsps != 0:
            raise ConfigError("track_future_samples must convert to a whole number of prediction steps")
        vals = [
            self.speed_lower_bound,
            self.speed_upper_bound,
            self.speed_scale_lower,
            self.speed_scale_upper,
        ]
        if not all(np.isfinite(v) for v in vals):
            raise ConfigError("speed bounds and speed scales must be finite")
        if not self.speed_lower_bound < self.speed_upper_bound:
            raise ConfigError(
                f"speed_lower_bound ({self.speed_lower_bound}) must be < speed_upper_bound "
                f"({self.speed_upper_bound})"
            )
        if not self.step_configurations:
            raise ConfigError("step_configurations must not be empty")
        p = self.num_prediction_steps
        seen = set()
        for sc in self.step_configurations:
            if not isinstance(sc, StepConfig):
                raise ConfigError(f"step_configurations must hold StepConfig, got {type(sc).__name__}")
            # The official check accepts m == P, which then reads past the trajectory; refuse it.
            if not 0 <= sc.measurement_step < p:
                raise ConfigError(f"measurement_step {sc.measurement_step} must be in [0, {p})")
            if sc.measurement_step in seen:
                raise ConfigError(f"measurement_step {sc.measurement_step} is configured twice")
            seen.add(sc.measurement_step)
        if self.trajectory_rules not in ("current", "2021"):
            raise ConfigError(f"trajectory_rules must be 'current' or '2021', got {self.trajectory_rules!r}")
        if self.overlap_heading not in ("circular", "arithmetic"):
            raise ConfigError(
                f"overlap_heading must be 'circular' or 'arithmetic', got {self.overlap_heading!r}"
            )

    # Derived quantities (spec §2).
    @property
    def step_ratio(self) -> int:
        """R = track_sps / prediction_sps."""
        return self.track_steps_per_second // self.prediction_steps_per_second

    @property
    def current_index(self) -> int:
        """Track index of the current time, H."""
        return self.track_history_samples

    @property
    def num_track_steps(self) -> int:
        """Number of GT states per track (91 for the challenge)."""
        return self.track_history_samples + self.track_future_samples + 1

    @property
    def num_prediction_steps(self) -> int:
        """P, points per predicted trajectory (16 for the challenge)."""
        return self.track_future_samples * self.prediction_steps_per_second // self.track_steps_per_second

    def track_index(self, prediction_index: int) -> int:
        """Track index of prediction index p: (p + 1)·R + H (spec §2)."""
        return (prediction_index + 1) * self.step_ratio + self.track_history_samples

    @property
    def measurement_steps(self) -> tuple[int, ...]:
        return tuple(sc.measurement_step for sc in self.step_configurations)

    def horizon_s(self, measurement_step: int) -> float:
        """Seconds after the current time of prediction index ``measurement_step``."""
        return (measurement_step + 1) / self.prediction_steps_per_second

    def to_proto_dict(self) -> dict:
        """The official `MotionMetricsConfig` proto fields (for tools/official_womd)."""
        return {
            "track_steps_per_second": self.track_steps_per_second,
            "prediction_steps_per_second": self.prediction_steps_per_second,
            "track_history_samples": self.track_history_samples,
            "track_future_samples": self.track_future_samples,
            "speed_lower_bound": self.speed_lower_bound,
            "speed_upper_bound": self.speed_upper_bound,
            "speed_scale_lower": self.speed_scale_lower,
            "speed_scale_upper": self.speed_scale_upper,
            "max_predictions": self.max_predictions,
            "step_configurations": [
                {
                    "measurement_step": sc.measurement_step,
                    "lateral_miss_threshold": sc.lateral_miss_threshold_m,
                    "longitudinal_miss_threshold": sc.longitudinal_miss_threshold_m,
                }
                for sc in self.step_configurations
            ],
        }

    @classmethod
    def challenge(cls, **overrides) -> MotionMetricsConfig:
        """`GetChallengeConfig()` (spec §1), optionally with fields replaced."""
        return cls(**overrides)
