"""When the supervisor ends a run, and which agent losses it records: pure rules beside the verdict
(`swarm.services.verdict` judges the run once it has stopped; these decide, as states and losses come
in, that it stops and what counts).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from swarm.core.choices import StopReason
from world.ticks import DURATION_TOLERANCE_S  # the world's own stop, to the same tolerance

UNTIL_DONE_SETTLE_S = 0.25  # --until-done: every drone must stay at its goal this long (sim time)
DEFAULT_UNTIL_DONE_LIMIT_S = 120.0  # --until-done without a duration: the run's limit (sim time)


def run_limit_s(duration_s: float | None, until_done: bool) -> float | None:
    """The sim time at which a run stops: its duration, or for --until-done without one, a default limit."""
    if duration_s is None and until_done:
        return DEFAULT_UNTIL_DONE_LIMIT_S
    return duration_s


@dataclass
class StopRule:
    """Decides from each states message whether the run is over: --until-done once every drone has held
    its goal for settle_s, and at limit_s in any case (under --until-done that is a failure)."""

    until_done: bool
    limit_s: float | None
    settle_s: float = UNTIL_DONE_SETTLE_S
    settled_since_s: float | None = None

    def observe(self, sim_time_s: float, all_at_goal: bool) -> StopReason | None:
        """The reason to stop at these states, or None to go on."""
        if self.until_done and all_at_goal:
            if self.settled_since_s is None:
                self.settled_since_s = sim_time_s
            elif sim_time_s - self.settled_since_s >= self.settle_s:
                return StopReason.ALL_AT_GOAL
        else:
            self.settled_since_s = None
        if self.limit_s is not None and sim_time_s >= self.limit_s - DURATION_TOLERANCE_S:
            return StopReason.DURATION
        return None

    def failure_at_limit(self) -> str | None:
        """What a stop at the limit means: under --until-done, that not every drone got there."""
        if self.until_done and self.limit_s is not None:
            return f"not every drone reached its goal within {self.limit_s:.1f} s"
        return None


@dataclass
class LossLedger:
    """Each drone's agent loss recorded once, however it was noticed first (its process's exit, its
    liveliness token, its health): a drone whose agent is gone, lost or left, is not lost again until
    an agent of it joins again. Nothing is a loss while the run stops or after the world is lost."""

    gone: set[int] = field(default_factory=set)

    def lost(self, drone_id: int, stopping: bool) -> bool:
        """Whether this notice of drone_id's loss is the first (and so a fault to record)."""
        if stopping or drone_id in self.gone:
            return False
        self.gone.add(drone_id)
        return True

    def left(self, drone_id: int) -> None:
        """Its agent left in order, or exited with a status that is no loss."""
        self.gone.add(drone_id)

    def joined(self, drone_id: int) -> None:
        """An agent of this drone joined (again)."""
        self.gone.discard(drone_id)
