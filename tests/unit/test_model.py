import numpy as np
import pytest

from swarm.core.vehicle import CF2X, LinearModel, Mixer, NonlinearQuadrotor, continuous_hover_model, zero_order_hold


def rk4_linear(a, b, x, u, dt, steps=2000):
    h = dt / steps
    f = lambda z: a @ z + b @ u  # noqa: E731
    for _ in range(steps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


@pytest.mark.parametrize("dt_s", [1 / 48, 1 / 240, 0.1])
def test_zero_order_hold_equals_integration_of_the_continuous_model(dt_s):
    a, b = continuous_hover_model()
    ad, bd = zero_order_hold(a, b, dt_s)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = rng.normal(size=12)
        u = rng.normal(size=4) * np.array([0.1, 1e-4, 1e-4, 1e-5])
        np.testing.assert_allclose(ad @ x + bd @ u, rk4_linear(a, b, x, u, dt_s), rtol=1e-9, atol=1e-9)


def test_zero_order_hold_is_not_forward_euler():
    a, b = continuous_hover_model()
    ad, _ = zero_order_hold(a, b, 1 / 48)
    # position picks up the second-order term dt^2/2 * g from pitch, which Euler drops
    assert ad[0, 7] == pytest.approx(CF2X.gravity_mps2 * (1 / 48) ** 2 / 2, rel=1e-6)


def test_mixer_round_trips_between_wrench_thrust_and_rpm():
    mixer = Mixer()
    rng = np.random.default_rng(2)
    for _ in range(20):
        thrust = rng.uniform(0.01, CF2X.max_motor_thrust_n, size=4)
        wrench = mixer.wrench(thrust)
        np.testing.assert_allclose(mixer.motor_thrusts(wrench), thrust, rtol=1e-12)
        np.testing.assert_allclose(mixer.wrench_from_rpm(mixer.rpm(wrench)), wrench, rtol=1e-9, atol=1e-15)


def test_mixer_follows_the_cf2x_motor_layout():
    mixer = Mixer()
    d = CF2X.arm_m / np.sqrt(2)
    assert d == pytest.approx(0.028, abs=1e-4)
    km_kf = CF2X.km_nm_per_rpm2 / CF2X.kf_n_per_rpm2
    # motor 0 at (+d, -d): pushes roll negative (tau_x = y F) and pitch negative (tau_y = -x F)
    np.testing.assert_allclose(mixer.wrench(np.array([1.0, 0, 0, 0])), [1.0, -d, -d, -km_kf], rtol=1e-6)
    np.testing.assert_allclose(mixer.wrench(np.array([0, 0, 0, 1.0])), [1.0, d, -d, km_kf], rtol=1e-6)
    # yaw = KM/KF * (-F0 + F1 - F2 + F3)
    np.testing.assert_allclose(mixer.wrench(np.ones(4))[3], 0.0, atol=1e-15)


def test_limits_match_the_constants():
    assert CF2X.max_rpm == pytest.approx(21703, abs=2)
    assert CF2X.hover_rpm == pytest.approx(14468, abs=2)
    assert 4 * CF2X.max_motor_thrust_n == pytest.approx(0.595, abs=1e-3)
    rpm = Mixer().rpm(np.array([10.0, 1.0, 1.0, 1.0]))  # far beyond the motors: clipped
    assert np.all(rpm <= CF2X.max_rpm + 1e-9) and np.all(rpm >= 0)


def test_hover_input_holds_the_nonlinear_model_still():
    plant = NonlinearQuadrotor()
    x = np.zeros(12)
    x[2] = 1.0
    for _ in range(480):
        x = plant.step(x, CF2X.hover_input, 1 / 48)
    np.testing.assert_allclose(x, np.r_[0, 0, 1.0, np.zeros(9)], atol=1e-9)


def test_linear_model_matches_the_nonlinear_one_near_hover():
    model = LinearModel.hover(1 / 48)
    plant = NonlinearQuadrotor()
    x = np.zeros(12)
    x[6:9] = [0.01, -0.02, 0.03]
    x[9:] = [0.05, 0.02, -0.01]
    du = np.array([0.01, 1e-6, -1e-6, 0])
    lin = model.a @ x + model.b @ du
    non = plant.step(x, CF2X.hover_input + du, 1 / 48)
    # second-order terms (products of small angles and rates) are all the linear model leaves out
    np.testing.assert_allclose(non, lin, atol=5e-4)
    assert np.linalg.norm(non - lin) < 0.05 * np.linalg.norm(lin - x)


def test_heavier_plant_sinks_at_nominal_hover():
    plant = NonlinearQuadrotor(mass_kg=1.2 * CF2X.mass_kg)
    x = np.zeros(12)
    x[2] = 1.0
    for _ in range(48):
        x = plant.step(x, CF2X.hover_input, 1 / 48)
    assert x[2] < 1.0 - 0.5 * 0.2 / 1.2 * CF2X.gravity_mps2 * 0.9


def test_bad_control_period_is_rejected():
    with pytest.raises(ValueError):
        LinearModel.hover(0.0)


def test_attitude_first_mixing_is_plain_mixing_while_the_motors_can_do_it():
    mixer = Mixer(CF2X)
    wrench = CF2X.hover_input + np.array([0.05, 1e-4, -2e-4, 5e-5])
    assert np.allclose(mixer.attitude_first_thrusts(wrench), mixer.motor_thrusts(wrench))
    assert np.allclose(mixer.attitude_first_rpm(wrench), mixer.rpm(wrench))


@pytest.mark.parametrize("wrench", [
    [0.75, -0.0046, 0.0135, 0.0016],  # more thrust and torque than the motors have
    [0.05, 0.004, -0.003, 0.003],  # torque asked near zero thrust
    [0.6, 0.0, 0.0, 0.01],  # a yaw torque no motor split can give
    [2.0, 0.02, 0.02, 0.02],
])
def test_attitude_first_mixing_gives_up_thrust_then_yaw_before_roll_and_pitch(wrench):
    mixer = Mixer(CF2X)
    f_max = CF2X.max_motor_thrust_n
    wrench = np.array(wrench)
    thrusts = mixer.attitude_first_thrusts(wrench)
    assert np.all(thrusts >= 0.0) and np.all(thrusts <= f_max + 1e-12)
    got = mixer.wrench(thrusts)
    rp_spread = np.ptp(mixer.wrench_to_thrust[:, 1:3] @ wrench[1:3])
    if rp_spread <= f_max:  # roll and pitch torque kept exactly whenever the motors can give them
        assert np.allclose(got[1:3], wrench[1:3], atol=1e-9)
    else:  # else scaled down together, their direction kept
        assert np.allclose(got[1:3] / np.linalg.norm(got[1:3]), wrench[1:3] / np.linalg.norm(wrench[1:3]))
    assert 0.0 <= got[3] / wrench[3] <= 1.0 + 1e-9  # yaw: the same sign, at most what was asked
    clipped = mixer.wrench(mixer.saturated_thrusts(wrench))  # per-motor clipping loses roll/pitch here
    assert np.linalg.norm(got[1:3] - wrench[1:3]) <= np.linalg.norm(clipped[1:3] - wrench[1:3]) + 1e-12
