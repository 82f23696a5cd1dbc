"""Prioritised multi-drone planning: A* over (cell, time step) with a reservation table.

World frame, metres; time in steps of ``dt_s`` from 0 (all drones start together at t = 0).

Model
    A drone's timed path is a sequence of cells c_0 .. c_T, one per time step; each step is a
    26-neighbour move or a WAIT (stay in the cell). Flown with linear interpolation between cell
    centres, a drone covers one cell per dt along an axis (sqrt 3 cells per dt on a space diagonal:
    choose dt_s >= sqrt(3) * resolution / max_speed if the speed limit must hold on diagonals too).
    After c_T (the goal) the drone stays parked there forever.

Reservations
    Drones are planned one after another (priority = call order). A planned drone with cells b_s
    forbids, for every later drone, the states (c, t) with |centre(c) - centre(b_s)| < safety_radius_m
    for s in {t-1, t, t+1}; for s >= T_b, b_s is the parked goal. Stored as a dict
    time step -> set of forbidden flat cells (the ball of `safety_radius_m` around b_{t-1}, b_t,
    b_{t+1}), plus a dict cell -> first step from which it is forbidden for ever (parked drones), so
    each neighbour check is two hash look-ups regardless of map size.

Separation bound (proved in the docstring of `SpaceTimePlanner`):
    any two planned drones, flown by linear interpolation between their cell centres at the same
    times, stay at least sqrt(R^2 - 3/2 h^2) apart (R = safety_radius_m, h = resolution_m), which is
    >= R - h sqrt(3)/2 whenever R >= 1.3 h. Exact (off-centre) start/goal points that replace the
    first/last centre reduce this by at most their distances to their cell centres.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Hashable
from typing import Any

import numpy as np

from agents.planning.astar import PlanResult, _elapsed_ms, check_endpoints, path_length_m
from agents.planning.grid import OccupancyGrid
from agents.planning.reference import Reference, polyline_reference
from swarm.core.choices import PathStatus

WAIT_COST_CELLS = 1.0  # a wait costs like one axis move: waiting is never free, so search stays finite


def safety_ball_offsets(safety_radius_m: float, resolution_m: float) -> np.ndarray:
    """Integer cell offsets (K, 3) whose centre distance is < safety_radius_m (the origin included)."""
    r = int(math.ceil(safety_radius_m / resolution_m))
    rng = np.arange(-r, r + 1)
    d = np.stack(np.meshgrid(rng, rng, rng, indexing="ij"), axis=-1).reshape(-1, 3)
    dist_m = np.linalg.norm(d * resolution_m, axis=1)
    ball = d[dist_m < safety_radius_m]
    if not len(ball):
        ball = np.zeros((1, 3), dtype=int)
    return ball.astype(np.int64)


class SpaceTimePlanner:
    """Prioritised space-time A* for a fleet on one OccupancyGrid.

    grid: static map; dt_s: time per move (s); safety_radius_m: minimum centre-to-centre distance R
    enforced between a state and every reserved position at t-1, t, t+1; max_time_steps: horizon
    (a path may not take more steps than this).

    Proof of the separation bound. Let a_t, b_t be the cell centres of two drones (A planned after B),
    u = a_{t+1} - a_t, v = b_{t+1} - b_t, so |u|, |v| <= sqrt(3) h. The reservation check gives
    |a_i - b_j| >= R for all i, j in {t, t+1} (states (a_t, t) and (a_{t+1}, t+1) were both checked
    against b at t-1, t, t+1; parked drones are covered because b_s = goal for s >= T_b and A's goal is
    required free of reservations from its arrival on). At a fraction tau of the step,
    a(tau) - b(tau) = sum_ij alpha_i beta_j (a_i - b_j) with alpha = beta = (1 - tau, tau). The
    weighted-variance identity gives
        sum_ij alpha_i beta_j |a_i - b_j|^2 = |a(tau) - b(tau)|^2 + tau (1 - tau) (|u|^2 + |v|^2)
    (the cross term vanishes because sum_i alpha_i (a_i - a(tau)) = 0). The left side is >= R^2, and
    tau (1 - tau) <= 1/4, so |a(tau) - b(tau)|^2 >= R^2 - (3 h^2 + 3 h^2) / 4 = R^2 - 3/2 h^2.
    """

    def __init__(self, grid: OccupancyGrid, dt_s: float, safety_radius_m: float, max_time_steps: int):
        if dt_s <= 0 or safety_radius_m < 0 or max_time_steps < 1:
            raise ValueError("dt_s must be > 0, safety_radius_m >= 0 and max_time_steps >= 1")
        self.grid = grid
        self.dt_s = float(dt_s)
        self.safety_radius_m = float(safety_radius_m)
        self.max_time_steps = int(max_time_steps)
        self.ball = safety_ball_offsets(self.safety_radius_m, grid.resolution_m)
        self._pg = grid.padded
        self._paths: dict[Hashable, np.ndarray] = {}  # drone id -> cells (T+1, 3), in priority order
        self.reset()

    # ------------------------------------------------------------------ reservations
    def reset(self) -> None:
        """Forget every reservation."""
        self._paths.clear()
        self._moving: dict[int, set[int]] = {}
        self._parked_from: dict[int, int] = {}
        self._last_moving_step = -1

    @property
    def reserved_drones(self) -> tuple:
        """Drone ids holding reservations, in priority (planning) order."""
        return tuple(self._paths)

    def reserved_cells(self, drone_id: Hashable) -> np.ndarray:
        """Cells (T+1, 3) of a reserved drone's timed path (index = time step)."""
        return self._paths[drone_id].copy()

    def _ball_flat(self, cells: np.ndarray) -> list[np.ndarray]:
        """Per cell (N, 3) the flat indices of the in-grid cells within the safety ball."""
        shape = np.array(self.grid.shape)
        out = []
        for c in cells:
            pts = c + self.ball
            ok = np.all((pts >= 0) & (pts < shape), axis=1)
            out.append(self._pg.flat_many(pts[ok]))
        return out

    def _reserve(self, drone_id: Hashable, cells: np.ndarray) -> None:
        self._paths[drone_id] = cells
        balls = self._ball_flat(cells)
        last = len(cells) - 1
        for s, ball in enumerate(balls):
            members = ball.tolist()
            for t in (s - 1, s, s + 1):
                if t >= 0:
                    self._moving.setdefault(t, set()).update(members)
        self._last_moving_step = max(self._last_moving_step, last + 1)
        # Parked at the goal from step `last` on: a state at t sees it through the t+1 check already.
        park = max(last - 1, 0)
        for f in balls[-1].tolist():
            if self._parked_from.get(f, math.inf) > park:
                self._parked_from[f] = park

    def release(self, drone_id: Hashable) -> None:
        """Drop one drone's reservation (the others are re-reserved in their original order)."""
        if drone_id not in self._paths:
            return
        kept = [(d, c) for d, c in self._paths.items() if d != drone_id]
        self.reset()
        for d, c in kept:
            self._reserve(d, c)

    def _forbidden(self, flat: int, t: int) -> bool:
        return flat in self._moving.get(t, ()) or self._parked_from.get(flat, math.inf) <= t

    # ------------------------------------------------------------------ search
    def plan(self, drone_id: Hashable, start_m: Any, goal_m: Any, time_limit_s: float = 5.0) -> PlanResult:
        """Timed path for drone_id avoiding every drone reserved before it; reserves it on success.

        Returns PlanResult with waypoints_m (W, 3) = [exact start, cell centres..., exact goal] (one per
        time step, waits repeat a cell), times_s (W,) = step * dt_s, cost_m = flown length. Search cost
        is the Euclidean move length in cells plus WAIT_COST_CELLS per wait; the heuristic, Euclidean
        distance to the goal in cells, is admissible and consistent. Re-planning a drone already
        reserved first releases its old reservation. "no_path" if the goal cannot be reached and
        parked within max_time_steps (or the start is already in conflict), "timeout" on time_limit_s.
        """
        t0 = time.perf_counter()
        self.release(drone_id)
        status, start, goal, s_idx, g_idx = check_endpoints(self.grid, start_m, goal_m)
        if status is not None:
            return PlanResult(status, planning_ms=_elapsed_ms(t0))
        pg = self._pg
        s, g = pg.flat(s_idx), pg.flat(g_idx)
        if self._forbidden(s, 0):
            return PlanResult(PathStatus.NO_PATH, planning_ms=_elapsed_ms(t0))
        if g in self._parked_from:
            return PlanResult(PathStatus.NO_PATH, planning_ms=_elapsed_ms(t0))  # another drone parks within R of the goal
        goal_free_from = 1 + max((t for t, cells in self._moving.items() if g in cells), default=-1)
        # Past the last reserved step nothing depends on time any more: states there are merged
        # (time capped), which keeps the state space finite and makes "no_path" a definite answer.
        t_cap = self._last_moving_step + 1
        moves = pg.moves26 + [(0, None)]
        blocked, ci, cj, ck = pg.blocked, pg.ci, pg.cj, pg.ck
        moving, parked_from = self._moving, self._parked_from
        gi, gj, gk = g_idx
        sqrt, inf, size = math.sqrt, math.inf, pg.size
        max_steps = self.max_time_steps
        empty: set[int] = set()

        def h(c: int) -> float:
            di, dj, dk = ci[c] - gi, cj[c] - gj, ck[c] - gk
            return sqrt(di * di + dj * dj + dk * dk)

        start_key = s  # key = capped_time * size + cell
        best = {start_key: 0.0}
        steps = {start_key: 0}
        parent: dict[int, int] = {}
        closed: set[int] = set()
        heap = [(h(s), -0.0, start_key)]
        expansions = 0
        deadline = t0 + time_limit_s
        goal_key = -1
        while heap:
            _, neg_cost, key = heapq.heappop(heap)
            if key in closed:
                continue
            closed.add(key)
            t, c = divmod(key, size)
            if c == g and t >= goal_free_from:
                goal_key = key
                break
            expansions += 1
            if (expansions & 255) == 0 and time.perf_counter() > deadline:
                return PlanResult(PathStatus.TIMEOUT, expansions=expansions, planning_ms=_elapsed_ms(t0))
            n_steps = steps[key] + 1
            if n_steps > max_steps:
                continue
            t1 = t + 1 if t < t_cap else t_cap
            forbidden_now = moving.get(t1, empty)
            cost_here = -neg_cost
            base = t1 * size
            for off, w in moves:
                m = c + off
                if blocked[m] or m in forbidden_now or parked_from.get(m, inf) <= t1:
                    continue
                k2 = base + m
                if k2 in closed:
                    continue
                c2 = cost_here + (WAIT_COST_CELLS if w is None else w)
                if c2 < best.get(k2, inf):
                    best[k2] = c2
                    steps[k2] = n_steps
                    parent[k2] = key
                    heapq.heappush(heap, (c2 + h(m), -c2, k2))
        if goal_key < 0:
            return PlanResult(PathStatus.NO_PATH, expansions=expansions, planning_ms=_elapsed_ms(t0))
        chain = [goal_key]
        while chain[-1] != start_key:
            chain.append(parent[chain[-1]])
        chain.reverse()
        cells = np.array([pg.unflat(k % size) for k in chain], dtype=np.int64)
        if len(cells) == 1:
            cells = np.vstack([cells, cells])  # start and goal share a cell: one step to the exact goal
        waypoints = self.grid.points_of(cells)
        waypoints[0], waypoints[-1] = start, goal
        times = np.arange(len(cells)) * self.dt_s
        self._reserve(drone_id, cells)
        return PlanResult(
            PathStatus.OK,
            waypoints_m=waypoints,
            cost_m=path_length_m(waypoints),
            expansions=expansions,
            planning_ms=_elapsed_ms(t0),
            times_s=times,
        )


def spacetime_reference(waypoints_m: Any, times_s: Any, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample a timed path at the control rate.

    waypoints_m (W, 3) reached at times_s (W,) (non-decreasing) -> positions (T, 3) at
    t_k = times_s[0] + k dt_s (linear interpolation; the last sample is the final waypoint) and
    velocities (T, 3) by forward differences (p_{k+1} - p_k) / dt_s, zero at the last sample (at rest).
    Sampling two paths with the same dt_s and start time evaluates both at the same instants, so the
    planner's separation bound holds sample by sample.
    """
    pts = np.asarray(waypoints_m, dtype=float)
    times = np.asarray(times_s, dtype=float).reshape(-1)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) != len(times) or len(pts) < 1:
        raise ValueError("waypoints must be (W, 3) with W >= 1 and times_s (W,)")
    if dt_s <= 0 or np.any(np.diff(times) < 0) or not np.all(np.isfinite(times)):
        raise ValueError("dt_s must be > 0 and times_s finite and non-decreasing")
    duration = times[-1] - times[0]
    n = int(math.ceil(duration / dt_s - 1e-9)) + 1
    t = np.minimum(times[0] + np.arange(n) * dt_s, times[-1])
    if len(pts) == 1 or duration <= 0:
        return pts[-1:].copy(), np.zeros((1, 3))
    positions = np.stack([np.interp(t, times, pts[:, a]) for a in range(3)], axis=1)
    velocities = np.zeros_like(positions)
    velocities[:-1] = np.diff(positions, axis=0) / dt_s
    return positions, velocities


def result_reference(
    result: PlanResult, dt_s: float, max_speed_mps: float, max_accel_mps2: float
) -> Reference:
    """A control-rate Reference for any PlanResult: timed paths follow their times (spacetime_reference),
    untimed ones get agents.planning.reference.polyline_reference's trapezoidal profile."""
    if not result.ok:
        raise ValueError(f"no reference for a failed plan ({result.status})")
    if result.times_s is None:
        return polyline_reference(result.waypoints_m, max_speed_mps, max_accel_mps2, dt_s)
    positions, velocities = spacetime_reference(result.waypoints_m, result.times_s, dt_s)
    return Reference(positions, velocities, dt_s)
