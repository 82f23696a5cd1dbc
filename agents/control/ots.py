"""Optimal target selection (paper eq. 21): the steady state (x_s, du_s) whose output is closest to y_ref.

    min  (C x - y)ᵀ W (C x - y) + eps (|x_free|² + |du|²)   (x_free: the part of x that C does not see)
    s.t. (I - A) x - B du = d          (steady state; d: estimated constant disturbance per step)
         x_lo <= x <= x_hi,  u_lo <= M du <= u_hi

The problem is a small QP. When no bound is active its solution is affine in (y, d), so that map is
computed once from the KKT system and used directly; the QP is solved (OSQP, built once) only for
references whose unconstrained target would break a bound, e.g. a position outside the workspace.
"""

from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from swarm.core.vehicle import N_INPUTS, N_STATES, LinearModel


class TargetSelector:
    """Optimal target selection: the steady state and input whose output is nearest a position reference."""

    def __init__(
        self,
        model: LinearModel,
        c: np.ndarray,
        x_lower: np.ndarray,
        x_upper: np.ndarray,
        input_lower: np.ndarray,
        input_upper: np.ndarray,
        output_weight: float = 1.0,
        regularisation: float = 1e-6,
    ):
        """c: (p, 12) output matrix; x bounds (12,); input bounds (r,) on the model's limited inputs
        G du (model.input_matrix: per-motor thrust deviations, or the attitude setpoints)."""
        self.c = np.asarray(c, float)
        p_out = self.c.shape[0]
        n, m = N_STATES, N_INPUTS
        self.x_lower, self.x_upper = np.asarray(x_lower, float), np.asarray(x_upper, float)
        mix = model.input_matrix
        self.mix = mix
        self.input_lower, self.input_upper = np.asarray(input_lower, float), np.asarray(input_upper, float)

        hess = np.zeros((n + m, n + m))
        hess[:n, :n] = output_weight * self.c.T @ self.c
        # regularise only what the outputs leave free (yaw, inputs), so outputs are not biased
        hess[:n, :n] += regularisation * (np.eye(n) - np.linalg.pinv(self.c) @ self.c)
        hess[n:, n:] += regularisation * np.eye(m)
        eq = np.hstack([np.eye(n) - model.a, -model.b])  # (12, 16)
        # KKT: [H Eᵀ; E 0] [z; λ] = [Cᵀ W y; d]
        kkt = np.block([[hess, eq.T], [eq, np.zeros((n, n))]])
        rhs_y = np.vstack([output_weight * self.c.T, np.zeros((m + n, p_out))])
        rhs_d = np.vstack([np.zeros((n + m, n)), np.eye(n)])
        sol = np.linalg.lstsq(kkt, np.hstack([rhs_y, rhs_d]), rcond=None)[0]
        self.map_y = sol[: n + m, :p_out]  # z = map_y y + map_d d
        self.map_d = sol[: n + m, p_out:]

        a_qp = sp.vstack(
            [
                sp.csc_matrix(eq),
                sp.hstack([sp.eye(n), sp.csc_matrix((n, m))]),
                sp.hstack([sp.csc_matrix((m, n)), sp.csc_matrix(mix)]),
            ],
            format="csc",
        )
        self._p_qp = sp.triu(sp.csc_matrix(hess), format="csc")
        self._w = output_weight
        self._lower = np.concatenate([np.zeros(n), self.x_lower, self.input_lower])
        self._upper = np.concatenate([np.zeros(n), self.x_upper, self.input_upper])
        self._qp = osqp.OSQP()
        self._qp.setup(self._p_qp, np.zeros(n + m), a_qp, self._lower, self._upper,
                       eps_abs=1e-6, eps_rel=1e-6, polishing=True, verbose=False, max_iter=4000)
        self.qp_solves = 0
        self.qp_failures = 0

    def _feasible(self, z: np.ndarray) -> np.ndarray:
        """(M,) whether each row of z (M, 16) satisfies the bounds."""
        x, du = z[:, :N_STATES], z[:, N_STATES:]
        limited = du @ self.mix.T
        tol = 1e-9
        return (
            np.all(x >= self.x_lower - tol, axis=1)
            & np.all(x <= self.x_upper + tol, axis=1)
            & np.all(limited >= self.input_lower - tol, axis=1)
            & np.all(limited <= self.input_upper + tol, axis=1)
        )

    def select(self, y_ref: np.ndarray, disturbance: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """y_ref: (M, p) output references. Returns x_s (M, 12) and du_s (M, 4)."""
        y_ref = np.atleast_2d(np.asarray(y_ref, float))
        z = y_ref @ self.map_y.T
        if disturbance is not None:
            z += (self.map_d @ disturbance)[None, :]
        bad = ~self._feasible(z)
        for i in np.nonzero(bad)[0]:
            z[i] = self._solve_qp(y_ref[i], disturbance, fallback=z[i])
        return z[:, :N_STATES], z[:, N_STATES:]

    def _solve_qp(self, y: np.ndarray, disturbance: np.ndarray | None, fallback: np.ndarray) -> np.ndarray:
        n = N_STATES
        d = np.zeros(n) if disturbance is None else disturbance
        lower, upper = self._lower.copy(), self._upper.copy()
        lower[:n] = d
        upper[:n] = d
        q = np.concatenate([-self._w * self.c.T @ y, np.zeros(N_INPUTS)])
        self._qp.update(q=q, l=lower, u=upper)
        res = self._qp.solve(raise_error=False)
        self.qp_solves += 1
        if str(res.info.status) != "solved" or res.x is None or not np.isfinite(res.x).all():
            self.qp_failures += 1
            # no admissible steady state (e.g. a disturbance larger than the motors can hold): clip
            out = fallback.copy()
            out[:n] = np.clip(out[:n], self.x_lower, self.x_upper)
            return out
        return res.x
