"""Records several processes write and one reads: a fault as the world or the supervisor noticed it.

They go into world_stats.json and the summary as plain JSON objects; this is their one shape.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from swarm.core.choices import Role

RUN_WIDE = -1  # a fault's drone id when it is the run's (the world lost, the planner restarted)


@dataclass(frozen=True)
class FaultRecord:
    """A fault (or the recovery from one): when in sim time, which drone, what kind, who noticed it and
    when by the wall clock (the start of its detection latency's end: swarm.services.verdict)."""

    t: float  # sim time (s), to 0.1 ms
    id: int  # the drone; RUN_WIDE for the run's own
    kind: str  # a HoldReason, "agent_lost", "<process>_lost", "world_lost", ...
    source: str  # the Role that noticed it
    detected_wall_unix_s: float

    @classmethod
    def noticed(cls, sim_time_s: float, drone_id: int, kind: str, source: Role, detected_wall_unix_s: float) -> FaultRecord:
        return cls(t=round(sim_time_s, 4), id=int(drone_id), kind=str(kind), source=str(source),
                   detected_wall_unix_s=float(detected_wall_unix_s))

    def to_json(self) -> dict[str, Any]:
        return {"t": self.t, "id": self.id, "kind": self.kind, "source": self.source,
                "detected_wall_unix_s": self.detected_wall_unix_s}

    @classmethod
    def from_json(cls, record: Mapping[str, Any]) -> FaultRecord | None:
        """The record of a JSON object, or None when it is not one (a file from elsewhere)."""
        try:
            return cls(t=float(record["t"]), id=int(record["id"]), kind=str(record["kind"]),
                       source=str(record["source"]), detected_wall_unix_s=float(record["detected_wall_unix_s"]))
        except (KeyError, TypeError, ValueError):
            return None
