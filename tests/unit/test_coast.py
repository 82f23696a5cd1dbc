"""Event-triggered solves (agents.control.coast): when a pilot flies its last plan on instead of solving."""

import numpy as np
import pytest

from agents.control.coast import CoastSettings, on_plan, plan_arrives, planes_clear, reference_moved_on
from agents.control.pilot import Pilot, PilotConfig
from agents.control.planes import NeighbourTrack
from swarm.core.attitude import FirmwarePlant
from swarm.core.vehicle import POS

DT = 1.0 / 24.0
RULE = CoastSettings()


def hover_state(position):
    x = np.zeros(12)
    x[POS] = position
    return x


def test_on_plan_allows_the_tolerances_and_no_more():
    predicted = hover_state([0.0, 0.0, 1.0])
    state = predicted.copy()
    state[0] += 0.9 * RULE.position_m
    state[4] -= 0.9 * RULE.velocity_mps
    assert on_plan(predicted, state, RULE)
    state[1] += 1.2 * RULE.position_m
    assert not on_plan(predicted, state, RULE)
    state = predicted.copy()
    state[5] += 1.2 * RULE.velocity_mps
    assert not on_plan(predicted, state, RULE)


def test_a_reference_that_held_back_or_jumped_is_no_reference_moved_on():
    window = np.linspace([0.0, 0.0, 1.0], [1.0, 0.0, 1.0], 21)
    moved_on = np.vstack([window[1:], window[-1:] + (window[1] - window[0])])
    assert reference_moved_on(window, moved_on, RULE)
    assert not reference_moved_on(window, window, RULE)  # held back (the drone lags)
    jumped = moved_on.copy()
    jumped[5:] += [0.0, 0.1, 0.0]  # a new path
    assert not reference_moved_on(window, jumped, RULE)


def test_a_plan_arrives_when_it_starts_and_ends_on_its_reference():
    window = np.tile([0.0, 0.0, 1.0], (21, 1))
    plan = window.copy()
    assert plan_arrives(plan, window, RULE)
    plan[-1, 2] -= 2 * RULE.arrival_m  # it ends short: the solver was not done with it
    assert not plan_arrives(plan, window, RULE)
    plan = window.copy()
    plan[0, 0] += 2 * RULE.arrival_m  # the drone is off its reference now
    assert not plan_arrives(plan, window, RULE)


def test_planes_are_clear_only_with_the_clearance_to_spare_on_every_active_one():
    n, k = 20, 2
    coef = np.zeros((n, k, 3))
    coef[..., 0] = 1.0  # x >= b
    offsets = np.zeros((n, k))
    active = np.zeros((n, k), bool)
    positions = np.zeros((n, 3))
    positions[:, 0] = 0.5
    assert planes_clear(coef, offsets, active, positions, RULE.clearance_m)  # no plane: clear
    active[:, 0] = True
    offsets[:, 0] = 0.5 - 2 * RULE.clearance_m
    assert planes_clear(coef, offsets, active, positions, RULE.clearance_m)
    offsets[7, 0] = 0.5 - 0.5 * RULE.clearance_m  # one stage too close
    assert not planes_clear(coef, offsets, active, positions, RULE.clearance_m)
    active[7, 0] = False  # ... but that plane is not active
    assert planes_clear(coef, offsets, active, positions, RULE.clearance_m)


def fly(pilot, x, ticks, neighbours=lambda tick: [], first_tick=0):
    plant = FirmwarePlant(1.0 / 240.0)
    coasted = []
    for tick in range(first_tick, first_tick + ticks):
        step = pilot.step(tick, x, neighbours(tick))
        coasted.append(step.result.coasted)
        x = plant.step(x, step.command, DT)
    return x, np.array(coasted)


def test_a_hovering_drone_coasts_at_most_max_ticks_in_a_row_and_holds_its_goal():
    goal = np.array([0.5, -0.2, 1.0])
    pilot = Pilot(0, goal, goal, PilotConfig())
    assert pilot.config.coast.max_ticks == 2
    x, coasted = fly(pilot, hover_state(goal), int(4.0 / DT))
    assert not coasted[0]  # no plan yet
    assert coasted[24:].mean() > 0.6  # settled: two of every three ticks fly on
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, coasted.astype(int), 0])))[::2]
    assert runs.max() <= pilot.config.coast.max_ticks
    assert np.abs(x[POS] - goal).max() < 0.003
    assert pilot.controller.mpc.counters.coasts == coasted.sum()


def test_without_coasting_every_tick_solves():
    goal = np.array([0.0, 0.0, 1.0])
    pilot = Pilot(0, goal, goal, PilotConfig(coast=CoastSettings(max_ticks=0)))
    _, coasted = fly(pilot, hover_state(goal), 48)
    assert not coasted.any()


def test_a_neighbour_coming_close_makes_every_tick_solve_while_its_planes_bind():
    goal = np.array([0.0, 0.0, 1.0])
    pilot = Pilot(0, goal, goal, PilotConfig())
    x, coasted = fly(pilot, hover_state(goal), 24)
    assert coasted[-6:].any()

    def along_x(tick):  # where a neighbour flying along x at 0.5 m/s, 0.22 m to the side, is at a tick
        return np.c_[0.5 * (tick * DT - 4.0), np.full(np.shape(tick), 0.22), np.full(np.shape(tick), 1.0)]

    def passer(tick):  # its state now and its plan of the tick before, relayed
        return [NeighbourTrack(1, along_x(np.array(tick))[0], np.array([0.5, 0.0, 0.0]), tick,
                               plan_positions_m=along_x(tick - 1 + np.arange(21)), plan_tick=tick - 1)]

    _, coasted = fly(pilot, x, 200, passer, first_tick=24)
    # while it comes near the pilot solves every tick (its plane binds); long before and after, it coasts
    x_m = along_x(np.arange(200) + 24)[:, 0]
    coming = (x_m > -0.3) & (x_m <= 0.0)
    assert coming.sum() > 10 and not coasted[coming].any()
    assert coasted[x_m < -1.2].any() and coasted[x_m > 1.0].any()


def test_a_new_path_is_solved_for_at_once():
    goal = np.array([0.0, 0.0, 1.0])
    pilot = Pilot(0, goal, goal, PilotConfig())
    x, coasted = fly(pilot, hover_state(goal), 30)
    assert coasted[-3:].any()
    assert pilot.step(30, x, []).result.coasted or pilot.step(31, x, []).result.coasted  # as it was, it coasts
    pilot = Pilot(0, goal, goal, PilotConfig())
    x, coasted = fly(pilot, hover_state(goal), 30)
    pilot.set_path(np.array([goal, goal + [1.0, 0.0, 0.0]]))
    step = pilot.step(30, x, [])
    assert not step.result.coasted


def test_a_coasted_step_flies_the_plan_on_with_the_lqr_correction():
    goal = np.array([0.0, 0.0, 1.0])
    pilot = Pilot(0, goal, goal, PilotConfig(coast=CoastSettings(max_ticks=5)))
    fly(pilot, hover_state(goal), 30)
    mpc = pilot.controller.mpc
    plan_x, plan_u = mpc._last_states.copy(), mpc._last_inputs.copy()
    assert mpc.coast_prediction() is not None
    x_now = plan_x[1].copy()
    x_now[0] += 0.001  # a millimetre off the plan
    result = mpc.coast(x_now)
    assert result.coasted and result.ok and result.iterations == 0 and result.fallback is None
    expected = mpc.model.realised(mpc.model.params.hover_input + plan_u[1] - mpc.lqr.k @ (x_now - plan_x[1]))
    np.testing.assert_allclose(result.wrench, expected)
    np.testing.assert_allclose(result.states[1:-1], plan_x[2:])  # the plan moved on by a tick ...
    np.testing.assert_allclose(result.states[0], x_now)  # ... from where the drone is
    np.testing.assert_allclose(mpc.coast_prediction(), plan_x[2])  # and it is the plan from now on


def test_bad_coast_settings_are_refused():
    with pytest.raises(ValueError):
        CoastSettings(max_ticks=-1)
    with pytest.raises(ValueError):
        CoastSettings(clearance_m=-0.01)
