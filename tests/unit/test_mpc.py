import numpy as np
import pytest

from agents.control.mpc import Mpc, OutputMpc, RegularMpc, steady_reference
from agents.control.planes import NeighbourTrack, PlaneBuilder
from agents.control.qp import MpcSettings, plane_stages, slack_blocks
from agents.planning.reference import polyline_reference
from swarm.core.hold import BRAKE_MPS2
from swarm.core.vehicle import CF2X, POS, VEL, LinearModel, NonlinearQuadrotor

DT = 1 / 48


def hover_state(position):
    x = np.zeros(12)
    x[POS] = position
    return x


def fly_regular(start, target, seconds, settings=MpcSettings(max_neighbours=0), terminal_set=None):
    model = LinearModel.hover(DT)
    ctl = RegularMpc(model, np.asarray(target, float), settings, terminal_set)
    plant = NonlinearQuadrotor()
    x = hover_state(start)
    traj, results = [x], []
    for _ in range(int(seconds / DT)):
        r = ctl.step(x)
        results.append(r)
        x = plant.step(x, r.wrench, DT)
        traj.append(x)
    return np.array(traj), results, ctl


def test_regular_mpc_reaches_a_target_one_metre_away_in_every_axis_and_settles():
    start, target = np.array([0.0, 0.0, 1.0]), np.array([1.0, 1.0, 2.0])
    traj, results, _ = fly_regular(start, target, 6.0)
    assert all(r.ok for r in results)
    last_second = traj[-48:]
    assert np.max(np.linalg.norm(last_second[:, POS] - target, axis=1)) < 0.02
    assert np.max(np.linalg.norm(last_second[:, VEL], axis=1)) < 0.02
    # the limits hold along the way: |v| <= 2 m/s per axis, |angles| <= 0.5 rad
    assert np.max(np.abs(traj[:, VEL])) <= 2.0 + 0.05
    assert np.max(np.abs(traj[:, 6:9])) <= 0.5 + 0.02


@pytest.mark.parametrize("floor_m", [None, -100.0, 0.25])
def test_the_first_solve_at_an_equilibrium_is_the_equilibrium(floor_m):
    """A cold start from zero stopped "solved" up to 28 % of the hover thrust off (and where, shifted
    with every row added, e.g. a far floor); from the LQR rollout it is exact."""
    bound = None if floor_m is None else (-np.inf, -np.inf, floor_m)
    ctl = RegularMpc(LinearModel.hover(DT), np.array([0.3, -0.2, 1.0]),
                     MpcSettings(max_neighbours=0, position_lower_m=bound))
    result = ctl.step(hover_state([0.3, -0.2, 1.0]))
    assert result.ok
    assert np.allclose(result.wrench, CF2X.hover_input, atol=1e-4)
    assert np.abs(result.states[:, POS] - [0.3, -0.2, 1.0]).max() < 1e-4


def test_a_floor_keeps_every_predicted_and_flown_height_above_it():
    floor = MpcSettings(max_neighbours=0, position_lower_m=(-np.inf, -np.inf, 0.6))
    start, below = [0.0, 0.0, 1.0], [0.5, 0.0, 0.0]
    traj, results, _ = fly_regular(start, below, 3.0, settings=floor)
    assert all(r.ok for r in results)
    assert traj[:, 2].min() > 0.6 - 0.02
    assert min(r.states[:, 2].min() for r in results) > 0.6 - 0.01
    assert abs(traj[-1, 2] - 0.6) < 0.02 and abs(traj[-1, 0] - 0.5) < 0.02  # x free, z at the floor
    free, _, _ = fly_regular(start, below, 3.0)
    assert free[:, 2].min() < 0.1  # without one it goes where it is sent


def test_predicted_inputs_respect_every_motor_limit():
    _, results, ctl = fly_regular([0, 0, 1], [1.5, -1.5, 2.5], 1.0)
    mixer = ctl.mpc.model.mixer
    for r in results[:20]:
        thrusts = (CF2X.hover_input + r.inputs) @ mixer.wrench_to_thrust.T
        tol = 0.01 * CF2X.weight_n  # the solver's tolerance (eps_rel 1e-3 of the row norms)
        assert thrusts.min() >= -tol and thrusts.max() <= CF2X.max_motor_thrust_n + tol
        total = CF2X.hover_input[0] + r.inputs[:, 0]
        assert total.min() >= 0.5 * CF2X.weight_n - tol and total.max() <= 1.5 * CF2X.weight_n + tol
        assert total.max() > 1.4 * CF2X.weight_n  # the climb really pushes against the bound


def test_output_mpc_tracks_a_moving_reference_on_the_nonlinear_plant():
    model = LinearModel.hover(DT)
    settings = MpcSettings(max_neighbours=0)
    ctl = OutputMpc(model, settings)
    t = np.arange(0, 12, DT)
    # a horizontal circle of radius 0.6 m at 0.5 m/s, climbing slowly
    omega = 0.5 / 0.6
    path = np.c_[0.6 * np.cos(omega * t), 0.6 * np.sin(omega * t), 1.0 + 0.02 * t]
    vel = np.c_[-0.5 * np.sin(omega * t), 0.5 * np.cos(omega * t), np.full_like(t, 0.02)]
    plant = NonlinearQuadrotor()
    x = hover_state(path[0])
    n = settings.horizon
    errors = []
    for k in range(len(t) - n - 1):
        r = ctl.step(x, path[k : k + n + 1], vel[k : k + n + 1])
        assert r.ok
        x = plant.step(x, r.wrench, DT)
        errors.append(np.linalg.norm(x[POS] - path[k + 1]))
    errors = np.array(errors)
    assert errors[96:].max() < 0.05  # after the first two seconds
    assert np.sqrt(np.mean(errors[96:] ** 2)) < 0.03


def test_output_mpc_without_feed_forward_still_follows_a_polyline():
    model = LinearModel.hover(DT)
    ctl = OutputMpc(model, MpcSettings(max_neighbours=0))
    ref = polyline_reference(np.array([[0, 0, 1.0], [1.0, 0, 1.0], [1.0, 1.0, 1.5]]), 0.5, 1.0, DT)
    plant = NonlinearQuadrotor()
    x = hover_state(ref.positions_m[0])
    n = ctl.mpc.n
    for k in range(len(ref.positions_m) + 96):
        idx = np.minimum(k + np.arange(n + 1), len(ref.positions_m) - 1)
        x = plant.step(x, ctl.step(x, ref.positions_m[idx]).wrench, DT)
    assert np.linalg.norm(x[POS] - ref.goal_m) < 0.02


def test_non_finite_state_gives_a_finite_bounded_hold_command():
    model = LinearModel.hover(DT)
    ctl = RegularMpc(model, np.array([0, 0, 1.0]), MpcSettings(max_neighbours=0))
    x = hover_state([0, 0, 1.0])
    x[3] = np.nan
    r = ctl.step(x)
    assert not r.ok and r.fallback == "hold"
    assert np.all(np.isfinite(r.wrench))
    thrusts = model.mixer.motor_thrusts(r.wrench)
    assert thrusts.min() >= -1e-12 and thrusts.max() <= CF2X.max_motor_thrust_n + 1e-12
    assert ctl.mpc.counters.fallbacks == 1


def infeasible_hard_planes(ctl: Mpc, x0):
    """A neighbour sitting on the ego drone with hard planes: no plan can keep 0.2 m at stage 1."""
    builder = PlaneBuilder(ctl.n, ctl.k_slots, DT)
    nb = NeighbourTrack(1, x0[POS] + [0.01, 0, 0], np.zeros(3), state_tick=0)
    return builder.build(0, ctl.ego_guess(x0), 0, [nb])


def test_a_failed_solve_reports_its_status_and_falls_back_to_the_shifted_plan_then_hold():
    model = LinearModel.hover(DT)
    x0 = hover_state([0, 0, 1.0])
    ref = steady_reference(20, np.array([0.5, 0, 1.0]))
    # a time budget no solve can meet (the solver's first solve is exempt: it carries the set-up)
    ctl = Mpc(model, MpcSettings(constraints="hard", max_neighbours=2, time_limit_s=1e-7, budget_prim_res=1e-12))
    assert ctl.solve(x0, ref).ok
    far = steady_reference(ctl.n, np.array([-1.5, 1.0, 1.5]))
    kinds = []
    for _ in range(ctl.n + 2):
        r = ctl.solve(x0, far)
        assert not r.ok and r.status == "run time limit reached", r.status
        assert np.all(np.isfinite(r.wrench))
        thrusts = model.mixer.motor_thrusts(r.wrench)
        assert thrusts.min() >= -1e-9 and thrusts.max() <= CF2X.max_motor_thrust_n + 1e-9
        kinds.append(r.fallback)
    assert kinds[0] == "shifted" and kinds[-1] == "hold"
    assert ctl.counters.failures == ctl.n + 2


def test_a_failed_solve_whose_last_plan_crosses_this_ticks_planes_brakes_instead_of_flying_it():
    """A starved agent's solves run out of time tick after tick: its last plan, made before a neighbour
    turned up ahead, is not flown on into that neighbour."""
    model = LinearModel.hover(DT)
    ctl = Mpc(model, MpcSettings(max_neighbours=2))
    x0 = hover_state([0.0, 0.0, 1.0])
    x0[3] = 1.0  # at 1 m/s along x, planned on to x = 1 m
    ahead = steady_reference(ctl.n, np.array([1.0, 0.0, 1.0]))
    assert ctl.solve(x0, ahead).ok
    builder = PlaneBuilder(ctl.n, ctl.k_slots, DT)
    clear = builder.build(0, ctl.ego_guess(x0), 1, [NeighbourTrack(1, np.array([0.0, 1.5, 1.0]), np.zeros(3), 1)])
    blocking = builder.build(0, ctl.ego_guess(x0), 1, [NeighbourTrack(1, np.array([0.45, 0.0, 1.0]), np.zeros(3), 1)])
    ctl.time_limit_s = 1e-7
    assert ctl.solve(x0, ahead, planes=clear).fallback == "shifted"  # nothing in the way: the plan flies on
    r = ctl.solve(x0, ahead, planes=blocking)
    assert not r.ok and r.fallback == "brake" and ctl.counters.brakes == 1
    stop_x = 1.0 / (2 * BRAKE_MPS2)  # where it comes to rest (the horizon may end before)
    assert 0.0 < r.states[-1, 0] <= stop_x + 1e-9 and np.all(np.diff(r.states[:, 0]) >= -1e-12)
    assert r.wrench[1:].any() or r.wrench[0] != model.params.hover_input[0]  # it acts: it brakes, toward the stop
    assert np.all(np.isfinite(r.wrench))


def test_hard_planes_a_drone_is_already_inside_are_soft_for_that_solve_and_push_it_out():
    model = LinearModel.hover(DT)
    ctl = Mpc(model, MpcSettings(constraints="hard", max_neighbours=2))
    x0 = hover_state([0, 0, 1.0])
    ref = steady_reference(ctl.n, x0[POS])
    planes = infeasible_hard_planes(ctl, x0)  # a neighbour 0.01 m away: no plan keeps 0.2 m at stage 1
    r = ctl.solve(x0, ref, planes=planes)
    assert r.ok and ctl.counters.planes_relaxed == 1 and ctl.counters.failures == 0
    neighbour = x0[POS] + [0.01, 0, 0]
    gap = np.linalg.norm(r.states[:, POS] - neighbour, axis=1)
    assert gap[-1] > gap[0] + 0.05 and r.slack.max() > 0.05  # out it goes, the violation on the slack
    # out of the margin, the planes are hard again: a neighbour 0.5 m away is no reason to soften them
    builder = PlaneBuilder(ctl.n, ctl.k_slots, DT)
    clear = builder.build(0, ctl.ego_guess(x0), 0, [NeighbourTrack(1, x0[POS] + [0.5, 0, 0], np.zeros(3), state_tick=0)])
    r = ctl.solve(x0, ref, planes=clear)
    assert r.ok and ctl.counters.planes_relaxed == 1 and r.slack.max() < 1e-4  # (zero, to the tolerance)


def test_soft_planes_make_the_same_situation_solvable():
    model = LinearModel.hover(DT)
    ctl = Mpc(model, MpcSettings(constraints="soft", max_neighbours=2))
    x0 = hover_state([0, 0, 1.0])
    r = ctl.solve(x0, steady_reference(ctl.n, x0[POS]), planes=infeasible_hard_planes(ctl, x0))
    assert r.ok
    assert r.slack.max() > 0.05  # the violation is carried by the slack variables


def test_settings_are_validated():
    with pytest.raises(ValueError):
        MpcSettings(horizon=0)
    with pytest.raises(ValueError):
        MpcSettings(constraints="sometimes")


def test_normals_are_only_rewritten_when_they_turn():
    model = LinearModel.hover(DT)
    ctl = Mpc(model, MpcSettings(max_neighbours=1))
    builder = PlaneBuilder(ctl.n, 1, DT)
    x0 = hover_state([0, 0, 1.0])
    ref = steady_reference(ctl.n, x0[POS])
    nb = NeighbourTrack(1, np.array([1.0, 0, 1.0]), np.zeros(3), state_tick=0)
    assert ctl.solve(x0, ref, planes=builder.build(0, ctl.ego_guess(x0), 0, [nb])).refactored
    nb.position_m = np.array([1.01, 0.0, 1.0])  # moved straight away: same normals
    nb.state_tick = 1
    assert not ctl.solve(x0, ref, planes=builder.build(0, ctl.ego_guess(x0), 1, [nb])).refactored
    nb.position_m = np.array([0.7, 0.7, 1.0])  # moved round by 45 degrees
    nb.state_tick = 2
    assert ctl.solve(x0, ref, planes=builder.build(0, ctl.ego_guess(x0), 2, [nb])).refactored


def test_the_qp_stores_no_zeros_of_the_model():
    """A stored zero is a structural entry that every ADMM iteration pays for: A holds the model's
    nonzeros, plus the plane coefficients (kept structural, they are rewritten in place)."""
    model = LinearModel.hover(DT)
    ctl = Mpc(model, MpcSettings(max_neighbours=3))
    a = ctl.qp.A.tocsc()
    plane_entries = set(ctl.qp.plane_data_idx.tolist())
    stored_zeros = [i for i in np.flatnonzero(a.data == 0.0) if i not in plane_entries]
    assert stored_zeros == []
    dyn = a[ctl.qp.rows_dyn.start + 12 : ctl.qp.rows_dyn.start + 24]  # stage 0 -> 1
    assert dyn.nnz == np.count_nonzero(model.a) + np.count_nonzero(model.b) + 12


def moving_reference(ctl: Mpc, k: int, speed_mps: float = 0.5) -> np.ndarray:
    ref = steady_reference(ctl.n, [0.0, 0.0, 1.0])
    ref[:, 0] = speed_mps * DT * (k + np.arange(ctl.n + 1))
    ref[:, 3] = speed_mps
    return ref


def test_the_warm_start_is_the_last_solution_one_stage_on_with_its_neighbour_slots_matched_by_id():
    ctl = Mpc(LinearModel.hover(DT), MpcSettings(max_neighbours=2))
    builder = PlaneBuilder(ctl.n, 2, DT)
    x0 = hover_state([0.0, 0.0, 1.0])
    near = NeighbourTrack(1, np.array([0.3, 0.0, 1.0]), np.zeros(3), state_tick=0)
    far = NeighbourTrack(2, np.array([0.0, 0.45, 1.0]), np.zeros(3), state_tick=0)
    first = ctl.solve(x0, moving_reference(ctl, 0), planes=builder.build(0, ctl.ego_guess(x0), 0, [near, far]))
    assert first.ok and list(ctl._plane_ids) == [1, 2]
    z = ctl._last_solution[0].copy()
    started = {}
    ctl.solver.warm_start = lambda x=None, y=None: started.setdefault("x", x.copy())
    # the two swap places in distance order; a new builder (it keeps a neighbour in its slot) puts them
    # in each other's slots
    near.position_m, far.position_m = np.array([0.5, 0.0, 1.0]), np.array([0.0, 0.3, 1.0])
    near.state_tick = far.state_tick = 1
    x1 = first.states[1]
    ctl.solve(x1, moving_reference(ctl, 1), planes=PlaneBuilder(ctl.n, 2, DT).build(0, ctl.ego_guess(x1), 1, [near, far]))
    assert list(ctl._plane_ids) == [2, 1]
    warm, n, nx, nu = started["x"], ctl.n, ctl.qp.nx, ctl.qp.nu
    states, last_states = warm[:nx].reshape(n + 1, 12), z[:nx].reshape(n + 1, 12)
    np.testing.assert_array_equal(states[:-1], last_states[1:])
    np.testing.assert_array_equal(states[-1], last_states[-1])
    np.testing.assert_array_equal(warm[nx : nx + nu].reshape(n, 4)[:-1], z[nx : nx + nu].reshape(n, 4)[1:])
    # the plane slacks, one per block of stages and slot: matched by slot, not shifted
    blocks = (ctl.qp.n_blocks, 2)
    slack, last_slack = warm[nx + nu : nx + nu + ctl.qp.ns].reshape(blocks), z[nx + nu : nx + nu + ctl.qp.ns].reshape(blocks)
    np.testing.assert_array_equal(slack, last_slack[:, ::-1])


def test_a_still_plan_keeps_the_solvers_own_warm_start():
    ctl = Mpc(LinearModel.hover(DT), MpcSettings(max_neighbours=0))
    x0 = hover_state([0.0, 0.0, 1.0])
    assert ctl.solve(x0, steady_reference(ctl.n, x0[POS])).ok
    calls = []
    ctl.solver.warm_start = lambda x=None, y=None: calls.append(x)
    assert ctl.solve(x0, steady_reference(ctl.n, x0[POS])).ok
    assert calls == []


def test_a_solve_out_of_time_flies_a_bounded_command_and_the_next_goes_on_from_its_iterate():
    ctl = Mpc(LinearModel.hover(DT), MpcSettings(max_neighbours=0))
    target = steady_reference(ctl.n, [1.0, 0.0, 1.0])
    assert ctl.solve(hover_state([0.0, 0.0, 1.0]), target).ok
    # knocked 0.4 m aside: the last plan is far from consistent, and there is no time to mend it
    ctl.time_limit_s = 1e-7  # (what a realtime agent sets as its clock's speed changes)
    ctl.counters = type(ctl.counters)()
    x0 = hover_state([0.0, 0.4, 1.0])
    r = ctl.solve(x0, target)
    assert not r.ok and r.status == "run time limit reached" and r.fallback is not None
    assert np.all(np.isfinite(r.wrench)) and np.all(r.wrench[:1] >= 0.0)
    assert ctl.counters.by_status == {"run time limit reached": 1} and ctl.counters.failures == 1
    # with time to spare, the same problem is solved from there
    ctl.time_limit_s = 1.0
    assert ctl.solve(x0, target).ok
    ctl.time_limit_s = None  # paced by the answers: no limit at all (the solver's own is taken off)
    assert ctl.solve(x0, target).ok and ctl.counters.by_status.get("run time limit reached") == 1


def test_the_first_solve_is_not_cut_by_the_time_limit_which_would_count_the_solvers_setup():
    """OSQP counts its setup (the factorisation) into the first solve's run time: on a loaded machine a
    realtime agent's first solve ran out of its budget before one iteration."""
    ctl = Mpc(LinearModel.hover(DT), MpcSettings(max_neighbours=0, time_limit_s=1e-7))
    x0 = hover_state([0.0, 0.0, 1.0])
    first = ctl.solve(x0, steady_reference(ctl.n, [0.5, 0.0, 1.0]))
    assert first.ok and first.iterations > 0
    assert ctl.solve(hover_state([0.0, 0.4, 1.0]), steady_reference(ctl.n, [0.5, 0.0, 1.0])).status == "run time limit reached"


def test_the_planes_lie_on_every_one_of_the_first_stages_and_thinner_later_always_on_the_last():
    assert list(plane_stages(20, 6)) == [1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 18, 20]
    assert list(plane_stages(10, 6)) == [1, 2, 3, 4, 5, 6, 8, 10]
    assert list(plane_stages(5, 6)) == [1, 2, 3, 4, 5]
    assert list(plane_stages(20, 0)) == list(range(1, 21))
    for horizon in range(1, 40):
        stages = plane_stages(horizon, 6)
        assert stages[0] == 1 and stages[-1] == horizon and np.all(np.diff(stages) > 0)
    ctl = Mpc(LinearModel.hover(DT), MpcSettings(max_neighbours=3))
    assert ctl.qp.rows_plane.stop - ctl.qp.rows_plane.start == 12 * 3  # 12 plane stages of 20, 3 slots


def test_slack_blocks_start_where_asked_and_cover_every_plane_stage():
    assert list(slack_blocks(12, (1, 3, 6, 9))) == [0, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4]
    assert list(slack_blocks(3, (1, 3, 6, 9))) == [0, 1, 1]
    assert list(slack_blocks(4, ())) == [0, 0, 0, 0]
    ctl = Mpc(LinearModel.hover(DT), MpcSettings(max_neighbours=2))
    assert ctl.qp.ns == ctl.qp.n_blocks * 2 == 10  # a slack per block and slot, not per stage and slot (40)


def test_a_soft_plane_leaned_into_is_reported_per_stage_and_published_with_the_near_planes_only():
    ctl = Mpc(LinearModel.hover(DT), MpcSettings(constraints="soft", max_neighbours=2))
    x0 = hover_state([0, 0, 1.0])
    builder = PlaneBuilder(ctl.n, 2, DT)
    near = NeighbourTrack(1, x0[POS] + [0.05, 0, 0], np.zeros(3), state_tick=0)  # inside the margin
    far = NeighbourTrack(2, x0[POS] + [0, 2.0, 0], np.zeros(3), state_tick=0)
    planes = builder.build(0, ctl.ego_guess(x0), 0, [near, far])
    r = ctl.solve(x0, steady_reference(ctl.n, x0[POS]), planes=planes)
    assert r.ok
    # the violation of each stage's own plane (what the drone leans into), falling as it gets out
    assert r.slack[0, 0] > 0.1 and r.slack[0, 0] > r.slack[5, 0] and np.all(r.slack[:, 1] == 0.0)
    stage, slot, coef, b = ctl.plane_rows(planes)
    assert len(stage) == 12 * 2  # all of them
    stage, slot, coef, b = ctl.plane_rows(planes, r.states, within_m=0.5)
    assert set(slot.tolist()) == {0}  # the far neighbour's planes are not worth drawing
    leaning = np.einsum("md,md->m", coef, r.states[stage][:, POS]) - b < 0
    assert leaning.all() and len(stage) == np.count_nonzero(r.slack[:, 0] > 0)


def test_a_plan_never_descends_faster_than_it_could_stop_above_the_ground():
    """From 1 m, falling at 1.5 m/s toward a target on the flight floor: every stage keeps the ground
    approach line (z + k vz >= h), where a plan without it dives past it."""
    model = LinearModel.hover(1 / 24)
    k, h = 0.55, 0.15
    x0 = np.zeros(12)
    x0[2], x0[5] = 1.0, -1.5  # on the right side of the line: 1.0 - 0.55 * 1.5 = 0.175
    target = np.array([0.0, 0.0, 0.25])

    def dive(**ground):
        ctl = RegularMpc(model, target, MpcSettings(horizon=20, max_neighbours=0,
                                                     position_lower_m=(-np.inf, -np.inf, 0.25), **ground))
        r = ctl.step(x0)
        assert r.ok
        return r.states[1:, 2] + k * r.states[1:, 5]

    assert dive().min() < h - 0.05
    assert dive(ground_lookahead_s=k, ground_min_m=h).min() >= h - 5e-3  # to the solver's tolerance
