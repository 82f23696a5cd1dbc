"""Infinite-horizon LQR of the discrete hover model: the MPC's terminal cost, and the gain of every hover-hold."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # scenario/schema.py takes the paper's weights from here: the services need no scipy for them
    from swarm.core.vehicle import LinearModel

# The paper's weights (eq. 17): positions 150, all other states 8; every input 10.
PAPER_Q_POSITION, PAPER_Q_OTHER, PAPER_R_INPUT = 150.0, 8.0, 10.0
PAPER_Q_DIAG = np.array([PAPER_Q_POSITION] * 3 + [PAPER_Q_OTHER] * 9)
PAPER_R_DIAG = np.array([PAPER_R_INPUT] * 4)


@dataclass(frozen=True)
class Lqr:
    """u = -K x minimises sum x'Qx + u'Ru; V(x) = x'Px is the cost-to-go (x, u in deviation coords)."""

    k: np.ndarray  # (4, 12)
    p: np.ndarray  # (12, 12)
    q: np.ndarray
    r: np.ndarray

    @classmethod
    def from_model(cls, model: LinearModel, q: np.ndarray, r: np.ndarray) -> Lqr:
        from scipy.linalg import solve_discrete_are  # (0.3 s to import; see TYPE_CHECKING above)

        q = np.diag(q) if np.ndim(q) == 1 else np.asarray(q, float)
        r = np.diag(r) if np.ndim(r) == 1 else np.asarray(r, float)
        p = solve_discrete_are(model.a, model.b, q, r)
        k = np.linalg.solve(r + model.b.T @ p @ model.b, model.b.T @ p @ model.a)
        return cls(k=k, p=0.5 * (p + p.T), q=q, r=r)

    def closed_loop(self, model: LinearModel) -> np.ndarray:
        return model.a - model.b @ self.k
