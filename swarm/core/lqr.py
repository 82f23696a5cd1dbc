"""Infinite-horizon LQR of the discrete hover model: the MPC's terminal cost and its fallback law."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_discrete_are

from swarm.core.vehicle import POS, LinearModel, Mixer

# The paper's weights (eq. 17): positions 150, all other states 8; every input 10.
PAPER_Q_DIAG = np.array([150.0] * 3 + [8.0] * 9)
PAPER_R_DIAG = np.array([10.0] * 4)


@dataclass(frozen=True)
class Lqr:
    """u = -K x minimises sum x'Qx + u'Ru; V(x) = x'Px is the cost-to-go (x, u in deviation coords)."""

    k: np.ndarray  # (4, 12)
    p: np.ndarray  # (12, 12)
    q: np.ndarray
    r: np.ndarray

    @classmethod
    def from_model(cls, model: LinearModel, q: np.ndarray, r: np.ndarray) -> Lqr:
        q = np.diag(q) if np.ndim(q) == 1 else np.asarray(q, float)
        r = np.diag(r) if np.ndim(r) == 1 else np.asarray(r, float)
        p = solve_discrete_are(model.a, model.b, q, r)
        k = np.linalg.solve(r + model.b.T @ p @ model.b, model.b.T @ p @ model.a)
        return cls(k=k, p=0.5 * (p + p.T), q=q, r=r)

    def closed_loop(self, model: LinearModel) -> np.ndarray:
        return model.a - model.b @ self.k


class HoldPosition:
    """A safe command: LQR towards a fixed hover point, position error clipped, motors saturated.

    Used when a QP fails and no usable previous plan is left.
    """

    def __init__(self, lqr: Lqr, mixer: Mixer, max_position_error_m: float = 0.5):
        self.k = lqr.k
        self.mixer = mixer
        self.max_position_error_m = max_position_error_m
        self._error = np.zeros(12)

    def wrench(self, state: np.ndarray, hold_position_m: np.ndarray) -> np.ndarray:
        """(4,) absolute wrench [T, tau_x, tau_y, tau_z] within the motors' limits."""
        err = self._error
        err[:] = state
        err[POS] = np.clip(state[POS] - hold_position_m, -self.max_position_error_m, self.max_position_error_m)
        if not np.all(np.isfinite(err)):
            err[:] = 0.0
        wrench = self.mixer.params.hover_input - self.k @ err
        thrust = np.clip(self.mixer.motor_thrusts(wrench), 0.0, self.mixer.params.max_motor_thrust_n)
        return self.mixer.wrench(thrust)
