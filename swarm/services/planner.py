"""The planner process: answers path requests on the run's planner queryable with the global planners.

`python -m swarm.services.planner --run-dir DIR --run-id RUN --connect ENDPOINT`.

Map
    One `agents.planning.OccupancyGrid` per run, built at start-up from the scenario's bounds, obstacles
    and ``planner.resolution_m``. Obstacles (and the faces of the flight volume) are inflated by
    ``inflation_m`` = drone collision radius (0.06 m) + ``mpc.safety_radius_m`` / 2 + h sqrt(3) / 2
    (h = resolution). The last term is the grid's discretisation error (see the grid docstring): with
    it, every point of an answered path keeps its centre at least radius + safety/2 from every obstacle
    surface, i.e. a tracking error of up to safety/2 still leaves the drone's body clear. Obstacles are
    not MPC constraints, so this margin is all that keeps drones off them.

Algorithms (the request's; "" or "default" means the scenario's ``planner.algorithm``)
    straight         the segment if it is clear on the grid, else A* (``algorithm`` says so)
    astar            26-connected A*, then line-of-sight shortening
    rrtstar          RRT* (seeded by the drone id, so answers are reproducible), then shortening
    spacetime-astar  prioritised space-time A* on one `SpaceTimePlanner` per run: each drone avoids the
                     reservations of the drones planned before it. When the scenario's algorithm is
                     spacetime-astar the scenario's drones are planned at start-up in id order (that is
                     the priority order, the same every run); their requests get those plans. Timed
                     plans assume every drone starts at t = 0, so requests that arrive after the
                     world's clock started (replans, late joiners) are answered with A*, and a failed
                     space-time search falls back to A*; ``algorithm`` says which happened.

Replies
    ``times_s`` runs from the start of the path: the planner's times for space-time plans, otherwise the
    time along the polyline at the request's ``max_speed_mps``. Statuses: ok; out_of_bounds (start or goal
    outside the bounds); goal_in_obstacle (goal within the inflated margin); no_path; timeout (planning
    budget PLANNING_BUDGET_S spent; FLEET_BUDGET_S per drone for the start-up fleet plans); bad_request
    (undecodable request, unknown algorithm, start inside an obstacle — the wire has no start_in_obstacle
    status, the log says which). A start that is merely inside the inflated margin (a drone that drifted
    close to an obstacle and replans) is moved to the nearest free cell centre, and the path starts with
    the drone's true position.
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from dataclasses import dataclass, replace

import numpy as np

from agents.planning import OccupancyGrid, PlanResult, SpaceTimePlanner, astar, path_length_m, rrt_star, shorten
from swarm.core.choices import PathStatus, PlannerAlgorithm, Role
from swarm.core.scenario import Scenario, load_scenario
from swarm.core.vehicle import CF2X
from swarm.protocol import keys, wire
from swarm.shell.process import ProcessShell, service_parser
from swarm.shell.runtime import OncePerKind

log = logging.getLogger(Role.PLANNER)

PLANNING_BUDGET_S = 4.0  # per request and per search; the agents wait longer than this for a reply
FLEET_BUDGET_S = 10.0  # per drone for the start-up space-time fleet plans (nobody waits on a query then)
RRT_MAX_ITERATIONS = 5000
RRT_EXTRA_ITERATIONS = 1500  # after the first solution: enough rewiring to straighten it, bounded time
RRT_STEP_M = 0.3
SPACETIME_MAX_STEPS = wire.MAX_WAYPOINTS - 2  # a timed path has one waypoint per step: it must fit a reply


def inflation_m(scenario: Scenario) -> float:
    """Obstacle inflation (m): drone collision radius + safety radius / 2 + the grid's h sqrt(3) / 2."""
    h = scenario.planner.resolution_m
    return CF2X.collision_radius_m + 0.5 * scenario.mpc.safety_radius_m + 0.5 * math.sqrt(3.0) * h


def spacetime_dt_s(scenario: Scenario) -> float:
    """Time per space-time move: sqrt(3) h / v_max, so even a space-diagonal move keeps to max_speed_mps."""
    return math.sqrt(3.0) * scenario.planner.resolution_m / scenario.planner.max_speed_mps


def spacetime_safety_radius_m(scenario: Scenario) -> float:
    """Reservation radius R of the space-time planner.

    The planner proves sqrt(R^2 - 3/2 h^2) between drones at equal times, less up to h sqrt(3)/2 for
    exact (off-centre) start and goal points; R is chosen so that this is the MPC's safety radius.
    """
    h = scenario.planner.resolution_m
    return math.sqrt(scenario.mpc.safety_radius_m ** 2 + 1.5 * h * h) + 0.5 * math.sqrt(3.0) * h


def build_grid(scenario: Scenario) -> OccupancyGrid:
    """The run's inflated occupancy grid (walls, floor and ceiling inflated too)."""
    world = scenario.world
    return OccupancyGrid.from_obstacles(world.bounds, world.obstacles, scenario.planner.resolution_m,
                                        inflation_m(scenario))


def times_along(waypoints_m: np.ndarray, speed_mps: float) -> np.ndarray:
    """Arrival time (W,) at each waypoint flying the polyline at a constant speed_mps from t = 0."""
    if len(waypoints_m) == 0:
        return np.zeros(0)
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(waypoints_m, axis=0), axis=1))] / speed_mps


def error_reply(request_id: int, status: str, algorithm: str = "", planning_ms: float = 0.0) -> wire.PathReply:
    """A reply without a path."""
    return wire.PathReply(request_id=request_id, status=status, waypoints_m=np.zeros((0, 3)), times_s=np.zeros(0),
                          planning_ms=planning_ms, algorithm=algorithm[:64])


@dataclass(frozen=True)
class Outcome:
    """What one planning call produced: a PlanResult, the algorithm that really answered, a log note."""

    result: PlanResult
    algorithm: str
    note: str = ""


class PlannerService:
    """Turns PathRequests into PathReplies on one scenario's map. Thread-safe (one request at a time)."""

    def __init__(self, scenario: Scenario, budget_s: float = PLANNING_BUDGET_S):
        self.scenario = scenario
        self.budget_s = float(budget_s)
        t0 = time.perf_counter()
        self.grid = build_grid(scenario)
        self.inflation_m = inflation_m(scenario)
        _ = self.grid.padded  # built once here rather than inside the first request's time
        self.grid_ms = (time.perf_counter() - t0) * 1e3
        self.spacetime = SpaceTimePlanner(self.grid, dt_s=spacetime_dt_s(scenario),
                                          safety_radius_m=spacetime_safety_radius_m(scenario),
                                          max_time_steps=SPACETIME_MAX_STEPS)
        # drone id -> (start planned from, goal, result) of the start-up fleet plans
        self._fleet: dict[int, tuple[np.ndarray, np.ndarray, PlanResult]] = {}
        self._clock_started = threading.Event()
        self._lock = threading.Lock()
        log.info("grid %s cells of %.3f m, %.1f %% occupied, obstacles inflated by %.3f m, built in %.0f ms",
                 self.grid.shape, self.grid.resolution_m, 100.0 * self.grid.occupancy.mean(), self.inflation_m,
                 self.grid_ms)

    # ---- run state ---------------------------------------------------------------------------------

    def mark_clock_started(self) -> None:
        """The world's clock runs: timed plans from t = 0 no longer fit (later requests get A*)."""
        self._clock_started.set()

    def prepare_fleet(self) -> None:
        """Plan the scenario's drones in id order on the space-time planner (if it is the scenario's)."""
        if self.scenario.planner.algorithm != PlannerAlgorithm.SPACETIME_ASTAR:
            return
        with self._lock:
            for spec in sorted(self.scenario.drones, key=lambda d: d.id):
                start, goal = np.array(spec.start, float), np.array(spec.goal, float)
                free_start = self._free_start(start) if self.grid.contains(start) else None
                plan_start = start if free_start is None else free_start
                result = self.spacetime.plan(spec.id, plan_start, goal, max(self.budget_s, FLEET_BUDGET_S))
                self._fleet[spec.id] = (plan_start, goal, result)
                log.info("fleet plan drone %d: %s, %d steps, %.1f ms", spec.id, result.status,
                         max(len(result.waypoints_m) - 1, 0), result.planning_ms)

    # ---- requests ----------------------------------------------------------------------------------

    def answer(self, req: wire.PathRequest) -> wire.PathReply:
        """Plan for one request; never raises for a bad request (the reply says what was wrong)."""
        with self._lock:
            t0 = time.perf_counter()
            reply, note = self._answer_locked(req)
            elapsed_ms = (time.perf_counter() - t0) * 1e3
        log_reply(req, reply, note, elapsed_ms)
        return reply

    def _answer_locked(self, req: wire.PathRequest) -> tuple[wire.PathReply, str]:
        algorithm = self.scenario.planner.algorithm if req.algorithm in ("", "default") else req.algorithm
        if algorithm not in set(PlannerAlgorithm):
            return error_reply(req.request_id, PathStatus.BAD_REQUEST, algorithm), f"unknown algorithm {algorithm!r}"
        start, goal = np.asarray(req.start_m, float), np.asarray(req.goal_m, float)
        status, plan_start, note = self._check_endpoints(start, goal)
        if status is not None:
            return error_reply(req.request_id, status, algorithm), note
        outcome = self._plan(algorithm, req.drone_id, plan_start, goal)
        note = "; ".join(n for n in (note, outcome.note) if n)
        if not outcome.result.ok:
            return error_reply(req.request_id, outcome.result.status, outcome.algorithm,
                               outcome.result.planning_ms), note
        speed = req.max_speed_mps if req.max_speed_mps > 0 else self.scenario.planner.max_speed_mps
        waypoints, times = self._timed_waypoints(outcome.result, start, plan_start, speed)
        return wire.PathReply(request_id=req.request_id, status=PathStatus.OK, waypoints_m=waypoints, times_s=times,
                              planning_ms=outcome.result.planning_ms, algorithm=outcome.algorithm[:64]), note

    def _check_endpoints(self, start: np.ndarray, goal: np.ndarray) -> tuple[str | None, np.ndarray, str]:
        """(error status or None, the start to plan from, log note)."""
        grid = self.grid
        if not (grid.contains(start) and grid.contains(goal)):
            which = "start" if not grid.contains(start) else "goal"
            return PathStatus.OUT_OF_BOUNDS, start, f"{which} outside the bounds"
        if not grid.free_point(goal):
            return PathStatus.GOAL_IN_OBSTACLE, start, f"goal within {self.inflation_m:.3f} m of an obstacle or a wall"
        if any(ob.contains(tuple(start)) for ob in self.scenario.world.obstacles):
            return PathStatus.BAD_REQUEST, start, "start_in_obstacle: the start lies inside an obstacle"
        plan_start = self._free_start(start)
        if plan_start is None:
            return PathStatus.BAD_REQUEST, start, "start_in_obstacle: no free cell near the start"
        moved = float(np.linalg.norm(plan_start - start))
        return None, plan_start, (f"start inside the margin: planning from the free cell {moved:.3f} m away"
                                  if moved > 0 else "")

    def _free_start(self, start: np.ndarray) -> np.ndarray | None:
        """The start if its cell is free, else the nearest free centre within the inflation (+ one cell)."""
        return self.grid.nearest_free(start, self.inflation_m + self.grid.resolution_m)

    def _timed_waypoints(self, result: PlanResult, start: np.ndarray, plan_start: np.ndarray,
                         speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """Waypoints (W, 3) from the true start and their times (W,) from the start of the path."""
        waypoints = np.asarray(result.waypoints_m, float)
        times = times_along(waypoints, speed_mps) if result.times_s is None else np.asarray(result.times_s, float)
        if np.linalg.norm(plan_start - start) > 0:
            lead_s = float(np.linalg.norm(plan_start - start)) / speed_mps
            waypoints, times = np.vstack([start, waypoints]), np.r_[0.0, times + lead_s]
        return waypoints, times

    # ---- planners ----------------------------------------------------------------------------------

    def _plan(self, algorithm: str, drone_id: int, start: np.ndarray, goal: np.ndarray) -> Outcome:
        if algorithm == PlannerAlgorithm.STRAIGHT:
            return self._plan_straight(start, goal)
        if algorithm == PlannerAlgorithm.ASTAR:
            return self._plan_astar(start, goal)
        if algorithm == PlannerAlgorithm.RRTSTAR:
            return self._plan_rrtstar(drone_id, start, goal)
        return self._plan_spacetime(drone_id, start, goal)

    def _plan_straight(self, start: np.ndarray, goal: np.ndarray) -> Outcome:
        t0 = time.perf_counter()
        if self.grid.segment_free(start, goal):
            waypoints = np.vstack([start, goal])
            result = PlanResult(PathStatus.OK, waypoints_m=waypoints, cost_m=path_length_m(waypoints),
                                planning_ms=(time.perf_counter() - t0) * 1e3)
            return Outcome(result, PlannerAlgorithm.STRAIGHT)
        outcome = self._plan_astar(start, goal)
        return Outcome(outcome.result, "astar (straight line blocked)", "straight line blocked: A* instead")

    def _plan_astar(self, start: np.ndarray, goal: np.ndarray) -> Outcome:
        result = astar(self.grid, start, goal, time_limit_s=self.budget_s)
        return Outcome(self._shortened(result), PlannerAlgorithm.ASTAR)

    def _plan_rrtstar(self, drone_id: int, start: np.ndarray, goal: np.ndarray) -> Outcome:
        result = rrt_star(self.grid, start, goal, self.grid.bounds, rng_seed=drone_id,
                          max_iterations=RRT_MAX_ITERATIONS, time_limit_s=self.budget_s, step_m=RRT_STEP_M,
                          extra_iterations_after_solution=RRT_EXTRA_ITERATIONS)
        return Outcome(self._shortened(result), PlannerAlgorithm.RRTSTAR, f"{result.expansions} iterations")

    def _shortened(self, result: PlanResult) -> PlanResult:
        """Line-of-sight shortening of an untimed result; its time is added to planning_ms."""
        if not result.ok:
            return result
        t0 = time.perf_counter()
        waypoints = shorten(self.grid, result.waypoints_m)
        return replace(result, waypoints_m=waypoints, cost_m=path_length_m(waypoints),
                       planning_ms=result.planning_ms + (time.perf_counter() - t0) * 1e3)

    def _plan_spacetime(self, drone_id: int, start: np.ndarray, goal: np.ndarray) -> Outcome:
        if self._clock_started.is_set():
            outcome = self._plan_astar(start, goal)
            return Outcome(outcome.result, "astar (clock running: no timed plan)",
                           "the clock already runs: timed plans start at t = 0, A* instead")
        cached = self._fleet.get(drone_id)
        if cached is not None and np.allclose(cached[0], start) and np.allclose(cached[1], goal):
            result, note = cached[2], "fleet plan made at start-up"
        else:
            self._fleet.pop(drone_id, None)
            result, note = self.spacetime.plan(drone_id, start, goal, self.budget_s), ""
        if result.ok:
            return Outcome(result, PlannerAlgorithm.SPACETIME_ASTAR, note)
        fallback = self._plan_astar(start, goal)
        return Outcome(fallback.result, f"astar (spacetime-astar {result.status})",
                       f"space-time search: {result.status}, A* instead")


def log_reply(req: wire.PathRequest, reply: wire.PathReply, note: str, elapsed_ms: float) -> None:
    """One log line per request."""
    waypoints = reply.waypoints_m
    duration_s = float(reply.times_s[-1]) if len(reply.times_s) else 0.0
    level = logging.INFO if reply.status == PathStatus.OK else logging.WARNING
    log.log(level, "drone %d request %d (%s): %s via %s, %d waypoints, %.2f m, %.2f s, planning %.1f ms "
            "(answer %.1f ms)%s", req.drone_id, req.request_id, req.algorithm or "default", reply.status,
            reply.algorithm or "-", len(waypoints), path_length_m(waypoints), duration_s, reply.planning_ms,
            elapsed_ms, f"; {note}" if note else "")


def main(argv: list[str] | None = None) -> int:
    args = service_parser(Role.PLANNER).parse_args(argv)
    shell = ProcessShell.from_args(Role.PLANNER, args)
    service = PlannerService(load_scenario(str(shell.run_dir.scenario), allow_no_drones=True))
    service.prepare_fleet()
    rejected = OncePerKind(log, "control message")

    def handle(_key: str, payload: bytes) -> bytes:
        try:
            req = wire.PathRequest.unpack(payload)
        except wire.WireError as err:  # one line per request, as for the decodable ones
            log.warning("undecodable path request (%d bytes): bad_request; %s: %s", len(payload), err.kind, err)
            return error_reply(0, PathStatus.BAD_REQUEST).pack()
        return service.answer(req).pack()

    with shell.client_bus(args.connect) as bus:
        bus.queryable(keys.planner(args.run_id), handle)
        shell.stop_on_shutdown(bus, rejected)
        shell.serve_health(bus)
        # only "has a tick been published yet" matters: no decoding
        bus.subscribe(keys.states(args.run_id), lambda _key, _payload: service.mark_clock_started())
        token = shell.alive_token(bus)
        shell.stop.wait()
        token.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
