"""RRT* (Karaman & Frazzoli) in the continuous workspace, collision checks through a grid.

World frame, metres. Nodes live in preallocated numpy arrays (positions (N, 3), cost-to-come (N,),
parent (N,)); nearest / near queries are vectorised distance computations over the filled prefix.
Rewiring lowers a node's cost and the same amount is subtracted from every descendant (children
lists are kept), so the invariant ``cost[i] == cost[parent[i]] + |x_i - x_parent|`` holds at all
times; `RRTStar.cost_errors` measures it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from agents.planning.astar import START_IN_OBSTACLE, PlanResult, _elapsed_ms
from agents.planning.grid import OccupancyGrid
from swarm.core.choices import PathStatus


class _CallableChecker:
    """Adapts a segment_free(p, q) -> bool callable to the checker interface."""

    def __init__(self, segment_free: Callable[[np.ndarray, np.ndarray], bool]):
        self.segment_free = segment_free

    def free_point(self, p: np.ndarray) -> bool:
        return bool(self.segment_free(p, p))


def default_rewire_gamma(bounds: tuple[np.ndarray, np.ndarray], free_fraction: float = 1.0) -> float:
    """gamma of r(n) = gamma (log n / n)^(1/3), 10 % above the asymptotic-optimality threshold
    2 (1 + 1/d)^(1/d) (mu(X_free) / zeta_d)^(1/d) with d = 3 and zeta_3 the unit ball's volume."""
    lower, upper = bounds
    volume = float(np.prod(np.asarray(upper) - np.asarray(lower))) * max(free_fraction, 1e-6)
    zeta = 4.0 / 3.0 * math.pi
    return 1.1 * 2.0 * (1.0 + 1.0 / 3.0) ** (1.0 / 3.0) * (volume / zeta) ** (1.0 / 3.0)


class RRTStar:
    """One RRT* search; `run()` grows the tree and returns a PlanResult. The tree stays inspectable.

    checker: an OccupancyGrid, any object with segment_free(p, q) and free_point(p), or a callable
    segment_free(p, q). bounds: (lower (3,), upper (3,)) sampling box in metres (the real workspace).
    rewire_radius_m: fixed near-radius; None -> gamma (log n / n)^(1/3) clipped to
    [step_m, 3 step_m] (never below the steering step, so the steered-from node is always "near";
    capped so early, sparse trees do not check every node). extra_iterations_after_solution: None
    keeps improving until the budget is spent; an integer returns that many iterations after the
    first solution.
    """

    def __init__(
        self,
        checker: Any,
        start_m: Any,
        goal_m: Any,
        bounds: Any,
        rng_seed: int = 0,
        max_iterations: int = 5000,
        time_limit_s: float = 2.0,
        step_m: float = 0.3,
        goal_bias: float = 0.1,
        rewire_radius_m: float | None = None,
        extra_iterations_after_solution: int | None = None,
    ):
        if callable(checker) and not hasattr(checker, "segment_free"):
            checker = _CallableChecker(checker)
        self.checker = checker
        if bounds is None:
            if not isinstance(checker, OccupancyGrid):
                raise ValueError("bounds are required unless the checker is an OccupancyGrid")
            bounds = checker.bounds
        self.lower_m = np.asarray(bounds[0], dtype=float).reshape(3)
        self.upper_m = np.asarray(bounds[1], dtype=float).reshape(3)
        if np.any(self.upper_m <= self.lower_m):
            raise ValueError("upper bounds must exceed lower bounds")
        if step_m <= 0 or not 0.0 <= goal_bias <= 1.0 or max_iterations < 0:
            raise ValueError("step_m must be > 0, goal_bias in [0, 1], max_iterations >= 0")
        self.start_m = np.asarray(start_m, dtype=float).reshape(3)
        self.goal_m = np.asarray(goal_m, dtype=float).reshape(3)
        self.rng = np.random.default_rng(rng_seed)
        self.max_iterations = int(max_iterations)
        self.time_limit_s = float(time_limit_s)
        self.step_m = float(step_m)
        self.goal_bias = float(goal_bias)
        self.rewire_radius_m = rewire_radius_m
        self.extra_iterations_after_solution = extra_iterations_after_solution
        free_fraction = 1.0
        if isinstance(checker, OccupancyGrid):
            free_fraction = 1.0 - float(checker.occupancy.mean())
        self.gamma = default_rewire_gamma((self.lower_m, self.upper_m), free_fraction)

        capacity = self.max_iterations + 1
        self.positions = np.empty((capacity, 3))
        self.cost = np.empty(capacity)
        self.parent = np.full(capacity, -1, dtype=np.int64)
        self.children: list[list[int]] = [[] for _ in range(capacity)]
        self.n_nodes = 0
        self.goal_parents: list[int] = []  # nodes with a free edge to the goal
        self.iterations = 0
        self.rewires = 0  # successful re-parentings, for diagnostics

    # ------------------------------------------------------------------ tree
    def _add(self, x: np.ndarray, parent: int, cost: float) -> int:
        i = self.n_nodes
        self.positions[i] = x
        self.cost[i] = cost
        self.parent[i] = parent
        if parent >= 0:
            self.children[parent].append(i)
        self.n_nodes += 1
        return i

    def _reparent(self, node: int, new_parent: int, new_cost: float) -> None:
        """Attach node under new_parent and push the cost change down its whole subtree."""
        self.children[int(self.parent[node])].remove(node)
        self.children[new_parent].append(node)
        self.parent[node] = new_parent
        delta = new_cost - self.cost[node]
        stack = [node]
        while stack:
            k = stack.pop()
            self.cost[k] += delta
            stack.extend(self.children[k])

    def near_radius_m(self) -> float:
        if self.rewire_radius_m is not None:
            return float(self.rewire_radius_m)
        n = max(self.n_nodes, 2)
        r = self.gamma * (math.log(n) / n) ** (1.0 / 3.0)
        return float(np.clip(r, self.step_m, 3.0 * self.step_m))

    def _goal_cost(self) -> tuple[float, int]:
        """(best cost to the goal, its parent node) over the goal-connectable nodes; (inf, -1) if none."""
        if not self.goal_parents:
            return math.inf, -1
        nodes = np.asarray(self.goal_parents)
        total = self.cost[nodes] + np.linalg.norm(self.positions[nodes] - self.goal_m, axis=1)
        best = int(np.argmin(total))
        return float(total[best]), int(nodes[best])

    def cost_errors(self) -> float:
        """max |cost[i] - cost[parent] - edge length| over the tree (0 up to float rounding)."""
        n = self.n_nodes
        if n <= 1:
            return 0.0
        idx = np.arange(1, n)
        par = self.parent[idx]
        edge = np.linalg.norm(self.positions[idx] - self.positions[par], axis=1)
        return float(np.max(np.abs(self.cost[idx] - self.cost[par] - edge)))

    def path_m(self) -> np.ndarray:
        """Best path (W, 3) start -> goal found so far, or (0, 3)."""
        _, node = self._goal_cost()
        if node < 0:
            return np.zeros((0, 3))
        chain = [node]
        while self.parent[chain[-1]] >= 0:
            chain.append(int(self.parent[chain[-1]]))
        chain.reverse()
        return np.vstack([self.positions[chain], self.goal_m])

    # ------------------------------------------------------------------ search
    def _sample(self) -> np.ndarray:
        if self.rng.random() < self.goal_bias:
            return self.goal_m.copy()
        return self.rng.uniform(self.lower_m, self.upper_m)

    def run(self) -> PlanResult:
        t0 = time.perf_counter()
        inside = lambda p: bool(np.all(p >= self.lower_m) and np.all(p <= self.upper_m))  # noqa: E731
        if not (inside(self.start_m) and inside(self.goal_m)):
            return PlanResult(PathStatus.OUT_OF_BOUNDS, planning_ms=_elapsed_ms(t0))
        if not self.checker.free_point(self.start_m):
            return PlanResult(START_IN_OBSTACLE, planning_ms=_elapsed_ms(t0))
        if not self.checker.free_point(self.goal_m):
            return PlanResult(PathStatus.GOAL_IN_OBSTACLE, planning_ms=_elapsed_ms(t0))
        seg_free = self.checker.segment_free
        if self.n_nodes == 0:
            self._add(self.start_m, -1, 0.0)
            if np.linalg.norm(self.goal_m - self.start_m) <= self.step_m and seg_free(self.start_m, self.goal_m):
                self.goal_parents.append(0)
        deadline = t0 + self.time_limit_s
        solved_at = 0 if self.goal_parents else None
        timed_out = False
        while self.iterations < self.max_iterations:
            if time.perf_counter() > deadline:
                timed_out = True
                break
            if (
                solved_at is not None
                and self.extra_iterations_after_solution is not None
                and self.iterations - solved_at >= self.extra_iterations_after_solution
            ):
                break
            self.iterations += 1
            self._extend(self._sample(), seg_free)
            if solved_at is None and self.goal_parents:
                solved_at = self.iterations
        best_cost, _ = self._goal_cost()
        if math.isinf(best_cost):
            status = PathStatus.TIMEOUT if timed_out else PathStatus.NO_PATH
            return PlanResult(status, expansions=self.iterations, planning_ms=_elapsed_ms(t0))
        return PlanResult(
            PathStatus.OK, waypoints_m=self.path_m(), cost_m=best_cost, expansions=self.iterations, planning_ms=_elapsed_ms(t0)
        )

    def _extend(self, sample: np.ndarray, seg_free) -> None:
        n = self.n_nodes
        pos = self.positions[:n]
        d2 = np.einsum("ij,ij->i", pos - sample, pos - sample)
        nearest = int(np.argmin(d2))
        dist = math.sqrt(float(d2[nearest]))
        if dist < 1e-9:
            return
        x_near = pos[nearest]
        x_new = sample if dist <= self.step_m else x_near + (sample - x_near) * (self.step_m / dist)
        if not self.checker.free_point(x_new):
            return
        radius = self.near_radius_m()
        diff = pos - x_new
        dn = np.sqrt(np.einsum("ij,ij->i", diff, diff))
        near = np.flatnonzero(dn <= radius)
        # Choose the parent: cheapest cost-through first, the first collision-free edge wins.
        through = self.cost[near] + dn[near]
        order = np.argsort(through, kind="stable")
        parent = -1
        for o in order:
            cand = int(near[o])
            if seg_free(pos[cand], x_new):
                parent, new_cost = cand, float(through[o])
                break
        if parent < 0:
            return
        new = self._add(x_new, parent, new_cost)
        # Rewire: near nodes that get cheaper through the new node (strictly, so no cycles form:
        # a descendant of `cand` costs more than cand and can never become its parent this way).
        improved = near[new_cost + dn[near] < self.cost[near] - 1e-12]
        for cand in improved:
            cand = int(cand)
            if cand == parent:
                continue
            cand_cost = new_cost + float(dn[cand])
            if cand_cost < self.cost[cand] - 1e-12 and seg_free(x_new, self.positions[cand]):
                self._reparent(cand, new, cand_cost)
                self.rewires += 1
        d_goal = float(np.linalg.norm(self.goal_m - x_new))
        if d_goal <= self.step_m and seg_free(x_new, self.goal_m):
            self.goal_parents.append(new)


def rrt_star(
    grid_or_checker: Any,
    start_m: Any,
    goal_m: Any,
    bounds: Any,
    rng_seed: int = 0,
    max_iterations: int = 5000,
    time_limit_s: float = 2.0,
    step_m: float = 0.3,
    goal_bias: float = 0.1,
    rewire_radius_m: float | None = None,
    extra_iterations_after_solution: int | None = None,
) -> PlanResult:
    """RRT* from start_m to goal_m (3,) metres, sampling uniformly in bounds = (lower (3,), upper (3,)).

    Returns "ok" with the best path found when the budget (iterations or time) ends, "no_path" when
    the iterations ran out without reaching the goal, "timeout" when the time did. See `RRTStar`.
    """
    return RRTStar(
        grid_or_checker,
        start_m,
        goal_m,
        bounds,
        rng_seed=rng_seed,
        max_iterations=max_iterations,
        time_limit_s=time_limit_s,
        step_m=step_m,
        goal_bias=goal_bias,
        rewire_radius_m=rewire_radius_m,
        extra_iterations_after_solution=extra_iterations_after_solution,
    ).run()
