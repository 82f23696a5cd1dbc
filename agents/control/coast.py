"""Event-triggered solves: a tick on which the drone flies its last plan as that plan predicted, the
reference moves on as it did, and this tick's separating planes leave the plan clear, flies the plan
shifted by one tick (with the LQR's correction for the small error) instead of solving the QP again.

Why it is safe: the plan kept every plane when it was solved, and the planes are rebuilt every tick,
coasting or not; a plan that no longer keeps this tick's planes with `clearance_m` to spare is solved
again. Why it is worth it: in a process per drone the QP and its Python are most of an agent's tick,
and a drone that hovers, or cruises clear of its neighbours, gains nothing from solving it again.
At most `max_ticks` ticks in a row coast: the observer's estimate and the wakes keep moving.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core.scenario import MpcConfig
from swarm.core.vehicle import POS, VEL

_RUN_DEFAULTS = MpcConfig()  # a scenario's [mpc] defaults: the library's too


@dataclass(frozen=True)
class CoastSettings:
    """When a pilot flies its last plan on instead of solving again (agents.control.coast)."""

    max_ticks: int = _RUN_DEFAULTS.coast_ticks
    """Ticks in a row flown on the last plan without a solve; 0: solve every tick."""
    position_m: float = 0.005
    """The drone's position may differ from the plan's prediction for this tick by at most this (per axis)."""
    velocity_mps: float = 0.02
    """... and its velocity by at most this (per axis)."""
    reference_m: float = 0.002
    """The reference window may differ from the last one, moved on by a tick, by at most this (per axis)."""
    # two drones closing at their top speed (1 m/s each) come 8 cm nearer in a tick at 24 Hz: a neighbour
    # that leaves its relayed plan can take that much before the next tick's planes see it (with 2 cm, 64
    # drones through one point came to 0.170 m, against 0.193 m solving every tick)
    clearance_m: float = 0.08
    """Every active plane of this tick keeps the shifted plan at least this far on its own side."""
    arrival_m: float = 0.005
    """The shifted plan must end within this of the reference's last stage (per axis): a plan that does not
    arrive is one the solver had not finished with (OSQP stops early near its warm start; coasted on,
    such plans kept a heavy drone 8 mm off its goal)."""

    def __post_init__(self):
        if self.max_ticks < 0:
            raise ValueError(f"coast max_ticks must be >= 0, got {self.max_ticks}")
        for name in ("position_m", "velocity_mps", "reference_m", "clearance_m", "arrival_m"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"coast {name} must be >= 0, got {getattr(self, name)}")


def on_plan(predicted_state: np.ndarray, state: np.ndarray, settings: CoastSettings) -> bool:
    """Whether the drone (12,) is where its plan predicted (12,) for this tick, within the tolerances."""
    return bool(np.abs(state[POS] - predicted_state[POS]).max() <= settings.position_m
                and np.abs(state[VEL] - predicted_state[VEL]).max() <= settings.velocity_mps)


def reference_moved_on(previous_m: np.ndarray, window_m: np.ndarray, settings: CoastSettings) -> bool:
    """Whether this tick's reference window (N+1, 3) is the last one (N+1, 3) moved on by one tick: its
    stages 0..N-1 are the last one's 1..N (the tracker did not hold back, no new path came)."""
    return bool(np.abs(window_m[:-1] - previous_m[1:]).max() <= settings.reference_m)


def plan_arrives(plan_m: np.ndarray, window_m: np.ndarray, settings: CoastSettings) -> bool:
    """Whether the plan's positions (N+1, 3) start and end where the reference window (N+1, 3) does,
    within arrival_m: the drone tracks its reference, and its plan is finished with it."""
    return bool(np.abs(plan_m[-1] - window_m[-1]).max() <= settings.arrival_m
                and np.abs(plan_m[0] - window_m[0]).max() <= settings.arrival_m)


def planes_clear(coefficients: np.ndarray, offsets: np.ndarray, active: np.ndarray, positions_m: np.ndarray,
                 clearance_m: float) -> bool:
    """Whether positions (N, 3) of stages 1..N keep every active plane a . p >= b (coefficients (N, K, 3),
    offsets and active (N, K)) with clearance_m to spare."""
    if not active.any():
        return True
    reach = np.einsum("nkd,nd->nk", coefficients, positions_m)
    return bool(np.all(reach[active] - offsets[active] >= clearance_m))
