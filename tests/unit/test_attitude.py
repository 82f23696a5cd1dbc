"""The attitude interface's pure part: the drone's attitude loop, the model of the drone flown through
it, and the output MPC on that model (swarm.core.attitude, agents.control)."""

import numpy as np
import pytest

from agents.control.config import REALTIME_SOLVE_SHARE, pilot_config
from agents.control.mpc import OutputMpc
from agents.control.pilot import Pilot, PilotConfig
from agents.control.planes import PlaneSet
from agents.control.qp import MpcSettings
from swarm.core.attitude import (
    MAX_TILT_SETPOINT_RAD,
    AttitudeLoop,
    FirmwarePlant,
    attitude_model,
    setpoint_limits,
)
from swarm.core.choices import Clock, ControlInterface
from swarm.core.scenario import load_scenario, with_overrides
from swarm.core.vehicle import CF2X, POS, LinearModel, Mixer, NonlinearQuadrotor

PHYSICS_DT = 1.0 / 240.0


def hover_state(position):
    x = np.zeros(12)
    x[POS] = position
    return x


def roll_step(plant, roll_rad, seconds):
    """Roll angle over time after a roll setpoint step from hover."""
    x = hover_state([0.0, 0.0, 1.0])
    setpoint = np.array([CF2X.weight_n, roll_rad, 0.0, 0.0])
    angles = []
    for _ in range(int(round(seconds / PHYSICS_DT))):
        x = plant.step(x, setpoint, PHYSICS_DT)
        angles.append(x[6])
    return np.array(angles)


def test_the_attitude_loop_settles_a_tilt_step_within_its_bandwidth_on_the_nonlinear_plant():
    roll = roll_step(FirmwarePlant(), 0.3, 0.5)
    t = PHYSICS_DT * np.arange(1, len(roll) + 1)
    rise_s = t[np.argmax(roll >= 0.9 * 0.3)]
    # omega_n 25 rad/s, damping 0.9: 90 % in about 1.7 / omega_n
    assert 0.03 < rise_s < 0.15
    assert roll.max() < 0.3 * 1.05  # (almost) no overshoot
    assert abs(roll[-1] - 0.3) < 0.005


def test_the_attitude_loop_clips_setpoints_to_its_limits():
    roll = roll_step(FirmwarePlant(), 1.2, 0.6)
    assert abs(roll[-1] - MAX_TILT_SETPOINT_RAD) < 0.01


def test_the_loop_saturates_per_motor_and_keeps_roll_and_pitch_first():
    loop = AttitudeLoop()
    f_max = CF2X.max_motor_thrust_n
    rng = np.random.default_rng(3)
    euler = rng.uniform(-0.8, 0.8, (200, 3))
    rates = rng.uniform(-20.0, 20.0, (200, 3))
    lower, upper = setpoint_limits()
    setpoints = rng.uniform(lower, upper, (200, 4))
    wrench = loop.wrench(euler, rates, setpoints)
    thrusts = loop.mixer.attitude_first_thrusts(wrench)
    assert thrusts.shape == (200, 4)
    assert np.all(thrusts >= 0.0) and np.all(thrusts <= f_max + 1e-12)
    # row by row the same as the one-drone mixer
    for row in range(0, 200, 17):
        np.testing.assert_allclose(thrusts[row], Mixer().attitude_first_thrusts(wrench[row]), atol=1e-12)
    # a demand the motors can meet is met exactly
    feasible = loop.wrench(np.zeros((1, 3)), np.array([[0.5, -0.5, 0.2]]), np.array([[CF2X.weight_n, 0.0, 0.0, 0.0]]))
    np.testing.assert_allclose(loop.mixer.wrench(loop.mixer.attitude_first_thrusts(feasible)[0]), feasible[0],
                               atol=1e-12)


@pytest.mark.parametrize("control_hz", [48, 24, 12])
def test_the_closed_loop_model_predicts_the_nonlinear_plant_with_its_attitude_loop(control_hz):
    dt = 1.0 / control_hz
    model = attitude_model(dt, PHYSICS_DT)
    assert model.interface is ControlInterface.ATTITUDE
    plant = FirmwarePlant(PHYSICS_DT)
    rng = np.random.default_rng(control_hz)
    x = hover_state([0.0, 0.0, 1.0])
    x_lin = x.copy()
    worst_m = 0.0
    for _ in range(int(round(1.0 / dt))):  # one second of random small setpoints
        du = np.array([rng.normal(0, 0.02), rng.normal(0, 0.08), rng.normal(0, 0.08), rng.normal(0, 0.3)])
        x = plant.step(x, CF2X.hover_input + du, dt)
        x_lin = model.a @ x_lin + model.b @ du
        worst_m = max(worst_m, float(np.abs(x[POS] - x_lin[POS]).max()))
    assert worst_m < 0.02
    # and it is not the motor interface's model: an open-loop tilt there has no attitude loop
    motors = LinearModel.hover(dt)
    assert not np.allclose(motors.a, model.a)


def test_a_control_period_that_is_not_whole_physics_steps_is_refused():
    with pytest.raises(ValueError, match="whole number"):
        attitude_model(1.0 / 50.0, PHYSICS_DT)


def fly_circle(interface, control_hz, plant):
    dt = 1.0 / control_hz
    model = LinearModel.hover(dt) if interface is ControlInterface.MOTORS else attitude_model(dt, PHYSICS_DT)
    settings = MpcSettings(max_neighbours=0)
    ctl = OutputMpc(model, settings)
    t = np.arange(0, 10, dt)
    omega = 0.5 / 0.6
    path = np.c_[0.6 * np.cos(omega * t), 0.6 * np.sin(omega * t), np.full_like(t, 1.0)]
    vel = np.c_[-0.5 * np.sin(omega * t), 0.5 * np.cos(omega * t), np.zeros_like(t)]
    x = hover_state(path[0])
    n = settings.horizon
    errors = []
    for k in range(len(t) - n - 1):
        r = ctl.step(x, path[k : k + n + 1], vel[k : k + n + 1])
        assert r.ok
        x = plant.step(x, r.wrench, dt)
        errors.append(np.linalg.norm(x[POS] - path[k + 1]))
    settled = np.array(errors[int(round(2.0 / dt)):])
    return float(np.sqrt(np.mean(settled**2)))


@pytest.mark.parametrize("control_hz", [48, 24, 12])
def test_the_attitude_mpc_tracks_a_moving_circle_about_as_well_as_the_motor_mpc(control_hz):
    motors_rms = fly_circle(ControlInterface.MOTORS, 48, NonlinearQuadrotor())
    attitude_rms = fly_circle(ControlInterface.ATTITUDE, control_hz, FirmwarePlant(PHYSICS_DT))
    assert attitude_rms < 0.03
    assert attitude_rms <= 1.5 * motors_rms


def test_a_heavier_drone_flown_by_setpoints_climbs_back_to_its_goal():
    dt = 1.0 / 24.0
    goal = np.array([0.5, 0.0, 1.0])
    pilot = Pilot(0, goal, goal, PilotConfig.paper(dt_s=dt, interface=ControlInterface.ATTITUDE))
    plant = FirmwarePlant(PHYSICS_DT, mass_kg=1.2 * CF2X.mass_kg)
    x = hover_state(goal)
    lowest = x[2]
    for tick in range(int(6.0 / dt)):
        x = plant.step(x, pilot.step(tick, x, []).command, dt)
        lowest = min(lowest, x[2])
    assert lowest < goal[2] - 0.005  # it did sag at first
    assert np.linalg.norm(x[POS] - goal) < 0.01
    assert pilot.observer.estimate_mps2[2] < -1.0  # it learnt the missing thrust


def test_an_infeasible_hard_problem_still_returns_a_bounded_setpoint():
    dt = 1.0 / 24.0
    model = attitude_model(dt, PHYSICS_DT)
    settings = MpcSettings(max_neighbours=1, constraints="hard")
    ctl = OutputMpc(model, settings)
    n = settings.horizon
    x = hover_state([0.0, 0.0, 1.0])
    # from stage 2 on, a plane 5 m beyond the drone: no input can keep it (stage 1's it keeps, so this is
    # no drone already inside a margin, whose planes the MPC would soften)
    planes = PlaneSet.empty(n, 1, np.ones(3))
    planes.anchors_scaled[:, 0, 0] = 5.0
    planes.anchors_scaled[0, 0, 0] = -5.0
    planes.active[:] = True
    planes.neighbour_ids[:] = 7
    ref = np.tile(x[POS], (n + 1, 1))
    result = ctl.step(x, ref, None, planes)
    # its first step: no plan of its own to shift, and a neighbour's planes active: it brakes where it is
    assert not result.ok and result.fallback == "brake"
    lower, upper = setpoint_limits()
    assert np.all(np.isfinite(result.wrench))
    assert np.all(result.wrench >= lower - 1e-9) and np.all(result.wrench <= upper + 1e-9)
    assert np.all(np.abs(result.wrench[1:3]) <= MAX_TILT_SETPOINT_RAD)


@pytest.mark.parametrize("interface, ahead", [(ControlInterface.ATTITUDE, 3), (ControlInterface.MOTORS, 0)])
def test_the_pilot_config_budgets_realtime_solves_and_sends_setpoints_ahead_only_for_the_attitude_loop(interface, ahead):
    scenario = with_overrides(load_scenario("swap4"), interface=interface, control_hz=48)
    lockstep, realtime = pilot_config(scenario), pilot_config(scenario, Clock.REALTIME)
    assert lockstep.mpc.time_limit_s is None  # lockstep runs stay deterministic
    assert realtime.mpc.time_limit_s == pytest.approx(REALTIME_SOLVE_SHARE / 48)
    assert lockstep.commands_ahead_ticks == realtime.commands_ahead_ticks == ahead
    step = Pilot(0, [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], realtime).step(0, np.r_[0.0, 0.0, 1.0, np.zeros(9)], [])
    assert step.result.ok and step.command_ahead.shape == (ahead, 4)


def test_the_observer_key_turns_the_pilot_s_disturbance_observer_off():
    on = Pilot(0, [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], pilot_config(load_scenario("hover")))
    off = Pilot(0, [0.0, 0.0, 1.0], [1.0, 0.0, 1.0], pilot_config(with_overrides(load_scenario("hover"), observer=False)))
    assert on.observer is not None and off.observer is None
