"""Run metrics from the world's ground truth and the agents' plans (pure numpy, no transport).

Definitions (also in docs/design.md, "The summary's fields"):
- a drone has reached its goal when it is within `goal_tolerance_m` (0.1 m) of it and slower than
  `speed_tolerance_mps` (0.1 m/s); `time_to_goal_s` is the first sim time that happened, and
  `reached_goal` says whether it still holds at the end of the run;
- `min_separation_m`: smallest centre-to-centre distance of any pair at any tick;
- a separation breach: a pair whose centres are closer than the scenario's `safety_radius_m` at a
  tick (`separation_breaches` counts (pair, tick), with the closest one and the first time);
- tracking error: distance between a drone and the reference point its MPC tracked at that tick;
- path length: the distance each drone flew.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from swarm.core.geometry import pair_distances
from swarm.core.scenario import MpcConfig
from swarm.services.spool import RowSpool

GOAL_TOLERANCE_M = 0.1
SPEED_TOLERANCE_MPS = 0.1


@dataclass
class DroneTrack:
    """One drone's running figures: goal, path length, time to goal, tracking error, slack and its plans."""

    goal_m: np.ndarray | None = None
    last_position_m: np.ndarray | None = None
    path_length_m: float = 0.0
    at_goal: bool = False
    time_to_goal_s: float | None = None
    tracking_sq_sum: float = 0.0
    tracking_max_m: float = 0.0
    tracking_samples: int = 0
    slack_max_m: float = 0.0
    lead_max_ticks: int = 0  # how far ahead of its states it planned, for the command delay
    lead_sum_ticks: int = 0
    plans: int = 0
    coasts: int = 0  # answered ticks flown on the last plan without a solve
    failures: int = 0
    fallbacks: int = 0
    mode: int = 0


def _rounded(position_m: np.ndarray | None) -> list[float] | None:
    return None if position_m is None else [round(float(v), 4) for v in position_m]


def percentiles_ms(samples) -> dict:
    if len(samples) == 0:
        return {"p50": None, "p99": None, "max": None}
    a = np.asarray(samples)
    return {"p50": round(float(np.percentile(a, 50)), 4), "p99": round(float(np.percentile(a, 99)), 4),
            "max": round(float(a.max()), 4)}


def _solved(solve_ms: np.ndarray) -> np.ndarray:
    """The solve times of the ticks that solved (a coasted tick's is NaN)."""
    return solve_ms[~np.isnan(solve_ms)]


STATE_COLUMNS = ("tick", "sim_time_s", "id", "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "mode")
PLAN_COLUMNS = ("tick", "id", "solve_ms", "ok", "tracking_error_m")
SEPARATION_COLUMNS = ("sim_time_s", "min_separation_m")


@dataclass
class RunMetrics:
    """The run's metrics, gathered tick by tick from the world's states and the agents' plans; `summary()`
    gives the summary's figures, the spools the rows of states.npz."""

    goal_tolerance_m: float = GOAL_TOLERANCE_M
    speed_tolerance_mps: float = SPEED_TOLERANCE_MPS
    safety_radius_m: float = MpcConfig.safety_radius_m  # the scenario's [mpc] safety_radius_m
    drones: dict[int, DroneTrack] = field(default_factory=dict)
    min_separation_m: float = float("inf")
    min_separation_pair: tuple[int, int] | None = None
    breach_pair_ticks: int = 0  # (pair, tick) closer than safety_radius_m
    breach_worst_m: float = float("inf")
    breach_worst_pair: tuple[int, int] | None = None
    breach_first_t_s: float | None = None
    last_tick: int = -1
    sim_time_s: float = 0.0
    keep_states: bool = True
    # what states.npz needs, in bounded memory (the supervisor gives them files in the run directory)
    states: RowSpool = field(default_factory=lambda: RowSpool(len(STATE_COLUMNS)))
    plans: RowSpool = field(default_factory=lambda: RowSpool(len(PLAN_COLUMNS)))
    separation: RowSpool = field(default_factory=lambda: RowSpool(len(SEPARATION_COLUMNS)))
    # how much later than planned the agents expected their commands to be flown, per published plan
    # (agents.control.pilot: what their planes grew for), as counts per value (few values: ticks of dt)
    lateness_counts: Counter = field(default_factory=Counter)

    def track(self, drone_id: int) -> DroneTrack:
        if drone_id not in self.drones:
            self.drones[drone_id] = DroneTrack()
        return self.drones[drone_id]

    def set_goal(self, drone_id: int, goal_m) -> None:
        self.track(drone_id).goal_m = np.asarray(goal_m, float)

    def add_states(self, tick: int, sim_time_s: float, ids, positions_m: np.ndarray, velocities_mps: np.ndarray,
                   modes=None) -> None:
        """One world tick: ids (n,), positions and velocities (n, 3), world frame."""
        if tick <= self.last_tick:
            return
        self.last_tick = tick
        self.sim_time_s = sim_time_s
        if self.keep_states:
            n = len(ids)
            rows = np.empty((n, len(STATE_COLUMNS)))
            rows[:, 0], rows[:, 1], rows[:, 2] = tick, sim_time_s, ids
            rows[:, 3:6], rows[:, 6:9] = positions_m, velocities_mps
            rows[:, 9] = 0 if modes is None else modes
            self.states.append(rows)
        speeds = np.linalg.norm(velocities_mps, axis=1)
        for row, drone_id in enumerate(ids):
            tr = self.track(int(drone_id))
            pos = positions_m[row]
            if tr.last_position_m is not None:
                tr.path_length_m += float(np.linalg.norm(pos - tr.last_position_m))
            tr.last_position_m = pos.copy()
            if modes is not None:
                tr.mode = int(modes[row])
            if tr.goal_m is not None:
                tr.at_goal = bool(np.linalg.norm(pos - tr.goal_m) <= self.goal_tolerance_m
                                  and speeds[row] < self.speed_tolerance_mps)
                if tr.at_goal and tr.time_to_goal_s is None:
                    tr.time_to_goal_s = round(float(sim_time_s), 4)
        if len(ids) >= 2:
            self._add_separation(sim_time_s, ids, np.asarray(positions_m, float))

    def _add_separation(self, sim_time_s: float, ids, positions_m: np.ndarray) -> None:
        """Every pair at one tick (vectorised): the closest pair, and the pairs inside the safety radius."""
        distances, rows_i, rows_j = pair_distances(positions_m)
        k = int(np.argmin(distances))
        closest, pair = float(distances[k]), (int(ids[rows_i[k]]), int(ids[rows_j[k]]))
        self.separation.append(np.array([sim_time_s, closest]))
        if closest < self.min_separation_m:
            self.min_separation_m, self.min_separation_pair = closest, pair
        breaches = int(np.count_nonzero(distances < self.safety_radius_m))
        if breaches:  # then the closest pair is one of them
            self.breach_pair_ticks += breaches
            if self.breach_first_t_s is None:
                self.breach_first_t_s = round(float(sim_time_s), 4)
            if closest < self.breach_worst_m:
                self.breach_worst_m, self.breach_worst_pair = closest, pair

    def add_plan(self, drone_id: int, solve_ms: float, ok: bool, fallback: bool, goal_m=None,
                 tracking_error_m: float | None = None, slack_max_m: float = 0.0, tick: int = -1,
                 lead_ticks: int = 0, coasted: bool = False, lateness_s: float | None = None) -> None:
        """One answered tick's solver figures. A coasted tick (flown on the last plan, no solve) has no
        solve time: its solve_ms is NaN in the plan table and counts in `coasted_ticks` instead.
        lateness_s: a published plan's (the ticks between plans do not say)."""
        tr = self.track(drone_id)
        if lateness_s is not None:
            self.lateness_counts[round(float(lateness_s), 4)] += 1
        tr.coasts += coasted
        tr.lead_max_ticks = max(tr.lead_max_ticks, lead_ticks)
        tr.lead_sum_ticks += lead_ticks
        self.plans.append(np.array([tick, drone_id, np.nan if coasted else solve_ms, float(ok),
                                    np.nan if tracking_error_m is None else tracking_error_m]))
        tr.plans += 1
        tr.failures += not ok
        tr.fallbacks += fallback
        tr.slack_max_m = max(tr.slack_max_m, slack_max_m)
        if goal_m is not None:
            tr.goal_m = np.asarray(goal_m, float)
        if tracking_error_m is not None:
            tr.tracking_sq_sum += tracking_error_m**2
            tr.tracking_max_m = max(tr.tracking_max_m, tracking_error_m)
            tr.tracking_samples += 1

    STATE_COLUMNS = STATE_COLUMNS
    PLAN_COLUMNS = PLAN_COLUMNS

    def state_table(self) -> np.ndarray:
        """(rows, 10) every drone at every tick seen, columns STATE_COLUMNS (world frame)."""
        return self.states.table()

    def plan_table(self) -> np.ndarray:
        """(plans, 5) one row per plan (and per tick between plans) received, columns PLAN_COLUMNS."""
        return self.plans.table()

    def separation_table(self) -> np.ndarray:
        """(ticks, 2) [sim_time_s, closest pair distance m] of every tick with two drones or more."""
        return self.separation.table()

    def all_at_goal(self, ids=None) -> bool:
        ids = self.drones.keys() if ids is None else ids
        tracks = [self.drones.get(i) for i in ids]
        return bool(tracks) and all(t is not None and t.goal_m is not None and t.at_goal for t in tracks)

    def summary(self) -> dict:
        key = lambda i: str(i)  # noqa: E731  (JSON keys are strings)
        ids = sorted(self.drones)
        tr = self.drones
        return {
            "min_separation_m": None if not np.isfinite(self.min_separation_m) else round(self.min_separation_m, 4),
            "min_separation_pair": list(self.min_separation_pair) if self.min_separation_pair else None,
            "separation_breaches": {
                "safety_radius_m": self.safety_radius_m,
                "pair_ticks": self.breach_pair_ticks,
                "worst_pair": list(self.breach_worst_pair) if self.breach_worst_pair else None,
                "worst_m": round(self.breach_worst_m, 4) if self.breach_worst_pair else None,
                "first_t_s": self.breach_first_t_s},
            "reached_goal": {key(i): tr[i].at_goal for i in ids},
            "time_to_goal_s": {key(i): tr[i].time_to_goal_s for i in ids},
            "path_length_m": {key(i): round(tr[i].path_length_m, 3) for i in ids},
            "final_position_m": {key(i): _rounded(tr[i].last_position_m) for i in ids},
            "tracking_error_m": {key(i): {
                "rms": round(float(np.sqrt(tr[i].tracking_sq_sum / tr[i].tracking_samples)), 4)
                if tr[i].tracking_samples else None,
                "max": round(tr[i].tracking_max_m, 4) if tr[i].tracking_samples else None} for i in ids},
            "slack_max_m": {key(i): round(tr[i].slack_max_m, 4) for i in ids},
            "planned_ahead_ticks": {key(i): {
                "mean": round(tr[i].lead_sum_ticks / tr[i].plans, 3) if tr[i].plans else None,
                "max": tr[i].lead_max_ticks} for i in ids},
            "solve_ms": percentiles_ms(_solved(self.plans.column(PLAN_COLUMNS.index("solve_ms")))),
            "qp_failures": int(sum(t.failures for t in tr.values())),
            "fallbacks": int(sum(t.fallbacks for t in tr.values())),
            "plans": int(sum(t.plans for t in tr.values())),
            "coasted_ticks": int(sum(t.coasts for t in tr.values())),
            "lateness_planned_s": self._lateness(),
        }

    def _lateness(self) -> dict:
        """{p50, max} of the lateness the published plans were made for (None without plans)."""
        if not self.lateness_counts:
            return {"p50": None, "max": None}
        values = sorted(self.lateness_counts)
        counts = np.cumsum([self.lateness_counts[v] for v in values])
        median = values[int(np.searchsorted(counts, 0.5 * counts[-1]))]
        return {"p50": median, "max": values[-1]}
