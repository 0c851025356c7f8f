"""What the ground truth requires but the predictions lack: one report for every dataset."""

from __future__ import annotations

from dataclasses import dataclass

from kemp_metrics.errors import listed

__all__ = ["MissingReport"]


@dataclass(frozen=True)
class MissingReport:
    """What the ground truth requires but the predictions lack.

    scenarios: ground-truth scenario ids with no prediction at all.
    agents: (scenario id, track id) of required agents without a prediction, in predicted scenarios; the track
    id is WOMD's Track.id (int) or, for Argoverse, the dataset's own track id string.
    """

    scenarios: tuple[str, ...] = ()
    agents: tuple[tuple[str, int | str], ...] = ()

    def __bool__(self) -> bool:
        return bool(self.scenarios or self.agents)

    def describe(self) -> str:
        parts = []
        if self.scenarios:
            parts.append(f"{len(self.scenarios)} scenario(s) ({listed([repr(s) for s in self.scenarios])})")
        if self.agents:
            parts.append(f"{len(self.agents)} agent(s) ({listed([f'{s!r} track {t!r}' for s, t in self.agents])})")
        return " and ".join(parts) if parts else "nothing"

    def to_dict(self) -> dict:
        return {
            "num_scenarios": len(self.scenarios),
            "num_agents": len(self.agents),
            "scenarios": list(self.scenarios),
            "agents": [{"scenario_id": s, "track_id": t if isinstance(t, str) else int(t)} for s, t in self.agents],
        }
