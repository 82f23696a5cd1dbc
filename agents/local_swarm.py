"""Several pilots flying the nonlinear numpy plant in one process, sharing plans directly (no bus).

Used by the tests of the control core and by `swarm bench mpc` to produce realistic QP sequences.
Each tick every pilot sees the others' states of this tick and their plans of the previous tick,
which is what the distributed system delivers in lockstep.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents.model import POS, VEL, NonlinearQuadrotor
from agents.pilot import Pilot, PilotConfig, PilotStep
from agents.planes import NeighbourTrack


@dataclass
class LocalRun:
    positions_m: np.ndarray  # (T+1, n, 3)
    min_separation_m: float
    steps: list[list[PilotStep]] = field(default_factory=list)  # kept only when asked
    solve_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (T, n)
    failures: int = 0
    statuses: dict = field(default_factory=dict)

    def reached(self, goals_m: np.ndarray, tol_m: float = 0.1) -> np.ndarray:
        return np.linalg.norm(self.positions_m[-1] - goals_m, axis=1) <= tol_m


def circle_swap_points(n: int, radius_m: float = 1.0, height_m: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    angles = 2 * np.pi * np.arange(n) / n
    starts = np.c_[radius_m * np.cos(angles), radius_m * np.sin(angles), np.full(n, height_m)]
    return starts, np.c_[-starts[:, :2], starts[:, 2]]


def fly(
    starts_m: np.ndarray,
    goals_m: np.ndarray,
    config: PilotConfig = PilotConfig(),
    seconds: float = 15.0,
    plant: NonlinearQuadrotor | None = None,
    keep_steps: bool = False,
    on_step=None,
) -> LocalRun:
    """Fly every drone from its start to its goal; returns trajectories and solver statistics.

    on_step(tick, drone_index, pilot, step, state) is called after each solve (for benchmarks).
    """
    n = len(starts_m)
    plant = plant or NonlinearQuadrotor()
    pilots = [Pilot(i, starts_m[i], goals_m[i], config) for i in range(n)]
    states = np.zeros((n, 12))
    states[:, POS] = starts_m
    ticks = int(round(seconds / config.dt_s))
    positions = np.zeros((ticks + 1, n, 3))
    positions[0] = starts_m
    solve_ms = np.zeros((ticks, n))
    plans: list[tuple[int, np.ndarray] | None] = [None] * n
    run = LocalRun(positions_m=positions, min_separation_m=np.inf)
    run.min_separation_m = _min_separation(starts_m)
    for tick in range(ticks):
        outs = []
        for i, pilot in enumerate(pilots):
            neighbours = [
                NeighbourTrack(
                    drone_id=j,
                    position_m=states[j, POS].copy(),
                    velocity_mps=states[j, VEL].copy(),
                    state_tick=tick,
                    plan_positions_m=None if plans[j] is None else plans[j][1],
                    plan_tick=-10 if plans[j] is None else plans[j][0],
                )
                for j in range(n)
                if j != i
            ]
            step = pilot.step(tick, states[i], neighbours)
            outs.append(step)
            solve_ms[tick, i] = step.result.solve_ms
            run.statuses[step.result.status] = run.statuses.get(step.result.status, 0) + 1
            run.failures += not step.result.ok
            if on_step is not None:
                on_step(tick, i, pilot, step, states[i].copy())
        for i, step in enumerate(outs):
            plans[i] = (tick, step.result.states[:, POS].copy())
            states[i] = plant.step(states[i], step.result.wrench, config.dt_s)
        positions[tick + 1] = states[:, POS]
        run.min_separation_m = min(run.min_separation_m, _min_separation(states[:, POS]))
        if keep_steps:
            run.steps.append(outs)
    run.solve_ms = solve_ms
    return run


def _min_separation(points: np.ndarray) -> float:
    if len(points) < 2:
        return float("inf")
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    return float(d[np.triu_indices(len(points), 1)].min())
