"""Linear MPC of one quadrotor on OSQP: the problem (agents.control.qp, built once with a fixed sparsity
pattern) updated and solved every step, with warm starts, fallbacks and the plane refresh rule.

Per step only q, l, u change; plane normals are rewritten (one refactorisation) only when one of them
has turned by more than `normal_refresh_rad`, otherwise only the plane offsets move. A solve that fails
or runs out of its budget flies a fallback: the previous plan shifted, or an LQR position hold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np
import osqp

from agents.control.ots import TargetSelector
from agents.control.planes import PlaneSet
from agents.control.qp import MpcProblem, MpcSettings
from swarm.core.choices import FallbackKind
from swarm.core.hold import HoverHold, brake_path, brake_point
from swarm.core.lqr import Lqr
from swarm.core.vehicle import ANG, N_INPUTS, N_STATES, POS, VEL, LinearModel

_ACCEPTED = {"solved", "solved inaccurate", "budget reached"}
# A hard-constrained drone this far inside a neighbour's margin has its planes soft for the solve at
# once (a little less, and one step may still take it out: the solve tells, and is repeated soft if not).
INSIDE_MARGIN_TOLERANCE_M = 0.01
# How far past a terminal-set row a solved last stage may lie and still count as inside (OSQP's own
# feasibility tolerance, in the rows' units)
TERMINAL_SET_TOLERANCE = 1e-3
_OUT_OF_TIME = "run time limit reached"  # OSQP's statuses
_OUT_OF_BUDGET = {"maximum iterations reached", _OUT_OF_TIME}
_NO_TIME_LIMIT_S = 1e10  # OSQP's "off" (it takes no 0)
# A failed solve's previous plan that leans more than this into one of this tick's planes is not flown
# shifted: the drone brakes instead (Mpc._fallback)
BRAKE_LEAN_M = 0.02
COASTED = "coasted"  # the status of a step flown on the last plan without a solve (`Mpc.coast`)
_SHIFT_MIN_CHANGE = 1e-3  # (QP units: m, m/s, rad, scaled inputs) below this a shifted warm start is not made


class _Solved(NamedTuple):
    x: np.ndarray  # a fresh copy of the primal solution
    info: Any  # OSQP's info: status, iter, prim_res


class _FastOsqp:
    """OSQP's solver without its Python wrapper's work per call: the wrapper builds a namespace of every
    info field at each solve and looks its infinity up at each update (~30 us a tick, measured). With an
    osqp that has no `_solver` it is the wrapper itself."""

    def __init__(self, wrapper: osqp.OSQP, n_con: int):
        self.wrapper = wrapper
        self.raw = getattr(wrapper, "_solver", None)
        self.infinity = float(wrapper.constant("OSQP_INFTY"))
        self._l = np.empty(n_con)
        self._u = np.empty(n_con)

    def update_bounds(self, q: np.ndarray | None, lower: np.ndarray | None, upper: np.ndarray) -> None:
        if self.raw is None:
            self.wrapper.update(**{k: v for k, v in (("q", q), ("l", lower), ("u", upper)) if v is not None})
            return
        lo = None if lower is None else np.maximum(lower, -self.infinity, out=self._l)
        self.raw.update_data_vec(q=q, l=lo, u=np.minimum(upper, self.infinity, out=self._u))

    def solve(self) -> _Solved:
        if self.raw is None:
            res = self.wrapper.solve(raise_error=False)
            return _Solved(res.x, res.info)
        self.raw.solve()
        return _Solved(self.raw.solution.x, self.raw.info)


@dataclass
class MpcResult:
    """One control step. wrench: (4,) the absolute input to apply now, always finite and realisable:
    [T, tau_x, tau_y, tau_z] for the motor interface, [T, roll, pitch, yaw rate] setpoints for the
    attitude one (swarm.core.vehicle)."""

    status: str
    ok: bool
    fallback: FallbackKind | None  # None: the solve was accepted
    wrench: np.ndarray
    states: np.ndarray  # (N+1, 12) predicted (the fallback's guess when not ok)
    inputs: np.ndarray  # (N, 4) deviation inputs
    slack: np.ndarray  # (N, K) metres: how far each stage's position leans into its plane (0 where it keeps it)
    solve_ms: float
    iterations: int
    refactored: bool = False
    box_slack: np.ndarray | None = None  # (N,) how far each stage leaves the state box (0 inside)
    coasted: bool = False  # flown on the last plan without a solve (`Mpc.coast`)


@dataclass
class MpcCounters:
    """An MPC's running tallies: solves, failures, fallbacks, refactorisations, relaxed solves and statuses."""

    solves: int = 0
    failures: int = 0
    fallbacks: int = 0
    refactorisations: int = 0
    box_relaxed: int = 0  # solves repeated with the state box soft
    brakes: int = 0  # fallbacks that braked: the previous plan would have crossed this tick's planes
    planes_relaxed: int = 0  # hard-constrained solves whose planes were soft (drones already inside the margin)
    terminal_checked: int = 0  # accepted solves with a terminal set ...
    terminal_outside: int = 0  # ... whose last stage was outside it (beyond TERMINAL_SET_TOLERANCE)
    extended: int = 0  # solves that went on past max_iter
    extended_iterations: int = 0  # the iterations they took past it
    coasts: int = 0  # steps flown on the last plan without a solve (agents.control.coast)
    by_status: dict = field(default_factory=dict)


class Mpc:
    """The solver of one drone's QP: built once (its MpcProblem, `qp`, and OSQP's factorisation); call
    `solve` every control step."""

    def __init__(self, model: LinearModel, settings: MpcSettings = MpcSettings(), terminal_set=None):
        self.model = model
        self.settings = settings
        self.n = settings.horizon
        self.k_slots = settings.max_neighbours
        self.lqr = Lqr.from_model(model, np.array(settings.q_diag), np.array(settings.r_diag))
        self.hold = HoverHold(model, gain=self.lqr.k)  # with the MPC's own LQR gain
        self.terminal_set = terminal_set
        self.counters = MpcCounters()
        n, k = self.n, self.k_slots
        self.qp = MpcProblem.build(model, settings, self.lqr.p, terminal_set)
        self._lower, self._upper = self.qp.lower.copy(), self.qp.upper.copy()  # this step's bounds
        self._plane_stage_idx = self.qp.plane_stages - 1  # into a PlaneSet's (N, K) arrays
        self._setup_solver()
        self._plane_normals = np.zeros((len(self.qp.plane_stages), k, 3))
        self._no_slack = np.zeros((n, k))
        self._no_slack.setflags(write=False)
        self._plane_normals[..., 0] = 1.0
        self._plane_ids = np.full(k, -1)
        self._cos_refresh = np.cos(settings.normal_refresh_rad)
        self._q = np.zeros(self.qp.n_var)
        self._last_states: np.ndarray | None = None
        self._last_inputs: np.ndarray | None = None
        self._affine = False
        self._steps_since_plan = 0  # stages (control ticks) since the last solved plan's stage 0
        self._advance = 1  # stages from the previous solve's stage 0 to the next one's
        self._last_solution: tuple[np.ndarray, np.ndarray] | None = None  # solution, its slots' neighbour ids
        self._warm_x = np.zeros(self.qp.n_var)
        self._last_w = np.zeros(N_STATES)  # the last solve's disturbance on its last step
        self._coasted = 0  # ticks flown on the last solution since it was solved (its warm start shifts by them too)
        self._clean = False  # the last plan was accepted with its box and planes as they are: it may be coasted on
        self._solver_ran = False  # OSQP has solved once (its first solve's time includes its setup)
        # the wall-clock budget of a solve (None: none); a realtime clock that runs slower gives more
        self.time_limit_s: float | None = settings.time_limit_s
        self._limit_in_solver = False  # the solver holds a time limit from an earlier solve

    def set_advance(self, stages: int) -> None:
        """How many control ticks the next solve's stage 0 lies after the previous one's (1 unless a
        realtime agent skipped ticks or changed how far ahead it plans); before `ego_guess`/`solve`."""
        self._advance = min(max(int(stages), 1), self.n)

    # ---- construction -------------------------------------------------------------------------

    def _setup_solver(self) -> None:
        """OSQP on this problem (one factorisation); per step only q, l, u and the plane coefficients change."""
        s, qp = self.settings, self.qp
        self.solver = osqp.OSQP()
        self.solver.setup(
            qp.P,
            qp.q_template.copy(),
            qp.A,
            qp.lower,
            qp.upper,
            eps_abs=s.eps_abs,
            eps_rel=s.eps_rel,
            max_iter=s.max_iter,
            rho=s.rho,
            check_termination=s.check_termination,
            adaptive_rho_interval=s.adaptive_rho_interval,
            polishing=False,
            warm_starting=True,
            verbose=False,
        )
        self._osqp = _FastOsqp(self.solver, qp.n_con)


    # ---- per step --------------------------------------------------------------------------------

    def ego_guess(self, x0: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(N+1, 3) where this drone expects to be: the last plan shifted, else constant velocity."""
        out = np.empty((self.n + 1, 3)) if out is None else out
        a = self._advance
        if self._last_states is not None and self._steps_since_plan == 0 and a < self.n:
            out[: self.n + 1 - a] = self._last_states[a:, POS]
            step = self._last_states[-1, POS] - self._last_states[-2, POS]
            out[self.n + 1 - a :] = self._last_states[-1, POS] + np.arange(1, a + 1)[:, None] * step
            out[0] = x0[POS]
        else:
            lead = np.arange(self.n + 1) * self.model.dt_s
            out[:] = x0[POS][None, :] + lead[:, None] * x0[VEL][None, :]
        return out

    def _solve_again_with_soft(self, slack_rows: slice, t0: float):
        """The solve repeated from a cold start with these slack rows unbounded (an infeasible one
        proved that they must give)."""
        self._upper[slack_rows] = np.inf
        self._osqp.update_bounds(None, None, self._upper)
        self.solver.warm_start(x=np.zeros(self.qp.n_var), y=np.zeros(self.qp.n_con))
        return self._run_osqp(t0)

    def _inside_margin(self, x0: np.ndarray, planes: PlaneSet, tolerance_m: float | None = None) -> bool:
        """Whether the drone is already on the wrong side of an active stage-1 plane, by more than
        tolerance_m (INSIDE_MARGIN_TOLERANCE_M: less than that, a step can still get it out)."""
        active = planes.active[0]
        if not active.any():
            return False
        tol = INSIDE_MARGIN_TOLERANCE_M if tolerance_m is None else tolerance_m
        reach = planes.world_coefficients(self._plane_normals[0]) @ x0[POS]  # plane stage 0 is stage 1
        return bool(np.any(active & (reach < self._stage_offsets(planes)[0] - tol)))

    def _stage_offsets(self, planes: PlaneSet) -> np.ndarray:
        """(S, K) the offsets b of the plane stages for the normals in the QP (which may be older ones)."""
        return planes.offsets(self._plane_normals, self._plane_stage_idx)

    def _set_planes(self, planes: PlaneSet | None) -> bool:
        """Write plane offsets into l (and normals into A when they turned). Returns True if refactored."""
        lower = self._lower[self.qp.rows_plane]
        if planes is None or self.settings.constraints == "none" or self.k_slots == 0:
            lower[:] = -np.inf
            return False
        refactor = False
        idx = self._plane_stage_idx
        active = planes.active[idx]
        if active.any():
            normals = planes.normals_scaled[idx]
            cos = np.einsum("nkd,nkd->nk", normals, self._plane_normals)
            if np.any(active & (cos < self._cos_refresh)):
                self._plane_normals[:] = normals
                coef = planes.world_coefficients(self._plane_normals)
                self.solver.update(Ax=coef.reshape(-1), Ax_idx=self.qp.plane_data_idx)
                self.counters.refactorisations += 1
                refactor = True
        self._plane_ids[:] = planes.neighbour_ids
        lower[:] = np.where(active, self._stage_offsets(planes), -np.inf).reshape(-1)
        return refactor

    def _plane_violation(self, planes: PlaneSet | None, states: np.ndarray) -> np.ndarray:
        """(N, K) how far each plane stage's predicted position lies inside its plane (metres, >= 0)."""
        out = np.zeros((self.n, self.k_slots))
        if planes is None or self.k_slots == 0 or self.settings.constraints == "none":
            return out
        idx = self._plane_stage_idx
        reach = np.einsum("nkd,nd->nk", planes.world_coefficients(self._plane_normals), states[self.qp.plane_stages][:, POS])
        gap = np.where(planes.active[idx], self._stage_offsets(planes) - reach, 0.0)
        out[idx] = np.maximum(gap, 0.0)
        return out

    def solve(
        self,
        x0: np.ndarray,
        x_ref: np.ndarray,
        du_ref: np.ndarray | None = None,
        planes: PlaneSet | None = None,
        step_disturbance: np.ndarray | None = None,
    ) -> MpcResult:
        """x0: (12,) measured state; x_ref: (N+1, 12) state references; du_ref: (N, 4) input references;
        step_disturbance: w of an affine model x+ = A x + B du + w: (12,) for every step (an estimated
        disturbance) or (N, 12), one per step (a predicted one, e.g. a neighbour's wake)."""
        t0 = time.perf_counter()
        qp = self.qp
        n, nx, nu, ns = self.n, qp.nx, qp.nu, qp.ns
        x0 = np.asarray(x0, float)
        if not (np.isfinite(x0).all() and np.isfinite(x_ref).all()):
            return self._fallback(x0, "bad input", t0, 0, False)
        q = self._q
        q[:] = qp.q_template
        q_stage = qp.cost_diag[: N_STATES * n].reshape(n, N_STATES)
        q[: N_STATES * n] = -(q_stage * x_ref[:n]).reshape(-1)
        q[N_STATES * n : nx] = -qp.p_terminal @ x_ref[n]
        if du_ref is not None:
            r_stage = qp.cost_diag[nx : nx + nu].reshape(n, N_INPUTS)
            q[nx : nx + nu] = -(r_stage * (du_ref / qp.input_scale)).reshape(-1)
        self._lower[:N_STATES] = x0
        self._upper[:N_STATES] = x0
        if step_disturbance is not None or self._affine:
            w = np.zeros(N_STATES) if step_disturbance is None else np.asarray(step_disturbance, float)
            dyn = self._lower[N_STATES : qp.rows_dyn.stop].reshape(n, N_STATES)
            dyn[:] = -w  # A x_k + B du_k - x_{k+1} = -w
            self._upper[N_STATES : qp.rows_dyn.stop] = self._lower[N_STATES : qp.rows_dyn.stop]
            self._affine = step_disturbance is not None
            self._last_w = w if w.ndim == 1 else w[-1]
        refactored = self._set_planes(planes)
        if self._last_solution is not None and self._steps_since_plan == 0:
            self._shifted_warm_start()
        if self._last_states is None:  # the first solve: from the LQR's rollout, not from zero
            self._cold_start(x0, x_ref, du_ref, step_disturbance)
        if self.terminal_set is not None:
            self._upper[qp.rows_terminal] = self.terminal_set.b + self.terminal_set.h @ x_ref[n]
        # With soft planes only the state box can make the problem infeasible: when the drone is (or,
        # coasting one step, would be) outside it, the box is soft for this solve. Proving the
        # infeasibility first would cost up to max_iter_extended iterations.
        soft = self.settings.constraints == "soft"
        relaxed = soft and self._leaving_box(x0)
        self._upper[qp.rows_box_slack] = np.inf if relaxed else 0.0
        # Hard planes cannot be kept by a drone already inside a neighbour's margin (spawned there,
        # pushed there): no plan exists, and the fallback would hold both drones there for good. Such
        # a solve makes its planes soft, so the slack's cost pushes the drones apart; the planes are
        # hard again as soon as they are out.
        hard = self.settings.constraints == "hard" and self.k_slots > 0
        planes_relaxed = hard and planes is not None and self._inside_margin(x0, planes)
        if hard:
            self._upper[qp.rows_slack] = np.inf if planes_relaxed else 0.0
        self._osqp.update_bounds(q, self._lower, self._upper)
        res, status, iterations = self._run_osqp(t0)
        if soft and not relaxed and "infeasible" in status:
            relaxed = True
            res, status, more = self._solve_again_with_soft(qp.rows_box_slack, t0)
            iterations += more
        if hard and not planes_relaxed and planes is not None and "infeasible" in status \
                and self._inside_margin(x0, planes, tolerance_m=0.0):
            planes_relaxed = True
            res, status, more = self._solve_again_with_soft(qp.rows_slack, t0)
            iterations += more
        self.counters.box_relaxed += relaxed
        self.counters.planes_relaxed += planes_relaxed
        nearly_converged = res.x is not None and float(res.info.prim_res) <= self.settings.budget_prim_res
        if status in _OUT_OF_BUDGET and nearly_converged:
            status = "budget reached"
        self.counters.solves += 1
        self.counters.by_status[status] = self.counters.by_status.get(status, 0) + 1
        z = res.x
        self._clean = False
        if status not in _ACCEPTED or z is None or not np.isfinite(z).all():
            self.counters.failures += 1
            result = self._fallback(x0, status, t0, iterations, refactored, planes)
            if status != _OUT_OF_TIME or z is None or not np.isfinite(z).all():
                self._warm_start_from(result)
            # else the next solve goes on from where the clock stopped this one (a starved agent
            # converges over a few ticks instead of starting again from the fallback every tick)
            return result
        states = z[:nx].reshape(n + 1, N_STATES)
        if self.terminal_set is not None:  # the last stage in the set around its target, to the solver's tolerance
            self.counters.terminal_checked += 1
            self.counters.terminal_outside += not bool(
                self.terminal_set.contains(states[n] - x_ref[n], tol=TERMINAL_SET_TOLERANCE)[0])
        inputs = z[nx : nx + nu].reshape(n, N_INPUTS) * qp.input_scale
        # a stage leans into its plane by at most its block's slack: none of them, no plane to look at
        slack = (self._plane_violation(planes, states) if z[nx + nu : nx + nu + ns].max(initial=0.0) > 1e-6
                 else self._no_slack)
        box_slack = np.maximum(z[nx + nu + ns :], 0.0)
        self._last_states, self._last_inputs = states, inputs
        self._last_solution = (z, self._plane_ids.copy())
        self._steps_since_plan = 0
        self._coasted = 0
        # (a plan that leans into a plane is not coasted on either: this tick's planes are checked then)
        self._clean = not relaxed and not planes_relaxed
        wrench = self._saturated_wrench(inputs[0])
        return MpcResult(
            status=status,
            ok=True,
            fallback=None,
            wrench=wrench,
            states=states,
            inputs=inputs,
            slack=slack,
            solve_ms=(time.perf_counter() - t0) * 1e3,
            iterations=iterations,
            refactored=refactored,
            box_slack=box_slack,
        )

    def _shifted_warm_start(self) -> None:
        """Start from the last solution moved on by the stages since it (its last stage repeated), the
        neighbour slots matched by id (a slot with a new neighbour starts at zero). OSQP's own warm
        start is the last solution as it was, every stage one tick behind: shifted, a swap16 crossing
        took 13 % fewer iterations (p50 20 instead of 40), a pilot step 6 % less CPU. The duals stay OSQP's: shifting them too
        gained nothing over the primal alone."""
        assert self._last_solution is not None
        z, old_ids = self._last_solution
        a = min(self._advance + self._coasted, self.n)
        match = (self._plane_ids[:, None] == old_ids[None, :]) & (self._plane_ids[:, None] >= 0)
        source = np.where(match.any(axis=1), match.argmax(axis=1) if match.size else 0, -1)
        warm = self._warm_x
        for rows, per, by_slot in self.qp.var_blocks:
            if per == 0:  # no neighbour slots
                continue
            src = z[rows].reshape(-1, per)
            dst = warm[rows].reshape(-1, per)
            if by_slot:  # the plane slacks: matched by slot, and not shifted (a block spans stages)
                dst[:] = np.where(source[None, :] >= 0, src[:, source], 0.0)
                continue
            dst[: len(dst) - a] = src[a:]
            dst[len(dst) - a :] = src[-1]
        # a plan that hardly moves gains nothing from the shift, and a warm start replaces OSQP's own
        # iterate (its z becomes A x): in a steady hover that cost accuracy (3 mm of offset left)
        if np.abs(warm - z).max() > _SHIFT_MIN_CHANGE * a:  # (per stage moved on)
            if self._coasted:  # the plan flown since, moved on to now (a plain shift by more than a stage
                # repeats the last one: from that a heavy drone's plans kept sinking)
                assert self._last_states is not None and self._last_inputs is not None
                states, inputs = self._rolled(self._last_states, self._last_inputs, self._advance)
                warm[: self.qp.nx] = states.reshape(-1)
                warm[self.qp.nx : self.qp.nx + self.qp.nu] = (inputs / self.qp.input_scale).reshape(-1)
            self.solver.warm_start(x=warm)

    def coast_prediction(self) -> np.ndarray | None:
        """(12,) the state the last plan predicted for the coming step, if that step may coast on it
        (`coast`): the plan was accepted with neither its box nor its planes relaxed, and the step comes
        one tick after it; else None."""
        if not self._clean or self._steps_since_plan or self._advance != 1 or self._last_states is None:
            return None
        return self._last_states[1]

    def coast(self, x0: np.ndarray) -> MpcResult:
        """Fly the last plan moved on by one tick, with the LQR's correction for how far the drone is
        off it, without a solve (agents.control.coast decides when). The shifted plan becomes the last
        plan: its last stage is the model's step from the old last one on its last input."""
        t0 = time.perf_counter()
        assert self._last_states is not None and self._last_inputs is not None
        old_x, old_u = self._last_states, self._last_inputs
        du = old_u[1] - self.lqr.k @ (x0 - old_x[1])
        states, inputs = self._rolled(old_x, old_u, 1)
        states[0] = x0
        self._last_states, self._last_inputs = states, inputs
        self._coasted += 1
        self.counters.coasts += 1
        return MpcResult(status=COASTED, ok=True, fallback=None, wrench=self._saturated_wrench(du), states=states,
                         inputs=inputs, slack=self._no_slack, solve_ms=(time.perf_counter() - t0) * 1e3,
                         iterations=0, coasted=True)

    def _rolled(self, states: np.ndarray, inputs: np.ndarray, a: int) -> tuple[np.ndarray, np.ndarray]:
        """A plan (N+1, 12), (N, 4) moved on by a stages: its last input repeated, and the model's
        steps on it (with the last solve's disturbance) for the stages past its end."""
        out_x, out_u = np.empty_like(states), np.empty_like(inputs)
        n = self.n
        out_x[: n + 1 - a] = states[a:]
        out_u[: n - a] = inputs[a:]
        out_u[n - a :] = inputs[-1]
        for i in range(n + 1 - a, n + 1):
            out_x[i] = self.model.a @ out_x[i - 1] + self.model.b @ inputs[-1] + self._last_w
        return out_x, out_u

    def _crosses(self, planes: PlaneSet, states: np.ndarray, age: int) -> bool:
        """Whether the plan `states` (N+1, 12), shifted by `age` stages (its last stage held), leans more
        than BRAKE_LEAN_M into any of this tick's active planes."""
        active = planes.active
        if not active.any():
            return False
        idx = np.minimum(np.arange(1, self.n + 1) + age, self.n)
        reach = np.einsum("nkd,nd->nk", planes.world_coefficients(planes.normals_scaled), states[idx][:, POS])
        return bool(np.any(reach[active] < planes.offsets(planes.normals_scaled)[active] - BRAKE_LEAN_M))

    def _brake(self, x0: np.ndarray, status: str, t0: float, iterations: int, refactored: bool) -> MpcResult:
        """The brake fallback: an LQR hold at where braking along the velocity stops the drone, its
        prediction the braking path."""
        n = self.n
        path = brake_path(x0[POS], x0[VEL], np.arange(n + 1) * self.model.dt_s)
        wrench = self.model.realised(self.hold.wrench(x0, brake_point(x0[POS], x0[VEL]), yaw_rad=0.0))
        states = np.zeros((n + 1, N_STATES))
        states[:, POS] = path
        states[1:, VEL] = np.diff(path, axis=0) / self.model.dt_s
        states[0] = x0
        self.counters.brakes += 1
        return MpcResult(status=status, ok=False, fallback=FallbackKind.BRAKE, wrench=wrench, states=states,
                         inputs=np.zeros((n, N_INPUTS)), slack=np.zeros((n, self.k_slots)),
                         solve_ms=(time.perf_counter() - t0) * 1e3, iterations=iterations, refactored=refactored)

    def _leaving_box(self, x0: np.ndarray) -> bool:
        """Whether the state, or where it coasts in one step, is outside the state box."""
        coast = (self.model.a @ x0)[self.qp.box_index]
        return bool(np.any(coast < self.qp.box_lo) or np.any(coast > self.qp.box_hi))

    def _run_osqp(self, started_s: float):
        """(result, status, iterations): max_iter iterations, extended when still unfinished, all within
        the time limit (if any) counted from started_s (perf_counter)."""
        # (not the solver's first solve: OSQP counts its setup, the factorisation, into that one's time)
        limit_s = self.time_limit_s if self._solver_ran else None
        if limit_s is not None:
            self.solver.update_settings(time_limit=max(limit_s - (time.perf_counter() - started_s), 1e-4))
            self._limit_in_solver = True
        elif self._limit_in_solver:
            self.solver.update_settings(time_limit=_NO_TIME_LIMIT_S)
            self._limit_in_solver = False
        res = self._osqp.solve()
        self._solver_ran = True
        status = str(res.info.status)
        iterations = int(res.info.iter)
        left_s = None if limit_s is None else limit_s - (time.perf_counter() - started_s)
        if status == "maximum iterations reached" and (left_s is None or left_s > 0):
            self.solver.update_settings(max_iter=self.settings.max_iter_extended,
                                        time_limit=_NO_TIME_LIMIT_S if left_s is None else left_s)
            res = self._osqp.solve()
            self.solver.update_settings(max_iter=self.settings.max_iter)
            status = str(res.info.status)
            iterations += int(res.info.iter)
            self.counters.extended += 1
            self.counters.extended_iterations += int(res.info.iter)
        return res, status, iterations

    def _cold_start(self, x0: np.ndarray, x_ref: np.ndarray, du_ref: np.ndarray | None,
                    step_disturbance: np.ndarray | None) -> None:
        """Start the first solve from the LQR closed loop flown from x0 along the reference (duals zero):
        from zero (every position at the origin) ADMM stops "solved" tens of percent of thrust off
        the optimum, and where it stops shifts with every row added to the QP."""
        n, a, b, k = self.n, self.model.a, self.model.b, self.lqr.k
        w = np.zeros(N_STATES) if step_disturbance is None else np.asarray(step_disturbance, float)
        states = np.empty((n + 1, N_STATES))
        inputs = np.zeros((n, N_INPUTS)) if du_ref is None else np.array(du_ref, float)
        states[0] = x0
        per_step = w.ndim == 2
        for i in range(n):
            inputs[i] -= k @ (states[i] - x_ref[i])
            states[i + 1] = a @ states[i] + b @ inputs[i] + (w[i] if per_step else w)
        z = np.zeros(self.qp.n_var)
        z[: self.qp.nx] = states.reshape(-1)
        z[self.qp.nx : self.qp.nx + self.qp.nu] = (inputs / self.qp.input_scale).reshape(-1)
        self.solver.warm_start(x=z, y=np.zeros(self.qp.n_con))

    def _warm_start_from(self, result: MpcResult) -> None:
        """After a failed solve the solver's own iterate (e.g. an infeasibility certificate, or one cut
        short) is a poor start: start the next solve from the fallback's trajectory, duals zero."""
        z = np.zeros(self.qp.n_var)
        z[: self.qp.nx] = result.states.reshape(-1)
        z[self.qp.nx : self.qp.nx + self.qp.nu] = (result.inputs / self.qp.input_scale).reshape(-1)
        self.solver.warm_start(x=z, y=np.zeros(self.qp.n_con))

    def _saturated_wrench(self, du: np.ndarray) -> np.ndarray:
        return self.model.realised(self.model.params.hover_input + du)

    def _fallback(self, x0: np.ndarray, status: str, t0: float, iterations: int, refactored: bool,
                  planes: PlaneSet | None = None) -> MpcResult:
        """A safe command when the QP gave nothing usable: the previous plan shifted, else LQR hold; and
        when the previous plan would cross this tick's planes (it was made against older ones: a starved
        agent's solves run out of time tick after tick), or it has run out with a neighbour near, an LQR
        hold where braking stops the drone."""
        self.counters.fallbacks += 1
        self._steps_since_plan += self._advance
        age = self._steps_since_plan
        n = self.n
        finite = bool(np.isfinite(x0).all())
        plan = None  # the last plan's (states, inputs), when it still reaches this tick
        if self._last_states is not None and self._last_inputs is not None and age < n and finite:
            plan = (self._last_states, self._last_inputs)
        if planes is not None and finite and (
                self._crosses(planes, plan[0], age) if plan is not None else planes.active.any()):
            # (the hold below flies to where the last plan ended, straight through whatever is in between)
            return self._brake(x0, status, t0, iterations, refactored)
        if plan is not None:
            last_states, last_inputs = plan
            # the plan's input for now, corrected by the LQR gain for how far the drone is off the plan:
            # open loop, an unstable attitude would drift off for the whole rest of the horizon
            du = last_inputs[age] - self.lqr.k @ (x0 - last_states[age])
            states = np.vstack([last_states[age:], np.repeat(last_states[-1:], age, axis=0)])
            inputs = np.vstack([last_inputs[age:], np.zeros((age, N_INPUTS))])
            kind = FallbackKind.SHIFTED
            wrench = self._saturated_wrench(du)
        else:
            safe_x0 = np.where(np.isfinite(x0), x0, 0.0)
            hold_at = self._last_states[-1, POS] if self._last_states is not None else safe_x0[POS]
            wrench = self.model.realised(self.hold.wrench(safe_x0, hold_at, yaw_rad=0.0))
            states = np.repeat(safe_x0[None, :], n + 1, axis=0)
            inputs = np.zeros((n, N_INPUTS))
            kind = FallbackKind.HOLD
        return MpcResult(
            status=status,
            ok=False,
            fallback=kind,
            wrench=wrench,
            states=states,
            inputs=inputs,
            slack=np.zeros((n, self.k_slots)),
            solve_ms=(time.perf_counter() - t0) * 1e3,
            iterations=iterations,
            refactored=refactored,
        )

    def plane_rows(self, planes: PlaneSet, states: np.ndarray | None = None, within_m: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The planes the last solve used, for publishing: (stage (M,), slot (M,), coefficients (M,3), b (M,)).
        With the solve's predicted states (N+1, 12) and within_m: only the planes the plan comes within
        within_m of (each slot's nearest stage) and every one it leans into, the ones worth drawing."""
        row, slot = np.nonzero(planes.active[self._plane_stage_idx])
        coef = planes.world_coefficients(self._plane_normals)[row, slot]
        b = self._stage_offsets(planes)[row, slot]
        stage = self.qp.plane_stages[row]
        if states is not None and within_m is not None and len(row):
            clearance = np.einsum("md,md->m", coef, states[stage][:, POS]) - b
            by_slot = np.lexsort((clearance, slot))  # each slot's rows, nearest first
            first = np.ones(len(by_slot), bool)
            first[1:] = slot[by_slot][1:] != slot[by_slot][:-1]
            nearest = np.zeros(len(row), bool)
            nearest[by_slot[first]] = True
            keep = (nearest & (clearance < within_m)) | (clearance < 0.0)
            return stage[keep], slot[keep], coef[keep], b[keep]
        return stage, slot, coef, b


def steady_reference(n: int, position_m: np.ndarray) -> np.ndarray:
    """(n+1, 12) references of a still hover at position_m."""
    ref = np.zeros((n + 1, N_STATES))
    ref[:, POS] = position_m
    return ref


class RegularMpc:
    """State-feedback MPC to a fixed hover target (paper Sec. III-B)."""

    def __init__(self, model: LinearModel, target_m: np.ndarray, settings: MpcSettings = MpcSettings(), terminal_set=None):
        self.mpc = Mpc(model, settings, terminal_set)
        self.x_ref = steady_reference(settings.horizon, np.asarray(target_m, float))

    def set_target(self, target_m: np.ndarray) -> None:
        self.x_ref[:] = steady_reference(self.mpc.n, np.asarray(target_m, float))

    def step(self, x0: np.ndarray, planes: PlaneSet | None = None) -> MpcResult:
        return self.mpc.solve(x0, self.x_ref, None, planes)


class OutputMpc:
    """Output MPC with optimal target selection (paper Sec. III-C): tracks a position reference.

    Each stage's position reference goes through OTS to a steady state (x_s, du_s); an optional
    velocity feed-forward from a time-parametrised path replaces the steady-state velocity.
    """

    def __init__(self, model: LinearModel, settings: MpcSettings = MpcSettings(), terminal_set=None):
        self.mpc = Mpc(model, settings, terminal_set)
        x_lo = np.full(N_STATES, -np.inf)
        x_hi = np.full(N_STATES, np.inf)
        if settings.position_lower_m is not None:
            x_lo[POS] = settings.position_lower_m
        if settings.position_upper_m is not None:
            x_hi[POS] = settings.position_upper_m
        x_lo[VEL], x_hi[VEL] = -settings.max_speed_mps, settings.max_speed_mps
        x_lo[ANG], x_hi[ANG] = -settings.max_angle_rad, settings.max_angle_rad
        c = np.zeros((3, N_STATES))
        c[:, POS] = np.eye(3)
        self.ots = TargetSelector(model, c, x_lo, x_hi, model.input_lower, model.input_upper)
        n = settings.horizon
        self._x_ref = np.zeros((n + 1, N_STATES))
        self._du_ref = np.zeros((n, N_INPUTS))
        self.max_speed_mps = settings.max_speed_mps

    def targets(self, y_ref, v_ff=None, disturbance=None):
        x_s, du_s = self.ots.select(y_ref, disturbance)
        self._x_ref[:] = x_s
        if v_ff is not None:
            self._x_ref[:, VEL] = np.clip(v_ff, -self.max_speed_mps, self.max_speed_mps)
        self._du_ref[:] = du_s[:-1]
        return self._x_ref, self._du_ref

    def step(self, x0, y_ref, v_ff=None, planes: PlaneSet | None = None, disturbance=None,
             known_steps: np.ndarray | None = None) -> MpcResult:
        """y_ref, v_ff: (N+1, 3) position and velocity references for stages 0..N (world frame);
        disturbance: (12,) estimated per-step disturbance w (offset-free tracking), or None;
        known_steps: (N, 12) a predicted disturbance of each step on top of it (neighbours' wakes), or
        None. The targets cancel the estimated one only: the predicted one passes."""
        x_ref, du_ref = self.targets(y_ref, v_ff, disturbance)
        if known_steps is not None:
            disturbance = known_steps if disturbance is None else known_steps + disturbance[None, :]
        return self.mpc.solve(x0, x_ref, du_ref, planes, step_disturbance=disturbance)
