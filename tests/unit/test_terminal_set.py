import numpy as np
import pytest

from agents.control.mpc import RegularMpc
from agents.control.qp import MpcSettings
from agents.control.terminal_set import (
    TerminalSetError,
    check_stability,
    closed_loop_constraints,
    maximal_admissible_set,
    terminal_set,
)
from swarm.core.lqr import PAPER_Q_DIAG, PAPER_R_DIAG, Lqr
from swarm.core.vehicle import POS, LinearModel, NonlinearQuadrotor

DT = 1 / 48


@pytest.fixture(scope="module")
def paper_set():
    model = LinearModel.hover(DT)
    lqr = Lqr.from_model(model, PAPER_Q_DIAG, PAPER_R_DIAG)
    return model, lqr, terminal_set(model, lqr)


def test_sampled_points_stay_inside_under_the_lqr_loop_and_respect_all_constraints(paper_set):
    model, lqr, tset = paper_set
    rng = np.random.default_rng(3)
    xs = tset.sample(rng, 3000)
    assert np.all(tset.contains(xs))
    g, g_rhs = closed_loop_constraints(model, lqr)
    a_k = lqr.closed_loop(model)
    for _ in range(60):  # invariance, step after step
        assert np.all(xs @ g.T <= g_rhs + 1e-7)
        xs = xs @ a_k.T
        assert np.all(tset.contains(xs, tol=1e-7))


def test_points_just_outside_leave_the_admissible_region(paper_set):
    model, lqr, tset = paper_set
    e = np.zeros(12)
    e[0] = 1.0
    edge = tset.extent(e)
    x = 1.05 * edge * e
    g, g_rhs = closed_loop_constraints(model, lqr)
    a_k = lqr.closed_loop(model)
    violated = False
    for _ in range(200):
        violated |= bool(np.any(x @ g.T > g_rhs + 1e-9))
        x = a_k @ x
    assert violated  # maximality: beyond the boundary some future constraint breaks


def test_lyapunov_decrease_and_the_other_stability_conditions_hold(paper_set):
    model, lqr, tset = paper_set
    report = check_stability(model, lqr, tset)
    assert report.ok, report
    assert report.closed_loop_spectral_radius < 1
    assert report.lyapunov_margin <= 1e-9


def test_the_set_is_the_flat_slab_the_seed_found(paper_set):
    _, _, tset = paper_set
    extents = []
    for i in range(3):
        e = np.zeros(12)
        e[i] = 1.0
        extents.append(min(tset.extent(e), tset.extent(-e)))
    x, y, z = extents
    assert x == pytest.approx(y, rel=1e-6)
    assert 1.5 < x < 2.5  # the seed measured 1.93 m with thrust rows only
    assert 0.3 < z < 0.6  # and 0.455 m
    assert z < 0.3 * x
    assert 15 <= tset.steps <= 60
    assert len(tset.b) < tset.rows_before_pruning


def test_non_convergence_is_a_clear_error():
    angle = 0.05  # a slowly decaying rotation: constraints on x1 alone need many steps to close
    a = 0.999 * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    g, g_rhs = np.array([[1.0, 0.0], [-1.0, 0.0]]), np.array([1.0, 1.0])
    with pytest.raises(TerminalSetError, match="did not converge in 3 steps"):
        maximal_admissible_set(a, g, g_rhs, max_steps=3)
    assert maximal_admissible_set(a, g, g_rhs, max_steps=500).steps > 3
    with pytest.raises(TerminalSetError, match="origin"):
        maximal_admissible_set(np.eye(1) * 0.5, np.array([[1.0]]), np.array([0.0]))


def test_regular_mpc_with_the_terminal_set_constraint_reaches_a_near_target(paper_set):
    model, _, tset = paper_set
    ctl = RegularMpc(model, np.array([0.3, -0.3, 1.2]), MpcSettings(max_neighbours=0), terminal_set=tset)
    plant = NonlinearQuadrotor()
    x = np.zeros(12)
    x[POS] = [0, 0, 1.0]
    for _ in range(48 * 4):
        r = ctl.step(x)
        assert r.ok
        assert tset.contains(r.states[-1] - ctl.x_ref[-1], tol=1e-3)[0]
        x = plant.step(x, r.wrench, DT)
    assert np.linalg.norm(x[POS] - [0.3, -0.3, 1.2]) < 0.02


def test_terminal_set_makes_the_seed_scenario_infeasible_at_short_horizons(paper_set):
    """The seed's start [0.5,0.5,0.5] and goal [1.2,0.7,1.4]: 0.9 m of climb is far outside the slab."""
    model, _, tset = paper_set
    ctl = RegularMpc(model, np.array([1.2, 0.7, 1.4]), MpcSettings(horizon=10, max_neighbours=0), terminal_set=tset)
    x = np.zeros(12)
    x[POS] = [0.5, 0.5, 0.5]
    r = ctl.step(x)
    assert not r.ok and r.fallback == "hold" and np.all(np.isfinite(r.wrench))


@pytest.mark.parametrize("control_hz", [24, 12])
def test_the_attitude_interface_has_a_terminal_set_and_passes_the_stability_checks(control_hz):
    from swarm.core.attitude import attitude_model

    model = attitude_model(1 / control_hz, 1 / 240)
    lqr = Lqr.from_model(model, PAPER_Q_DIAG, PAPER_R_DIAG)
    tset = terminal_set(model, lqr)
    report = check_stability(model, lqr, tset)
    assert report.ok, report
    # the set is open along nothing the limits bound: positions, speeds, angles all finite
    for i in range(9):
        e = np.zeros(12)
        e[i] = 1.0
        assert 0 < tset.extent(e) < 3.0, i
    rng = np.random.default_rng(5)
    xs = tset.sample(rng, 500)
    for _ in range(40):
        xs = xs @ lqr.closed_loop(model).T
        assert np.all(tset.contains(xs, tol=1e-7))


def test_a_regular_mpc_with_the_terminal_set_flies_to_its_goal_and_ends_every_plan_inside_the_set():
    import dataclasses

    from agents.control.config import pilot_terminal_set
    from agents.control.local_swarm import fly
    from agents.control.pilot import PilotConfig
    from swarm.core.choices import MpcController

    config = PilotConfig.paper(mpc=MpcSettings(horizon=20, max_neighbours=0), controller=MpcController.REGULAR)
    config = dataclasses.replace(config, terminal_set=pilot_terminal_set(config))
    pilots = []
    goal = np.array([[1.0, 0.5, 1.3]])
    run = fly(np.array([[0.0, 0.0, 1.0]]), goal, config, seconds=5.0,
              on_step=lambda tick, i, pilot, step, state: pilots.append(pilot) if tick == 0 else None)
    assert np.linalg.norm(run.positions_m[-1, 0] - goal[0]) < 0.01 and run.failures == 0
    counters = pilots[0].controller.mpc.counters
    assert counters.terminal_checked == 5 * 48 and counters.terminal_outside == 0, counters


def test_a_slice_outline_lies_on_the_boundary_of_the_set(paper_set):
    _model, _lqr, tset = paper_set
    for i, j in ((0, 1), (0, 2), (1, 2)):
        outline = tset.slice_outline(i, j, rays=48)
        assert np.allclose(outline[0], outline[-1])  # closed
        points = np.zeros((len(outline), 12))
        points[:, i], points[:, j] = outline[:, 0], outline[:, 1]
        assert np.all(tset.contains(0.999 * points)) and not np.any(tset.contains(1.001 * points))
    flat = tset.slice_outline(0, 2)  # x-z hovering: a thin slab at the goal's height (the paper's Fig. 5)
    assert np.ptp(flat[:, 0]) > 10 * np.ptp(flat[:, 1])
