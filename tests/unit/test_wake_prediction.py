"""agents.control.wake: the neighbours' wakes over the horizon, and the pilot that lifts before them."""

from __future__ import annotations

import dataclasses

import numpy as np

from agents.control.config import pilot_config
from agents.control.pilot import Pilot
from agents.control.planes import NeighbourTrack
from agents.control.wake import near_rows, wake_accel_mps2
from swarm.core.scenario import load_scenario, with_overrides
from swarm.core.vehicle import CF2X
from swarm.core.wake import wake_force_n, wake_velocity_mps


def test_the_predicted_push_is_the_wake_of_each_neighbour_above_at_each_stage():
    stages = 5
    ego = np.zeros((stages, 3))
    ego[:, 0] = np.linspace(-0.4, 0.4, stages)  # passing under
    above = np.zeros((stages, 1, 3))
    above[:, 0, 2] = 0.3  # hovering 0.3 m up at the origin
    accel = wake_accel_mps2(ego, above, CF2X.weight_n, CF2X.mass_kg)
    expected = -wake_force_n(wake_velocity_mps(np.full(stages, 0.3), np.abs(ego[:, 0]), np.full(stages, CF2X.weight_n)))
    # (beyond the wake's reach, swarm.core.wake.wake_reach_m, a push under 1e-6 of the axis' is left out)
    np.testing.assert_allclose(accel, expected / CF2X.mass_kg, atol=1e-6 * np.abs(expected).max() / CF2X.mass_kg)
    assert accel[stages // 2] == accel.min() < 0  # strongest right under it
    beside = above.copy()
    beside[:, 0, 2] = 0.0
    beside[:, 0, 1] = 0.25
    assert np.all(wake_accel_mps2(ego, beside, CF2X.weight_n, CF2X.mass_kg) == 0)
    assert wake_accel_mps2(ego, np.zeros((stages, 0, 3)), CF2X.weight_n, CF2X.mass_kg).shape == (stages,)
    assert list(near_rows(np.array([[0.5, 0, 1], [3.0, 0, 1]]), np.zeros(3))) == [0]


def test_a_pilot_that_predicts_the_wake_above_it_asks_for_more_thrust_at_once():
    # (planes a ball: stretched out of the wake they would push the lower drone away, not just lift it)
    scenario = with_overrides(load_scenario("hover"), aero=True, vertical_scale=1.0)
    start, goal = [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]
    above = NeighbourTrack(drone_id=1, position_m=np.array([0.0, 0.0, 1.3]), velocity_mps=np.zeros(3), state_tick=0)
    state = np.r_[start, np.zeros(9)]
    thrust = {}
    for predict in (True, False):
        config = dataclasses.replace(pilot_config(scenario), predict_wakes=predict)
        step = Pilot(0, start, goal, config).step(0, state, [above])
        assert step.result.ok
        thrust[predict] = step.result.wrench[0]
    push = wake_force_n(wake_velocity_mps(np.array(0.3), np.array(0.0), np.array(CF2X.weight_n)))
    assert thrust[True] - thrust[False] > 0.5 * push  # most of the push met by the first command already


def test_the_run_s_planes_stretch_out_of_the_wakes_only_where_there_are_wakes_and_unless_told():
    from agents.control.config import PLANE_RADIUS_FACTOR
    from swarm.core.wake import wake_vertical_scale

    scenario = load_scenario("swap4")
    assert scenario.world.aero and scenario.mpc.vertical_scale is None  # the defaults
    radius = PLANE_RADIUS_FACTOR * scenario.mpc.safety_radius_m
    assert pilot_config(scenario).planes.vertical_scale == wake_vertical_scale(radius, CF2X.weight_n) > 1.2
    assert pilot_config(with_overrides(scenario, aero=False)).planes.vertical_scale == 1.0
    assert pilot_config(with_overrides(scenario, vertical_scale=1.2)).planes.vertical_scale == 1.2


def _pass_under(predict: bool) -> np.ndarray:
    """Height error (m) per tick of a pilot hovering 0.25 m under a neighbour that passes over it at
    0.5 m/s, on the pilot's own linear model plus the wake's push; the pilot is told what was flown
    (as the world tells an agent), so its observer judges the step by what really went in."""
    scenario = with_overrides(load_scenario("hover"), aero=True, vertical_scale=1.0)
    config = dataclasses.replace(pilot_config(scenario), predict_wakes=predict)
    start = np.array([0.0, 0.0, 1.25])
    pilot = Pilot(1, start, start, config)
    model, dt_s, n = pilot.model, config.dt_s, config.mpc.horizon
    x = np.zeros(12)
    x[:3] = start
    flown, errors = None, []
    for tick in range(150):
        above_x = -1.5 + 0.5 * tick * dt_s
        plan = np.array([[above_x + 0.5 * k * dt_s, 0.0, 1.5] for k in range(n + 1)])
        track = NeighbourTrack(0, plan[0], np.array([0.5, 0.0, 0.0]), tick, plan, tick - 1)
        command = pilot.step(tick, x, [track], flown_wrench=flown).command
        flown = command.copy()
        offsets_m = np.abs(above_x + 0.5 * dt_s * np.linspace(0.0, 1.0, 11))  # through the step
        push_n = wake_force_n(wake_velocity_mps(np.full(11, 1.5 - x[2]), offsets_m, np.full(11, CF2X.weight_n))).mean()
        wake = model.disturbance_b @ np.array([0.0, 0.0, -push_n / CF2X.mass_kg])
        x = model.a @ x + model.b @ (command - model.params.hover_input) + wake
        errors.append(x[2] - start[2])
    return np.array(errors)


def test_a_pilot_told_what_was_flown_does_not_count_the_predicted_wake_twice():
    # The observer once judged the flown step without the wake it expected: it learnt the wake the
    # MPC was told of too, and the pilot rose by as much as it would have sunk (0.5 mm down, 17 up).
    predicted, unpredicted = _pass_under(True), _pass_under(False)
    assert unpredicted.min() < -0.015  # the wake is felt: ~2 cm down without the prediction
    assert np.abs(predicted).max() < 0.3 * np.abs(unpredicted).max()
    assert predicted.max() < 0.006  # no lift past it
