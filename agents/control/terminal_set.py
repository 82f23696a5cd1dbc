"""Terminal set and the stability conditions of the paper's Sec. IV.

The terminal set is the maximal output-admissible set (Gilbert and Tan, 1991) of the LQR closed loop
x+ = (A - B K) x: all deviations x from the target for which every future state and input
u = -K x of that loop satisfies the state and input constraints. It is built by stacking the
constraints of steps t = 0, 1, ... until those of step t+1 are implied by the rest (one LP per row),
then pruning the rows that the others imply.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core.lqr import Lqr
from swarm.core.vehicle import ANG, N_STATES, VEL, LinearModel


def linprog(*args, **kwargs):
    """scipy.optimize.linprog, imported on first use: scipy.optimize is a third of an agent's start-up
    (0.37 s of 1.2 s), and an agent flying from a cached set, or without one, never solves an LP."""
    from scipy.optimize import linprog as scipy_linprog

    return scipy_linprog(*args, **kwargs)


OUTLINE_CAP = 100.0  # a slice's outline along a direction the set does not bound is drawn this far out


class TerminalSetError(RuntimeError):
    """The construction did not converge within its iteration bound, or an LP failed."""


@dataclass(frozen=True)
class TerminalSet:
    """{x : h x <= b} in deviation coordinates x - x_target. h: (m, 12), b: (m,)."""

    h: np.ndarray
    b: np.ndarray
    steps: int  # t at which the construction converged
    rows_before_pruning: int

    def contains(self, x: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """x: (12,) or (M, 12). True where the point lies in the set."""
        x = np.atleast_2d(x)
        return np.all(x @ self.h.T <= self.b + tol, axis=1)

    def extent(self, direction: np.ndarray) -> float:
        """max dᵀx over the set (inf if unbounded along d)."""
        res = linprog(-np.asarray(direction, float), A_ub=self.h, b_ub=self.b, bounds=(None, None), method="highs")
        if res.status == 3:
            return float("inf")
        if res.status != 0:
            raise TerminalSetError(f"extent LP failed: {res.message}")
        return float(-res.fun)

    def slice_outline(self, i: int, j: int, rays: int = 96) -> np.ndarray:
        """(rays + 1, 2) the boundary of the set's slice in the plane of state axes i and j (every
        other deviation zero: hovering at the target), closed. Exact at each ray: the slice of a
        convex set around the origin is star-shaped, and along a direction d the boundary is at
        t = min over rows with h d > 0 of b / (h d) (capped at OUTLINE_CAP where unbounded)."""
        angles = np.linspace(0.0, 2.0 * np.pi, rays + 1)
        d = np.zeros((rays + 1, N_STATES))
        d[:, i], d[:, j] = np.cos(angles), np.sin(angles)
        hd = d @ self.h.T
        with np.errstate(divide="ignore"):
            t = np.where(hd > 1e-12, self.b[None, :] / hd, np.inf).min(axis=1)
        t = np.minimum(t, OUTLINE_CAP)
        return np.column_stack([np.cos(angles) * t, np.sin(angles) * t])

    def sample(self, rng: np.random.Generator, count: int) -> np.ndarray:
        """(count, 12) points of the set: random directions, random fraction of the distance to the boundary."""
        d = rng.normal(size=(count, N_STATES))
        hd = d @ self.h.T  # (count, m)
        with np.errstate(divide="ignore"):
            limits = np.where(hd > 1e-12, self.b[None, :] / hd, np.inf)
        t_max = limits.min(axis=1)
        t_max = np.where(np.isfinite(t_max), t_max, 1.0)
        return d * (rng.uniform(size=count) * t_max)[:, None]


def closed_loop_constraints(model: LinearModel, lqr: Lqr, max_speed_mps=2.0, max_angle_rad=0.5,
                            thrust_min_weights=0.5, thrust_max_weights=1.5) -> tuple[np.ndarray, np.ndarray]:
    """G x <= g: state limits and, through u = -K x, every input limit (the model's own, e.g. per-motor
    thrust, and total thrust)."""
    p = model.params
    rows, rhs = [], []
    for sl, limit in ((VEL, max_speed_mps), (ANG, max_angle_rad)):
        for i in range(sl.start, sl.stop):
            e = np.zeros(N_STATES)
            e[i] = 1.0
            rows += [e, -e]
            rhs += [limit, limit]
    limited = model.input_matrix @ (-lqr.k)  # (r, 12): each limited input (e.g. a motor's thrust) of u = -K x
    for row, lower, upper in zip(limited, model.input_lower, model.input_upper):
        rows += [row, -row]
        rhs += [upper, -lower]
    thrust = -lqr.k[0]
    rows += [thrust, -thrust]
    rhs += [(thrust_max_weights - 1.0) * p.weight_n, (1.0 - thrust_min_weights) * p.weight_n]
    return np.array(rows), np.array(rhs)


_LP_BOX = 1e6  # |x| bound of the re-solve below: far beyond any state the limits allow


def _row_max(c: np.ndarray, h: np.ndarray, b: np.ndarray) -> float:
    res = linprog(-c, A_ub=h, b_ub=b, bounds=(None, None), method="highs")
    if res.status == 3:
        return float("inf")
    if res.status == 2 and np.all(b >= 0):
        # the origin is feasible, so this is an unbounded problem HiGHS' presolve called infeasible (a set
        # open along the body rates, as the attitude interface's is): solve it in a box to tell
        boxed = linprog(-c, A_ub=h, b_ub=b, bounds=(-_LP_BOX, _LP_BOX), method="highs")
        if boxed.status == 0:
            return float("inf") if np.max(np.abs(boxed.x)) >= 0.99 * _LP_BOX else float(-boxed.fun)
        res = boxed
    if res.status != 0:
        raise TerminalSetError(f"LP failed: {res.message}")
    return float(-res.fun)


def maximal_admissible_set(a_closed: np.ndarray, g: np.ndarray, g_rhs: np.ndarray, max_steps: int = 200,
                           tol: float = 1e-7) -> TerminalSet:
    """Gilbert-Tan: the largest set of x with g A^t x <= g_rhs for all t >= 0."""
    if np.any(g_rhs <= 0):
        raise TerminalSetError("the origin must satisfy every constraint strictly")
    h, b = g.copy(), g_rhs.copy()
    power = a_closed.copy()
    for t in range(max_steps):
        candidates = g @ power  # rows of step t+1
        new_rows = []
        for row, rhs in zip(candidates, g_rhs):
            norm = float(np.linalg.norm(row))
            if norm < 1e-12:  # a row that has decayed away cannot be broken (rhs > 0)
                continue
            # each row at unit norm: rows of very different scales (a fast closed-loop mode decays by
            # 1e-3 per step) make the LP numerically infeasible
            row, rhs = row / norm, rhs / norm
            if _row_max(row, h, b) > rhs + tol * max(1.0, abs(rhs)):
                new_rows.append((row, rhs))
        if not new_rows:
            before = len(b)
            h, b = remove_redundant(h, b, tol)
            return TerminalSet(h=h, b=b, steps=t, rows_before_pruning=before)
        h = np.vstack([h] + [r for r, _ in new_rows])
        b = np.concatenate([b, [c for _, c in new_rows]])
        power = power @ a_closed
    raise TerminalSetError(f"terminal set did not converge in {max_steps} steps ({len(b)} rows so far)")


def remove_redundant(h: np.ndarray, b: np.ndarray, tol: float = 1e-7) -> tuple[np.ndarray, np.ndarray]:
    """Drop each row implied by the remaining ones (max over the rest does not exceed its bound)."""
    norms = np.linalg.norm(h, axis=1)
    keep = norms > 1e-12
    h, b = h[keep] / norms[keep, None], b[keep] / norms[keep]
    keep = np.ones(len(b), bool)
    for i in range(len(b)):
        keep[i] = False
        if _row_max(h[i], h[keep], b[keep]) > b[i] + tol * max(1.0, abs(b[i])):
            keep[i] = True
    return h[keep], b[keep]


def terminal_set(model: LinearModel, lqr: Lqr, **limits) -> TerminalSet:
    g, g_rhs = closed_loop_constraints(model, lqr, **limits)
    return maximal_admissible_set(lqr.closed_loop(model), g, g_rhs)


@dataclass(frozen=True)
class StabilityReport:
    """The checks of the paper's Sec. IV, evaluated numerically on samples of the terminal set."""

    closed_loop_spectral_radius: float
    p_min_eigenvalue: float
    q_min_eigenvalue: float
    p_max_eigenvalue: float
    invariant: bool  # x in X_f  =>  (A - BK) x in X_f
    admissible: bool  # x in X_f  =>  state and input limits hold for x and u = -Kx
    lyapunov_margin: float  # max over samples of V_f(A_K x) - V_f(x) + l(x, -Kx)  (must be <= ~0)
    samples: int

    @property
    def ok(self) -> bool:
        return (
            self.closed_loop_spectral_radius < 1.0
            and self.p_min_eigenvalue > 0
            and self.q_min_eigenvalue > 0
            and self.invariant
            and self.admissible
            and self.lyapunov_margin <= 1e-6
        )


def check_stability(model: LinearModel, lqr: Lqr, tset: TerminalSet, samples: int = 2000, seed: int = 0,
                    **limits) -> StabilityReport:
    rng = np.random.default_rng(seed)
    a_k = lqr.closed_loop(model)
    xs = tset.sample(rng, samples)
    nxt = xs @ a_k.T
    g, g_rhs = closed_loop_constraints(model, lqr, **limits)
    v_now = np.einsum("ij,jk,ik->i", xs, lqr.p, xs)
    v_next = np.einsum("ij,jk,ik->i", nxt, lqr.p, nxt)
    u = -xs @ lqr.k.T
    stage = np.einsum("ij,jk,ik->i", xs, lqr.q, xs) + np.einsum("ij,jk,ik->i", u, lqr.r, u)
    scale = np.maximum(1.0, v_now)
    return StabilityReport(
        closed_loop_spectral_radius=float(np.max(np.abs(np.linalg.eigvals(a_k)))),
        p_min_eigenvalue=float(np.linalg.eigvalsh(lqr.p).min()),
        q_min_eigenvalue=float(np.linalg.eigvalsh(lqr.q).min()),
        p_max_eigenvalue=float(np.linalg.eigvalsh(lqr.p).max()),
        invariant=bool(np.all(tset.contains(nxt, tol=1e-7))),
        admissible=bool(np.all(xs @ g.T <= g_rhs + 1e-7)),
        lyapunov_margin=float(np.max((v_next - v_now + stage) / scale)),
        samples=samples,
    )
