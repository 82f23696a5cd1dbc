"""The QP of one quadrotor's linear MPC as a problem: its variables, rows, matrices and fixed bounds, built
once from the model and the settings with a fixed sparsity pattern (agents.control.mpc solves it).

Decision vector z = [x_0 .. x_N (12 each), du_0 .. du_{N-1} (4 each), slack (B x K), box slack (N)], inputs
in deviation coordinates du = u - u_hover. Cost (halved, as OSQP writes it):
    sum_k (x_k - xr_k)ᵀQ(x_k - xr_k) + (du_k - dur_k)ᵀR(du_k - dur_k) + (x_N - xr_N)ᵀP(x_N - xr_N)
    + sum slack_weight * s² + slack_linear_weight * s
Constraint rows, in this order:
    dynamics    x_0 = x_init;  A x_k + B du_k - x_{k+1} = 0
    states      position (optional box), |v| <= v_max, |angles| <= angle_max, stages 1..N
    inputs      0 <= F_i <= F_max per motor (through the mixer), T in [T_min, T_max]
    planes      a_kjᵀ p_k + s_bj >= b_kj, on the plane stages k (`plane_stages`: every one of the first
                stages, thinner later), K neighbour slots (unused: lower bound -inf)
    slacks      0 <= s_bj <= inf (soft) or s_bj = 0 (hard, and "none"): one per slot j and block b of
                plane stages (`slack_blocks`), its largest violation in the block
    terminal    H_f (x_N - xr_N) <= h_f (optional terminal set)
Per step only q, l, u and the plane coefficients (`plane_data_idx` into A's data) change.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from swarm.core.choices import ConstraintMode
from swarm.core.lqr import PAPER_Q_DIAG, PAPER_R_DIAG
from swarm.core.scenario import MpcConfig
from swarm.core.vehicle import MAX_SPEED_MPS, MAX_TILT_RAD, N_INPUTS, N_STATES, LinearModel

_RUN_DEFAULTS = MpcConfig()  # a scenario's [mpc] defaults: the library's too


# The linear slack weight, per unit of the quadratic one: an exact penalty (a plane is kept whenever the
# QP can keep it) needs it above the planes' multipliers. At 0.1 a 32-drone swap leant 4-6 cm into its
# planes (0.157 m apart); at 1.0 no more iterations than before. The quadratic weight stays: 10x it
# doubled the iterations.
SLACK_LINEAR_PER_QUADRATIC = 1.0


@dataclass(frozen=True)
class MpcSettings:
    """The MPC's settings: horizon, weights, state and thrust limits, plane constraints, slack weights, neighbour
    slots and the solver's."""

    horizon: int = _RUN_DEFAULTS.horizon
    """Prediction steps N (one control period each)."""
    q_diag: tuple[float, ...] = tuple(PAPER_Q_DIAG)
    """State weights Q (12): position, velocity, angles, rates."""
    r_diag: tuple[float, ...] = tuple(PAPER_R_DIAG)
    """Input weights R (4), on the deviation from hover."""
    max_speed_mps: float = MAX_SPEED_MPS
    """The state box: speed per axis (m/s)."""
    max_angle_rad: float = MAX_TILT_RAD
    """The state box: roll and pitch (rad)."""
    max_descent_mps: float | None = None
    """The state box: the fastest descent (m/s); None: max_speed_mps."""
    ground_lookahead_s: float | None = None
    """With ground_min_m: every stage keeps z + ground_lookahead_s * vz >= ground_min_m (soft with the box),
    so no plan descends faster than it could stop above the ground (the world's ground guard); None: off."""
    ground_min_m: float = 0.0
    """The height (m, world z) that z + ground_lookahead_s * vz must keep."""
    thrust_min_weights: float = 0.5  # total thrust bounds as multiples of m g
    """Total thrust bounds as multiples of m g: the lower ..."""
    thrust_max_weights: float = 1.5
    """... and the upper."""
    position_lower_m: tuple[float, float, float] | None = None
    """The state box: lowest position per axis (m), None: unbounded (a run's: its flight floor)."""
    position_upper_m: tuple[float, float, float] | None = None
    """The state box: highest position per axis (m), None: unbounded."""
    constraints: ConstraintMode = _RUN_DEFAULTS.constraints
    """How the planes enter: soft (slacks), hard, or none."""
    max_neighbours: int = _RUN_DEFAULTS.max_neighbours
    """Neighbour slots K, fixed when the QP is built."""
    slack_weight: float = _RUN_DEFAULTS.slack_weight
    """Quadratic cost of a plane slack (per m²)."""
    slack_linear_weight: float = SLACK_LINEAR_PER_QUADRATIC * _RUN_DEFAULTS.slack_weight
    """Linear cost of a plane slack (per m): above the planes' multipliers, an exact penalty."""
    # With soft constraints a solve the state box (speed, angles, position) makes infeasible is
    # repeated with the box soft, one slack per stage: a drone knocked outside it (a late command, a
    # collision, a gust) gets a plan back into it instead of no plan. (Always soft, the box would
    # let a neighbour's plane push a drone past its tilt limit.)
    box_slack_weight: float = 1e5
    """Quadratic cost of a state-box slack, when a solve has the box soft."""
    box_slack_linear_weight: float = 1e4
    """Linear cost of a state-box slack."""
    normal_refresh_rad: float = 0.1
    """A plane normal turned by more than this is rewritten (one refactorisation)."""
    # planes on every one of the first dense_plane_stages stages, then on every 2nd, 3rd...
    # (`plane_stages`); 0: on every stage
    dense_plane_stages: int = 6
    """Planes on every one of the first stages, then thinner (`plane_stages`)."""
    # the plane stages (ranks) at which a new block of slacks begins: one slack per block and slot
    slack_block_starts: tuple[int, ...] = (1, 3, 6, 9)
    """The plane-stage ranks where a new block of slacks begins."""
    # Measured on head-on swaps: with eps_rel 1e-4 the close encounters took up to 2000 ADMM
    # iterations; eps_rel 1e-3 with rho 1 keeps them under ~200 with no loss of separation.
    eps_abs: float = 1e-4
    """OSQP's absolute tolerance."""
    eps_rel: float = 1e-3
    """OSQP's relative tolerance."""
    rho: float = 1.0
    """OSQP's initial ADMM step."""
    check_termination: int = 5
    """OSQP checks convergence every this many iterations."""
    adaptive_rho_interval: int = 25
    """OSQP adapts rho every this many iterations."""
    # A real-time budget: the hardest close encounters stop here as "solved inaccurate" with primal
    # residuals of a few mm (measured <= 6e-3), which the next step corrects; it bounds the p99 time.
    # Only a solve that is still far off (a cold start, a big jump of the target) continues, warm
    # started where it stopped, up to max_iter_extended (and within time_limit_s).
    max_iter: int = 100
    """The iteration budget of a solve."""
    max_iter_extended: int = 2000
    """The budget of a solve still far off at max_iter."""
    # A solve stopped by its iteration budget is still flown when its primal residual is
    # this small (metres, m/s, rad: the predicted trajectory is that close to consistent), reported
    # as "budget reached": a nearly converged plan beats the fallback.
    budget_prim_res: float = 1e-2
    """A solve out of budget is flown when its primal residual is below this."""
    # Wall-clock budget of one solve (update and extension included), or None: a realtime agent's
    # command is due within its control period, and on a busy machine an extended solve took
    # several periods. A solve cut short by it is judged like one out of iterations.
    time_limit_s: float | None = None
    """Wall-clock budget of one solve (s), None: none (realtime agents have one)."""

    def __post_init__(self):
        if self.horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if self.constraints not in set(ConstraintMode):
            raise ValueError(f"constraints must be one of {', '.join(ConstraintMode)}, got {self.constraints!r}")
        object.__setattr__(self, "constraints", ConstraintMode(self.constraints))  # a word given is the choice
        if len(self.q_diag) != N_STATES or len(self.r_diag) != N_INPUTS:
            raise ValueError("q_diag needs 12 entries and r_diag 4")
        if self.max_neighbours < 0:
            raise ValueError("max_neighbours must be >= 0")
        if self.dense_plane_stages < 0:
            raise ValueError("dense_plane_stages must be >= 0")


def slack_blocks(n_plane_stages: int, starts: tuple[int, ...]) -> np.ndarray:
    """(S,) the slack block of each plane stage: a new block begins at each of `starts` (ranks among the
    plane stages). A slack is the largest violation of its block, so once the first stage must lean into
    a plane (a drone already inside a neighbour's margin) the later blocks still cost if they do not get out."""
    return np.searchsorted(np.array(sorted(b for b in starts if 0 < b < n_plane_stages), dtype=int),
                           np.arange(n_plane_stages), side="right")


def plane_stages(horizon: int, dense: int) -> np.ndarray:
    """The stages (1..horizon) that carry plane rows: every one of the first `dense`, then gaps of 2, 3...
    growing each time the stage reaches `dense` times the gap, and the last stage. Only the first stages
    are flown before the next solve; the later ones give the foresight, and a plane there binds the
    stages between through the dynamics (dense <= 0: every stage)."""
    if dense <= 0 or dense >= horizon:
        return np.arange(1, horizon + 1)
    out, stage, gap = list(range(1, dense + 1)), dense, 2
    while stage + gap < horizon:
        stage += gap
        out.append(stage)
        if stage >= dense * gap:
            gap += 1
    out.append(horizon)
    return np.array(out)


@dataclass(frozen=True, eq=False)
class MpcProblem:
    """One drone's QP as built: sizes, the cost P (upper triangle) and the constraints A, the rows of each
    kind (slices of A's rows), the fixed bounds and the linear cost a step starts from. Solvers copy what
    they update (lower, upper, q); the problem itself never changes."""

    n: int  # horizon (stages 1..N)
    k_slots: int  # neighbour slots
    nx: int  # state variables: 12 (N + 1)
    nu: int  # input variables: 4 N
    ns: int  # plane slacks: n_blocks K
    n_var: int
    n_con: int
    n_blocks: int  # slack blocks of plane stages
    plane_stages: np.ndarray  # (S,) the stages (1..N) with plane rows
    slack_block: np.ndarray  # (S,) the slack block of each plane stage
    input_scale: np.ndarray  # (4,) the QP's inputs are du / input_scale
    slack_scale_m: float  # the QP's slacks are metres / slack_scale_m
    cost_diag: np.ndarray  # (n_var,) P's diagonal (the terminal block apart)
    p_terminal: np.ndarray  # (12, 12) the terminal cost
    P: sp.csc_matrix
    A: sp.csc_matrix
    plane_data_idx: np.ndarray  # (S K 3,) positions of the plane coefficients in A.data, row by row
    # the stage-indexed blocks of the variables: (slice, entries per stage, indexed by neighbour slot)
    var_blocks: tuple[tuple[slice, int, bool], ...]
    rows_dyn: slice
    rows_state: slice
    rows_box_slack: slice
    rows_input: slice
    rows_plane: slice
    rows_slack: slice
    rows_terminal: slice
    box_index: np.ndarray  # the boxed state components (of 12)
    box_lo: np.ndarray  # their bounds (±inf where one side is open)
    box_hi: np.ndarray
    lower: np.ndarray  # (n_con,) fixed bounds: plane rows unbounded, the box hard
    upper: np.ndarray
    q_template: np.ndarray  # (n_var,) the linear cost of the slacks

    @classmethod
    def build(cls, model: LinearModel, settings: MpcSettings, lqr_p: np.ndarray, terminal_set=None) -> MpcProblem:
        """The QP for this model and settings; lqr_p: (12, 12) the terminal cost (the LQR's P), terminal_set:
        an optional terminal set (its rows H_f, h_f as `h`, `b`)."""
        s, n, k = settings, settings.horizon, settings.max_neighbours
        p = model.params
        nx = N_STATES * (n + 1)
        nu = N_INPUTS * n
        plane_stage_numbers = plane_stages(n, s.dense_plane_stages)  # 1..N
        slack_block = slack_blocks(len(plane_stage_numbers), s.slack_block_starts)  # of each plane stage
        n_blocks = int(slack_block[-1]) + 1
        ns = n_blocks * k  # a plane slack per block of stages and neighbour slot
        n_var = nx + nu + ns + n  # + one state-box slack per stage 1..N
        x_of = lambda i: N_STATES * i  # noqa: E731
        u_of = lambda i: nx + N_INPUTS * i  # noqa: E731
        s_of = lambda b, j: nx + nu + b * k + j  # noqa: E731
        box_of = lambda i: nx + nu + ns + i  # noqa: E731  (the box slack of stage i + 1)

        q = np.array(s.q_diag)
        # The QP works in scaled inputs v = du / input_scale (each of order 1), which keeps OSQP well
        # conditioned: raw torques are ~1e-4 N m while B maps them through 1/I ~ 7e4.
        input_scale = model.input_scale
        r = np.array(s.r_diag) * input_scale**2
        # slack variables in units of slack_scale_m, for the same reason
        slack_scale_m = 1.0
        slack_diag = np.full(ns, s.slack_weight * slack_scale_m**2)
        box_diag = np.full(n, s.box_slack_weight)
        diag = np.concatenate([np.tile(q, n), np.zeros(N_STATES), np.tile(r, n), slack_diag, box_diag])
        pmat = sp.diags(diag).tolil()
        pmat[x_of(n) : x_of(n) + N_STATES, x_of(n) : x_of(n) + N_STATES] = lqr_p
        cost_diag = diag
        p_terminal = lqr_p
        P = sp.triu(pmat.tocsc(), format="csc")

        rows, cols, vals = [], [], []

        def put(r0, c0, block):
            # only the nonzeros: a stored zero is a structural entry that every ADMM iteration and the
            # KKT factorisation pay for (dense dynamics blocks were 2/3 of A)
            rr, cc = np.nonzero(block)
            rows.extend(r0 + rr)
            cols.extend(c0 + cc)
            vals.extend(block[rr, cc])

        row = 0
        eye = np.eye(N_STATES)
        # dynamics
        put(row, x_of(0), eye)
        row += N_STATES
        for i in range(n):
            put(row, x_of(i), model.a)
            put(row, u_of(i), model.b * input_scale)
            put(row, x_of(i + 1), -eye)
            row += N_STATES
        rows_dyn = slice(0, row)
        # state boxes on position, velocity, roll and pitch of stages 1..N, soft: for each finite bound
        # of stage i one row, x + sigma_i >= lower or x - sigma_i <= upper, then sigma_i >= 0. (Only
        # the bounds given: a floor bounds z from below alone; yaw is not a tilt and is not boxed.)
        start = row
        pos_lo = np.full(3, -np.inf) if s.position_lower_m is None else np.array(s.position_lower_m, float)
        pos_hi = np.full(3, np.inf) if s.position_upper_m is None else np.array(s.position_upper_m, float)
        v, a = s.max_speed_mps, s.max_angle_rad
        descent = v if s.max_descent_mps is None else s.max_descent_mps
        box_lo = np.concatenate([pos_lo, [-v, -v, -descent, -a, -a, -np.inf]])
        box_hi = np.concatenate([pos_hi, [v, v, v, a, a, np.inf]])
        lower_bounded, upper_bounded = np.flatnonzero(np.isfinite(box_lo)), np.flatnonzero(np.isfinite(box_hi))
        for i in range(1, n + 1):
            for sign, bounded_states in ((1.0, lower_bounded), (-1.0, upper_bounded)):
                for j in bounded_states:
                    put(row, x_of(i) + j, np.ones((1, 1)))
                    put(row, box_of(i - 1), np.full((1, 1), sign))
                    row += 1
        rows_state = slice(start, row)
        # the approach to the ground: z_i + k vz_i + sigma_i >= ground_min (k = ground_lookahead_s), the box's slack
        start = row
        if s.ground_lookahead_s is not None:
            for i in range(1, n + 1):
                put(row, x_of(i) + 2, np.ones((1, 1)))
                put(row, x_of(i) + 5, np.full((1, 1), s.ground_lookahead_s))
                put(row, box_of(i - 1), np.ones((1, 1)))
                row += 1
        rows_ground = slice(start, row)
        start = row
        for i in range(n):
            put(row, box_of(i), np.ones((1, 1)))
            row += 1
        rows_box_slack = slice(start, row)
        # inputs: what the drone can do (per-motor thrust via the mixer, or the setpoints' limits), then
        # total thrust
        start = row
        limited = model.input_matrix * input_scale
        for i in range(n):
            put(row, u_of(i), limited)
            row += limited.shape[0]
            put(row, u_of(i), np.array([[input_scale[0], 0.0, 0.0, 0.0]]))
            row += 1
        rows_input = slice(start, row)
        # planes: coefficient placeholders 1.0 keep the entries structural
        start = row
        plane_entries = []
        for stage, block in zip(plane_stage_numbers, slack_block, strict=True):
            for slot in range(k):
                for d in range(3):
                    rows.append(row)
                    cols.append(x_of(stage) + d)
                    vals.append(1.0)
                    plane_entries.append((row, x_of(stage) + d))
                rows.append(row)
                cols.append(s_of(block, slot))
                vals.append(slack_scale_m)
                row += 1
        rows_plane = slice(start, row)
        start = row
        for b in range(n_blocks):
            for slot in range(k):
                rows.append(row)
                cols.append(s_of(b, slot))
                vals.append(1.0)
                row += 1
        rows_slack = slice(start, row)
        start = row
        if terminal_set is not None:
            put(row, x_of(n), terminal_set.h)
            row += terminal_set.h.shape[0]
        rows_terminal = slice(start, row)
        n_con = row

        A = sp.coo_matrix((vals, (rows, cols)), shape=(n_con, n_var)).tocsc()
        A.sort_indices()
        plane_data_idx = np.array([csc_index(A, rr, cc) for rr, cc in plane_entries], dtype=np.int64)

        # the stage-indexed blocks of the variables: (slice, entries per stage, indexed by neighbour slot);
        # the plane slacks are one row of K, repeated as it is
        var_blocks = ((slice(0, nx), N_STATES, False), (slice(nx, nx + nu), N_INPUTS, False),
                      (slice(nx + nu, nx + nu + ns), k, True), (slice(nx + nu + ns, n_var), 1, False))

        lower = np.zeros(n_con)
        upper = np.zeros(n_con)
        big = np.inf
        bounded = np.union1d(lower_bounded, upper_bounded)
        box_index, box_lo_bounded, box_hi_bounded = bounded, box_lo[bounded], box_hi[bounded]
        lower[rows_state] = np.tile(np.r_[box_lo[lower_bounded], np.full(len(upper_bounded), -big)], n)
        upper[rows_state] = np.tile(np.r_[np.full(len(lower_bounded), big), box_hi[upper_bounded]], n)
        lower[rows_ground] = s.ground_min_m
        upper[rows_ground] = big
        lower[rows_box_slack] = 0.0
        upper[rows_box_slack] = 0.0  # the box is hard unless a solve cannot keep it (soft mode)
        in_lo = np.r_[model.input_lower, (s.thrust_min_weights - 1.0) * p.weight_n]
        in_hi = np.r_[model.input_upper, (s.thrust_max_weights - 1.0) * p.weight_n]
        lower[rows_input] = np.tile(in_lo, n)
        upper[rows_input] = np.tile(in_hi, n)
        lower[rows_plane] = -big
        upper[rows_plane] = big
        upper[rows_slack] = big if s.constraints == "soft" else 0.0
        if terminal_set is not None:
            lower[rows_terminal] = -big
            upper[rows_terminal] = terminal_set.b
        q_template = np.zeros(n_var)
        q_template[nx + nu : nx + nu + ns] = s.slack_linear_weight * slack_scale_m
        q_template[nx + nu + ns :] = s.box_slack_linear_weight

        return cls(n=n, k_slots=k, nx=nx, nu=nu, ns=ns, n_var=n_var, n_con=n_con, n_blocks=n_blocks,
                   plane_stages=plane_stage_numbers, slack_block=slack_block, input_scale=input_scale,
                   slack_scale_m=slack_scale_m, cost_diag=cost_diag, p_terminal=p_terminal, P=P, A=A,
                   plane_data_idx=plane_data_idx, var_blocks=var_blocks, rows_dyn=rows_dyn, rows_state=rows_state,
                   rows_box_slack=rows_box_slack, rows_input=rows_input, rows_plane=rows_plane, rows_slack=rows_slack,
                   rows_terminal=rows_terminal, box_index=box_index, box_lo=box_lo_bounded, box_hi=box_hi_bounded,
                   lower=lower, upper=upper, q_template=q_template)


def csc_index(mat: sp.csc_matrix, row: int, col: int) -> int:
    """The position in mat.data of the structural entry (row, col)."""
    lo, hi = mat.indptr[col], mat.indptr[col + 1]
    pos = lo + np.searchsorted(mat.indices[lo:hi], row)
    if pos >= hi or mat.indices[pos] != row:
        raise RuntimeError("plane coefficient is not structural")
    return int(pos)
