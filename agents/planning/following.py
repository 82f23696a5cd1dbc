"""An agent's rules for the planner's paths: which reply it follows and how, and when it asks again.

Pure (the agent's shell, agents.node, queries the planner and carries the decisions out).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core.choices import PathStatus, PlannerAlgorithm

START_TOLERANCE_M = 1e-6  # a path starting farther than this from the drone gets the drone's position first

REPLAN_LAG_M = 1.0  # farther than this from the scheduled reference point ...
REPLAN_AFTER_S = 2.0  # ... for this long (sim time): ask for a new path from where the drone is
REPLAN_COOLDOWN_S = 5.0  # sim time between two replans


@dataclass(frozen=True)
class PathToFollow:
    """A planner's path as the drone flies it: waypoints_m (n, 3) from the drone's start, times_s (n,)
    the planner's times (timed: flown on them; otherwise the pilot times the path itself)."""

    waypoints_m: np.ndarray
    times_s: np.ndarray
    timed: bool


def path_to_follow(status: str, algorithm: str, waypoints_m: np.ndarray, times_s: np.ndarray,
                   start_m: np.ndarray, max_speed_mps: float) -> PathToFollow | None:
    """What to fly of a planner's reply, or None when it is no path (a refusal, or no waypoints). A path
    must start where the drone is: one that does not gets the drone's position first, reached at
    max_speed_mps (its times shift by that lead)."""
    if status != PathStatus.OK or len(waypoints_m) < 1:
        return None
    waypoints, times = waypoints_m, times_s
    gap_m = float(np.linalg.norm(waypoints[0] - start_m))
    if gap_m > START_TOLERANCE_M:
        waypoints, times = np.vstack([start_m, waypoints]), np.r_[0.0, times + gap_m / max_speed_mps]
    return PathToFollow(waypoints, times, timed=algorithm == PlannerAlgorithm.SPACETIME_ASTAR and len(times) == len(waypoints))


def holds_start_without_path(got_reply: bool, has_obstacles: bool) -> bool:
    """Whether a drone with no path to follow holds its start instead of flying the straight line: when
    the planner refused (the goal may be unreachable) or where obstacles stand (the line may cross them)."""
    return got_reply or has_obstacles


@dataclass
class ReplanRule:
    """When a drone asks for a new path: after it has been more than lag_m from where its reference
    schedules it for after_s of sim time, at most once per cooldown_s.

    The schedule is the reference sampled at the ticks flown since it was set (the tracker itself holds
    its progress back while the drone lags, so its own point never runs far ahead)."""

    dt_s: float
    lag_m: float = REPLAN_LAG_M
    after_s: float = REPLAN_AFTER_S
    cooldown_s: float = REPLAN_COOLDOWN_S
    path_ticks: int = 0  # flown ticks since the current reference was set
    lag_ticks: int = 0  # consecutive ticks farther than lag_m from the schedule
    cooldown_ticks: int = 0

    def path_set(self) -> None:
        """A new reference: its schedule starts now."""
        self.path_ticks, self.lag_ticks = 0, 0

    def observe(self, position_m: np.ndarray, reference_positions_m: np.ndarray) -> float | None:
        """After each flown tick: the distance (m) off the schedule when a replan is due, else None.
        A due replan that the caller starts must be confirmed with `replanning`."""
        scheduled = reference_positions_m[min(self.path_ticks, len(reference_positions_m) - 1)]
        self.path_ticks += 1
        self.cooldown_ticks = max(self.cooldown_ticks - 1, 0)
        off_m = float(np.linalg.norm(np.asarray(position_m) - scheduled))
        self.lag_ticks = self.lag_ticks + 1 if off_m > self.lag_m else 0
        if self.lag_ticks * self.dt_s < self.after_s or self.cooldown_ticks > 0:
            return None
        return off_m

    def replanning(self) -> None:
        """A replan was started: the cooldown begins and the lag is counted afresh."""
        self.cooldown_ticks = int(round(self.cooldown_s / self.dt_s))
        self.lag_ticks = 0
