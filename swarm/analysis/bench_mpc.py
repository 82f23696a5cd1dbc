"""`swarm bench mpc`: time one agent's per-step MPC update and solve on a realistic sequence.

The sequence comes from flying a circle swap of K+1 drones in one process (so drone 0 has K
neighbours whose planes change every step); drone 0's QP inputs are recorded and replayed on a
fresh controller ("ours"). The baseline builds the same QP as a cvxpy problem from scratch at every
step and solves it with OSQP at the same tolerances, as the seed did.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from agents.control.local_swarm import circle_swap_points, fly
from agents.control.mpc import Mpc
from agents.control.pilot import PilotConfig
from agents.control.planes import PlaneSet, PlaneSettings
from agents.control.qp import MpcSettings
from swarm.core.vehicle import N_INPUTS, N_STATES, POS, LinearModel


@dataclass
class QpInputs:
    """One tick's QP inputs of drone 0 (state, references, planes), replayed to time the MPC."""

    x0: np.ndarray
    x_ref: np.ndarray
    du_ref: np.ndarray
    planes: PlaneSet


def record_sequence(horizon: int, neighbours: int, steps: int) -> list[QpInputs]:
    """Drone 0's QP inputs over `steps` ticks of a (neighbours+1)-drone head-on circle swap."""
    n_drones = neighbours + 1
    radius_m = max(1.0, 0.25 * n_drones / np.pi * 2)  # start >= ~0.5 m apart on the circle
    starts, goals = circle_swap_points(n_drones, radius_m=radius_m)
    config = PilotConfig.paper(
        mpc=MpcSettings(horizon=horizon, max_neighbours=neighbours),
        planes=PlaneSettings(interaction_range_m=4 * radius_m),
    )
    sequence: list[QpInputs] = []

    def keep(tick, index, pilot, step, state):
        if index == 0 and len(sequence) < steps:
            ctl = pilot.controller
            sequence.append(QpInputs(state, ctl._x_ref.copy(), ctl._du_ref.copy(), step.planes))

    seconds = (steps + 1) * config.dt_s
    fly(starts, goals, config, seconds=seconds, on_step=keep)
    return sequence


def time_ours(sequence: list[QpInputs], settings: MpcSettings) -> dict:
    mpc = Mpc(LinearModel.hover(1 / 48), settings)
    times, iters, failures = [], [], 0
    for item in sequence:
        t0 = time.perf_counter()
        r = mpc.solve(item.x0, item.x_ref, item.du_ref, item.planes)
        times.append((time.perf_counter() - t0) * 1e3)
        iters.append(r.iterations)
        failures += not r.ok
    t = np.array(times)
    return {
        "p50_ms": round(float(np.percentile(t, 50)), 4),
        "p99_ms": round(float(np.percentile(t, 99)), 4),
        "max_ms": round(float(t.max()), 4),
        "mean_ms": round(float(t.mean()), 4),
        "iterations_p50": float(np.percentile(iters, 50)),
        "refactorisations": mpc.counters.refactorisations,
        "failures": failures,
    }


def time_cvxpy_baseline(sequence: list[QpInputs], settings: MpcSettings, samples: int) -> dict:
    """Rebuild the same QP in cvxpy at every step and solve it with OSQP (needs `pip install .[bench]`)."""
    import cvxpy as cp  # optional extra: only the benchmark uses it

    model = LinearModel.hover(1 / 48)
    reference = Mpc(model, settings)  # for the matrices and bounds only
    n, k = settings.horizon, settings.max_neighbours
    picks = np.unique(np.linspace(0, len(sequence) - 1, min(samples, len(sequence))).astype(int))
    q_diag, r_diag = np.array(settings.q_diag), np.array(settings.r_diag)
    times, objective_gap = [], []
    p = model.params
    hover_motor = p.weight_n / 4.0
    mix = model.mixer.wrench_to_thrust
    for i in picks:
        item = sequence[i]
        t0 = time.perf_counter()
        x = cp.Variable((n + 1, N_STATES))
        u = cp.Variable((n, N_INPUTS))
        s = cp.Variable((n, k))
        cost = 0
        cons = [x[0] == item.x0]
        for t in range(n):
            cost += cp.sum(cp.multiply(q_diag, cp.square(x[t] - item.x_ref[t])))
            cost += cp.sum(cp.multiply(r_diag, cp.square(u[t] - item.du_ref[t])))
            cons += [x[t + 1] == model.a @ x[t] + model.b @ u[t]]
            cons += [cp.abs(x[t + 1, 3:6]) <= settings.max_speed_mps, cp.abs(x[t + 1, 6:9]) <= settings.max_angle_rad]
            cons += [mix @ u[t] >= -hover_motor, mix @ u[t] <= p.max_motor_thrust_n - hover_motor]
            cons += [u[t, 0] >= (settings.thrust_min_weights - 1) * p.weight_n,
                     u[t, 0] <= (settings.thrust_max_weights - 1) * p.weight_n]
        dx = x[n] - item.x_ref[n]
        cost += cp.quad_form(dx, reference.lqr.p)
        planes = item.planes
        coef = planes.world_coefficients(planes.normals_scaled)
        offsets = planes.offsets(planes.normals_scaled)
        for t in range(n):
            for j in range(k):
                if planes.active[t, j]:
                    cons.append(coef[t, j] @ x[t + 1, POS] + s[t, j] >= offsets[t, j])
        cons.append(s >= 0)
        cost += settings.slack_weight * cp.sum_squares(s) + settings.slack_linear_weight * cp.sum(s)
        prob = cp.Problem(cp.Minimize(cost), cons)
        prob.solve(solver=cp.OSQP, eps_abs=settings.eps_abs, eps_rel=settings.eps_rel, warm_start=False)
        times.append((time.perf_counter() - t0) * 1e3)
        objective_gap.append(prob.status)
    t = np.array(times)
    return {"name": "cvxpy-rebuild", "p50_ms": round(float(np.percentile(t, 50)), 3),
            "max_ms": round(float(t.max()), 3), "samples": len(picks)}


def run(horizon: int, neighbours: int, steps: int, baseline: str | None, baseline_samples: int = 40,
        progress=None) -> dict:
    settings = MpcSettings(horizon=horizon, max_neighbours=neighbours)
    if progress:
        progress("recording a head-on swap sequence")
    sequence = record_sequence(horizon, neighbours, steps)
    if progress:
        progress("timing ours")
    ours = time_ours(sequence, settings)
    out = {"horizon": horizon, "neighbours": neighbours, "steps": len(sequence), "ours": ours}
    active = [int(item.planes.active.any(axis=0).sum()) for item in sequence]
    out["active_neighbours_p50"] = float(np.percentile(active, 50))
    if baseline == "cvxpy":
        if progress:
            progress("timing the cvxpy baseline")
        out["baseline"] = time_cvxpy_baseline(sequence, settings, baseline_samples)
        out["speedup_p50"] = round(out["baseline"]["p50_ms"] / ours["p50_ms"], 1)
    return out
