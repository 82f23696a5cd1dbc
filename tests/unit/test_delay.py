"""agents.control.delay and the delay-aware pilot: latency estimate, input schedule, prediction to the tick a
command is flown, the actuator end's rule, and swaps over a slow, lossy in-process link."""

from __future__ import annotations

import numpy as np
import pytest

from agents.control.delay import InputSchedule, LatencyEstimator, predict_ahead
from agents.control.local_swarm import Link, circle_swap_points, fly
from agents.control.mpc import Mpc, steady_reference
from agents.control.pilot import Pilot, PilotConfig
from agents.control.qp import MpcSettings
from swarm.core.command_buffer import CommandBuffer
from swarm.core.vehicle import ANG, POS, RATE, LinearModel

DT = 1.0 / 48.0


def test_latency_is_the_largest_recent_lag_and_the_smallest_while_the_agent_skips_states():
    est = LatencyEstimator(window_ticks=4, max_ticks=3)
    assert est.ticks == 0 and est.late_ticks == 0
    est.observe(-1)  # nothing arrived yet: no information
    assert est.ticks == 0
    for lag in (0, 2, 0, 1):
        est.observe(lag)
    assert est.ticks == 2 and est.late_ticks == 0  # planned for: nothing late beyond it
    est.observe(9)
    assert est.ticks == 3  # capped
    for _ in range(4):
        est.observe(1)
    assert est.ticks == 1  # the old lags left the window
    est.observe(2, skipped_ticks=3)  # a busy agent: its lags are jitter, not a slow link
    # the smallest recent lag (every command had at least that); 2 - 1 late, and 3 states skipped in a row
    assert est.busy and est.ticks == 1 and est.late_ticks == 3
    est.observe(0)
    assert est.ticks == 0 and est.late_ticks == 3  # one command came in time: nothing to plan ahead for
    for _ in range(2):
        est.observe(2)
    assert est.busy and est.ticks == 0  # still within a window of the skip
    est.observe(2)
    assert not est.busy and est.ticks == 2 and est.late_ticks == 0  # the skip has left the window
    with pytest.raises(ValueError):
        LatencyEstimator(window_ticks=0)


def test_the_schedule_keeps_the_newest_plan_for_each_tick_and_reads_zero_where_none():
    sched = InputSchedule(8)
    sched.store(10, np.arange(12.0).reshape(3, 4))  # ticks 10, 11, 12
    sched.store(11, -np.ones((2, 4)))  # a newer solve covers 11 and 12
    np.testing.assert_array_equal(sched.at(10), [0, 1, 2, 3])
    np.testing.assert_array_equal(sched.at(11), -np.ones(4))
    np.testing.assert_array_equal(sched.at(12), -np.ones(4))
    np.testing.assert_array_equal(sched.at(13), np.zeros(4))
    np.testing.assert_array_equal(sched.at(18), np.zeros(4))  # same slot as 10, another tick
    sched.store(17, np.ones((20, 4)))  # longer than the ring: only what fits
    np.testing.assert_array_equal(sched.at(24), np.ones(4))


def test_prediction_ahead_is_the_linear_model_stepped_with_the_scheduled_inputs():
    model = LinearModel.hover(DT)
    rng = np.random.default_rng(3)
    x = rng.normal(scale=0.1, size=12)
    du = rng.normal(scale=0.01, size=(3, 4))
    sched = InputSchedule(10)
    sched.store(5, du)
    w = rng.normal(scale=1e-3, size=12)
    out = predict_ahead(model, x, sched, 5, 3, w)
    expected = x.copy()
    np.testing.assert_array_equal(out[0], x)
    for k in range(3):
        expected = model.a @ expected + model.b @ du[k] + w
        np.testing.assert_allclose(out[k + 1], expected, atol=1e-12)
    assert predict_ahead(model, x, sched, 5, 0).shape == (1, 12)


def test_the_actuator_flies_the_newest_command_covering_a_tick_at_the_row_planned_for_it():
    buf = CommandBuffer()
    assert buf.row_for(0) == (None, False)
    rows = np.arange(12.0).reshape(3, 4)  # ticks 10, 11, 12 (+ 13 holding the last row)

    def flown(tick):
        row, fresh = buf.row_for(tick)
        return (None if row is None else float(row[0])), fresh

    buf.add(10, rows)
    assert flown(9) == (None, False)  # never before the tick it aims at
    assert flown(10) == (0.0, True)
    assert [flown(t) for t in (11, 12, 13)] == [(4.0, False), (8.0, False), (8.0, False)]
    assert flown(14) == (None, False)  # used up: the world holds
    buf.add(13, np.full((1, 4), 7.0))  # arrived early for 13: 11 and 12 still fly the older plan
    assert flown(12) == (8.0, False)
    assert flown(13) == (7.0, True) and flown(14) == (7.0, False)  # a plain command covers the next tick too
    for tick in range(20, 24):  # only the last few are kept
        buf.add(tick, np.full((1, 4), float(tick)))
    assert flown(24) == (23.0, False) and flown(19) == (None, False)
    buf.clear()
    assert flown(13) == (None, False)


def test_a_delayed_pilot_plans_from_the_predicted_state_and_reports_from_the_measured_one():
    pilot = Pilot(0, [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], PilotConfig.paper(commands_ahead_ticks=4))
    state = np.zeros(12)
    state[POS] = [0.0, 0.0, 1.0]
    first = pilot.step(0, state, [], delay_ticks=0)
    assert first.aim_tick == 0 and first.lead_ticks == 0
    np.testing.assert_allclose(first.trajectory_m, first.result.states[:, POS])
    state[3] = 0.5  # moving at 0.5 m/s: two ticks ahead it is 2 cm further
    step = pilot.step(1, state, [], delay_ticks=2)
    assert step.aim_tick == 3 and step.lead_ticks == 2
    np.testing.assert_array_equal(step.trajectory_m[0], state[POS])  # stage 0 = the state's tick
    assert 0.015 < step.result.states[0, 0] - state[0] < 0.03
    np.testing.assert_allclose(step.trajectory_m[2:], step.result.states[:-2, POS])
    assert step.command_ahead.shape == (4, 4) and np.all(step.command_ahead >= 0)
    # what it expects to be flown at its own aim tick is what it sends as rpm
    np.testing.assert_allclose(pilot.model.mixer.rpm(pilot.model.params.hover_input + pilot.schedule.at(3)),
                               step.command, rtol=1e-9)


@pytest.mark.slow  # a long flight in this process (15-35 s on a busy 2-core machine)
def test_a_one_tick_command_delay_rocks_an_uncompensated_swap_and_not_a_compensated_one():
    starts, goals = circle_swap_points(2)

    def fly_and_tilt(link: Link):
        tilt = [0.0]

        def on_step(_tick, _i, _pilot, _step, state):
            tilt[0] = max(tilt[0], float(np.abs(state[ANG][:2]).max()))

        return fly(starts, goals, seconds=5.0, link=link, on_step=on_step), tilt[0]

    blind, blind_tilt = fly_and_tilt(Link(delay_ticks=1, compensate=False))
    assert blind_tilt > 0.5 and not blind.reached(goals, tol_m=0.05).any()  # past its tilt limit, still rocking
    aware, aware_tilt = fly_and_tilt(Link(delay_ticks=1))
    assert aware_tilt < 0.3 and aware.reached(goals, tol_m=0.05).all() and aware.failures == 0
    assert aware.min_separation_m >= 0.19


@pytest.mark.slow  # a long flight in this process (15-35 s on a busy 2-core machine)
def test_four_drones_swap_over_a_two_tick_lossy_link():
    starts, goals = circle_swap_points(4)
    run = fly(starts, goals, seconds=8.0, link=Link(delay_ticks=2, loss=0.1, seed=5))
    assert run.reached(goals).all(), run.positions_m[-1]
    assert run.min_separation_m >= 0.19, run.min_separation_m
    assert run.failures == 0


def knocked_over_state() -> np.ndarray:
    """Beyond the box: rolled past 0.5 rad and still turning fast, flying faster than 2 m/s."""
    x = np.zeros(12)
    x[POS] = [0.0, 0.0, 1.0]
    x[3] = 2.4
    x[ANG] = [0.55, 0.0, 0.0]
    x[RATE] = [6.0, 0.0, 0.0]
    return x


def test_soft_constraints_bring_a_drone_back_into_the_box_where_the_hard_box_is_infeasible():
    model = LinearModel.hover(DT)
    x0 = knocked_over_state()
    ref = steady_reference(20, np.array([0.0, 0.0, 1.0]))
    mpc = Mpc(model, MpcSettings(constraints="soft"))
    soft = mpc.solve(x0, ref)
    assert soft.ok, soft.status
    assert mpc.counters.box_relaxed == 1  # the box made it infeasible: solved again with the box soft
    assert soft.box_slack[0] > 0.05  # it cannot be inside at once ...
    assert np.all(soft.box_slack[10:] < 5e-3)  # ... but is back inside well within the horizon
    assert np.abs(soft.states[10:, ANG]).max() <= 0.5 + 5e-3
    hard = Mpc(model, MpcSettings(constraints="hard")).solve(x0, ref)
    assert not hard.ok and np.all(np.isfinite(hard.wrench))


def test_the_soft_box_is_not_used_in_ordinary_flight():
    model = LinearModel.hover(DT)
    mpc = Mpc(model, MpcSettings(constraints="soft"))
    x0 = np.zeros(12)
    x0[POS] = [0.0, 0.0, 1.0]
    result = mpc.solve(x0, steady_reference(20, np.array([1.0, -1.0, 1.5])))  # a 1.8 m step
    assert result.ok and result.box_slack.max() < 1e-9 and mpc.counters.box_relaxed == 0
    assert np.abs(result.states[:, ANG]).max() <= 0.5 + 1e-3


def test_after_skipped_ticks_the_guess_and_the_fallback_take_the_plan_from_where_time_has_got_to():
    model = LinearModel.hover(DT)
    mpc = Mpc(model, MpcSettings(max_neighbours=0))
    x0 = np.zeros(12)
    x0[POS] = [0.0, 0.0, 1.0]
    ref = steady_reference(20, np.array([1.0, 0.0, 1.0]))
    plan = mpc.solve(x0, ref)
    assert plan.ok
    mpc.set_advance(3)  # a busy agent answers three ticks later
    guess = mpc.ego_guess(plan.states[3])
    np.testing.assert_allclose(guess[1:18], plan.states[4:21, POS])
    far_off = plan.states[3].copy()
    far_off[6] += 0.05  # rolled 0.05 rad more than planned
    broken_ref = ref.copy()
    broken_ref[5, 0] = np.nan  # the solve fails: the fallback flies the plan three stages on, with feedback
    shifted = mpc.solve(far_off, broken_ref)
    assert not shifted.ok and shifted.fallback == "shifted"
    expected = model.params.hover_input + plan.inputs[3] - mpc.lqr.k @ (far_off - plan.states[3])
    thrust = np.clip(model.mixer.motor_thrusts(expected), 0, model.params.max_motor_thrust_n)
    np.testing.assert_allclose(shifted.wrench, model.mixer.wrench(thrust), atol=1e-12)
    assert shifted.wrench[1] < plan.inputs[3][1] + model.params.hover_input[1]  # it rolls back


def test_a_solve_stopped_by_its_budget_is_flown_only_when_nearly_converged():
    model = LinearModel.hover(DT)
    x0 = np.zeros(12)
    x0[POS] = [0.0, 0.0, 1.0]
    ref = steady_reference(20, np.array([2.0, -2.0, 2.0]))  # a cold start far off: many iterations
    tight = dict(max_neighbours=0, max_iter=10, max_iter_extended=10, check_termination=5)
    loose = Mpc(model, MpcSettings(**tight, budget_prim_res=10.0)).solve(x0, ref)
    assert loose.ok and loose.status == "budget reached"
    strict = Mpc(model, MpcSettings(**tight, budget_prim_res=1e-12)).solve(x0, ref)
    assert not strict.ok and strict.status == "maximum iterations reached"
