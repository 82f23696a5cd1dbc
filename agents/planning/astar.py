"""Grid A* (26-connected, Euclidean edge costs) and line-of-sight path shortening.

Everything is in the world frame, metres. The search runs over the grid's padded flat view
(`OccupancyGrid.padded`) with plain Python lists: for one expansion of 26 neighbours, list and
bytearray indexing is several times faster than issuing numpy calls.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agents.planning.grid import OccupancyGrid, OutOfBounds
from swarm.core.choices import PathStatus

# the planners' results: every path status but the service's own bad_request
START_IN_OBSTACLE = PathStatus.START_IN_OBSTACLE
STATUSES = tuple(s for s in PathStatus if s is not PathStatus.BAD_REQUEST)


@dataclass(frozen=True)
class PlanResult:
    """Outcome of a planner call.

    status: one of STATUSES; waypoints_m: (W, 3) world-frame path from the exact start to the exact goal
    ((0, 3) unless status == "ok"); cost_m: path length (m) of waypoints_m (inf on failure);
    expansions: search effort (A*: nodes expanded; RRT*: iterations); planning_ms: wall time;
    times_s: (W,) arrival time of each waypoint for timed (space-time) paths, None for the others.
    """

    status: str
    waypoints_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cost_m: float = math.inf
    expansions: int = 0
    planning_ms: float = 0.0
    times_s: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        return self.status == PathStatus.OK


def path_length_m(waypoints_m: np.ndarray) -> float:
    """Polyline length (m) of waypoints (W, 3)."""
    pts = np.asarray(waypoints_m, dtype=float)
    if len(pts) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def _drop_repeats(points_m: np.ndarray) -> np.ndarray:
    """Remove consecutive duplicate points (the exact start may coincide with its cell centre)."""
    keep = np.r_[True, np.linalg.norm(np.diff(points_m, axis=0), axis=1) > 1e-12]
    return points_m[keep]


def check_endpoints(grid: OccupancyGrid, start_m: Any, goal_m: Any):
    """(status or None, start (3,), goal (3,), start cell, goal cell) shared by the grid planners."""
    start = np.asarray(start_m, dtype=float).reshape(3)
    goal = np.asarray(goal_m, dtype=float).reshape(3)
    try:
        s_idx = grid.index_of(start)
        g_idx = grid.index_of(goal)
    except OutOfBounds:
        return PathStatus.OUT_OF_BOUNDS, start, goal, None, None
    if grid.occupancy[s_idx]:
        return START_IN_OBSTACLE, start, goal, s_idx, g_idx
    if grid.occupancy[g_idx]:
        return PathStatus.GOAL_IN_OBSTACLE, start, goal, s_idx, g_idx
    return None, start, goal, s_idx, g_idx


def _elapsed_ms(t0: float) -> float:
    return (time.perf_counter() - t0) * 1e3


def astar(
    grid: OccupancyGrid,
    start_m: Any,
    goal_m: Any,
    max_expansions: int = 2_000_000,
    time_limit_s: float = 5.0,
) -> PlanResult:
    """Shortest 26-connected grid path between the cells of start_m and goal_m (3,) metres.

    Edge cost is the Euclidean length of the move (1, sqrt 2, sqrt 3 cells); the heuristic is the
    Euclidean distance to the goal cell, which is admissible and consistent (triangle inequality), so
    a cell is final when first popped and the closed set is exact. Stale heap entries are skipped
    (lazy deletion). The returned waypoints are [exact start, cell centres..., exact goal]; the raw
    staircase of centres is kept (see `shorten`). Budget exhaustion (expansions or time) -> "timeout".
    """
    t0 = time.perf_counter()
    status, start, goal, s_idx, g_idx = check_endpoints(grid, start_m, goal_m)
    if status is not None:
        return PlanResult(status, planning_ms=_elapsed_ms(t0))
    pg = grid.padded
    s, g = pg.flat(s_idx), pg.flat(g_idx)
    blocked, ci, cj, ck, moves = pg.blocked, pg.ci, pg.cj, pg.ck, pg.moves26
    gi, gj, gk = g_idx
    sqrt = math.sqrt
    inf = math.inf
    cost = [inf] * pg.size  # cost-so-far in cells
    closed = bytearray(pg.size)
    parent: dict[int, int] = {}
    cost[s] = 0.0
    # Entries (f, -g, node): among equal f prefer the deeper node, which is nearer the goal.
    heap = [(sqrt((ci[s] - gi) ** 2 + (cj[s] - gj) ** 2 + (ck[s] - gk) ** 2), -0.0, s)]
    expansions = 0
    deadline = t0 + time_limit_s
    found = False
    while heap:
        _, neg_g, n = heapq.heappop(heap)
        if closed[n]:
            continue
        closed[n] = 1
        if n == g:
            found = True
            break
        expansions += 1
        if expansions >= max_expansions or ((expansions & 1023) == 0 and time.perf_counter() > deadline):
            return PlanResult(PathStatus.TIMEOUT, expansions=expansions, planning_ms=_elapsed_ms(t0))
        g_n = -neg_g
        for off, w in moves:
            m = n + off
            if blocked[m] or closed[m]:
                continue
            g_m = g_n + w
            if g_m < cost[m]:
                cost[m] = g_m
                parent[m] = n
                di, dj, dk = ci[m] - gi, cj[m] - gj, ck[m] - gk
                heapq.heappush(heap, (g_m + sqrt(di * di + dj * dj + dk * dk), -g_m, m))
    if not found:
        return PlanResult(PathStatus.NO_PATH, expansions=expansions, planning_ms=_elapsed_ms(t0))
    cells = [g]
    while cells[-1] != s:
        cells.append(parent[cells[-1]])
    cells.reverse()
    idx = np.array([pg.unflat(c) for c in cells])
    waypoints = _drop_repeats(np.vstack([start, grid.points_of(idx), goal]))
    return PlanResult(
        PathStatus.OK,
        waypoints_m=waypoints,
        cost_m=path_length_m(waypoints),
        expansions=expansions,
        planning_ms=_elapsed_ms(t0),
    )


def shorten(grid: OccupancyGrid, waypoints_m: np.ndarray) -> np.ndarray:
    """Line-of-sight pruning of a path (W, 3) -> (W', 3), W' <= W, same first and last point.

    Greedy: from each kept point jump to the farthest later waypoint visible by `grid.segment_free`.
    By the triangle inequality the result is never longer than the input. If not even the next
    waypoint is visible (the input itself grazes an occupied cell) that point is kept anyway, so the
    path is still followed rather than broken.
    """
    pts = np.asarray(waypoints_m, dtype=float)
    if len(pts) <= 2:
        return pts.copy()
    kept = [0]
    i = 0
    last = len(pts) - 1
    while i < last:
        j = last
        while j > i + 1 and not grid.segment_free(pts[i], pts[j]):
            j -= 1
        kept.append(j)
        i = j
    return pts[kept]
