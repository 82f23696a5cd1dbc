"""Several pilots flying the nonlinear numpy plant in one process, sharing plans directly (no bus).

Used by the tests of the control core and by `swarm bench mpc` to produce realistic QP sequences.
Each tick every pilot sees the others' states of this tick and their plans of the previous tick,
which is what the distributed system delivers in lockstep.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents.control.pilot import Pilot, PilotConfig, PilotStep
from agents.control.planes import NeighbourTrack
from swarm.core.command_buffer import CommandBuffer
from swarm.core.geometry import min_pairwise_distance
from swarm.core.vehicle import POS, VEL, NonlinearQuadrotor


@dataclass
class LocalRun:
    """What an in-process flight (`fly`) gives back: every drone's positions, the closest approach, solve
    times and failures."""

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


@dataclass(frozen=True)
class Link:
    """What the bus does to every command in an in-process run: it reaches the plant delay_ticks late
    (together with the trajectory the others see) or, with probability loss, never. compensate: the
    pilots are told the delay and plan for it (agents.control.delay); otherwise they plan as if there were none."""

    delay_ticks: int = 0
    loss: float = 0.0
    compensate: bool = True
    seed: int = 0


def fly(
    starts_m: np.ndarray,
    goals_m: np.ndarray,
    config: PilotConfig = PilotConfig.paper(),
    seconds: float = 15.0,
    plant: NonlinearQuadrotor | None = None,
    keep_steps: bool = False,
    on_step=None,
    link: Link = Link(),
) -> LocalRun:
    """Fly every drone from its start to its goal; returns trajectories and solver statistics.

    on_step(tick, drone_index, pilot, step, state) is called after each solve (for benchmarks).
    With a link delay the plant flies each command by the world's rule (swarm.core.command_buffer.CommandBuffer:
    its wrench, and the planned ones after it when the pilot sends them); a drone nothing covers
    keeps its last wrench (the world would bridge it closed loop).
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
    rng = np.random.default_rng(link.seed)
    in_flight: list[tuple[int, int, int, np.ndarray, np.ndarray]] = []  # arrival tick, drone, aim, rows, trajectory
    buffers = [CommandBuffer() for _ in range(n)]
    flown = np.tile(pilots[0].model.params.hover_input, (n, 1))
    assumed_delay = link.delay_ticks if link.compensate else 0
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
                    plan_positions_m=None if plan is None else plan[1],
                    plan_tick=-10 if plan is None else plan[0],
                )
                for j, plan in enumerate(plans)
                if j != i
            ]
            step = pilot.step(tick, states[i], neighbours, assumed_delay)
            outs.append(step)
            solve_ms[tick, i] = step.result.solve_ms
            run.statuses[step.result.status] = run.statuses.get(step.result.status, 0) + 1
            run.failures += not step.result.ok
            if on_step is not None:
                on_step(tick, i, pilot, step, states[i].copy())
        if link == Link():  # the direct path: every command flown at once
            for i, step in enumerate(outs):
                plans[i] = (tick, step.result.states[:, POS].copy())
                states[i] = plant.step(states[i], step.result.wrench, config.dt_s)
        else:
            hover = pilots[0].model.params.hover_input
            for i, step in enumerate(outs):
                if rng.random() >= link.loss:
                    rows = np.vstack((step.result.wrench, hover[None, :] + step.result.inputs[1 : 1 + len(step.command_ahead)]))
                    in_flight.append((tick + link.delay_ticks, i, step.aim_tick, rows, step.trajectory_m.copy()))
            arrived = [m for m in in_flight if m[0] <= tick]
            in_flight = [m for m in in_flight if m[0] > tick]
            for _, i, aim, rows, trajectory in arrived:
                buffers[i].add(aim, rows)
                plans[i] = (aim - assumed_delay, trajectory)  # the trajectory starts at the answered tick
            for i in range(n):
                row, _ = buffers[i].row_for(tick)
                if row is not None:
                    flown[i] = row
                states[i] = plant.step(states[i], flown[i], config.dt_s)
        positions[tick + 1] = states[:, POS]
        run.min_separation_m = min(run.min_separation_m, _min_separation(states[:, POS]))
        if keep_steps:
            run.steps.append(outs)
    run.solve_ms = solve_ms
    return run


def _min_separation(points: np.ndarray) -> float:
    closest = min_pairwise_distance(points)
    return float("inf") if closest is None else closest
