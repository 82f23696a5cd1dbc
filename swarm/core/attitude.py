"""The drone's own attitude loop (its firmware), and the linear model of the drone flown through it.

Setpoint layout (4): [thrust_n, roll_rad, pitch_rad, yaw_rate_radps]: collective thrust along body z
(absolute, N), Z-Y-X roll and pitch angles, body yaw rate. The loop is a cascade like the Crazyflie's
on-board controller: the angle error makes a rate setpoint (P), the rate error an angular acceleration
(P), the inertia turns that into torque; yaw is flown by its rate alone. It runs at physics rate and
saturates per motor through the attitude-first mixer. Linearised at hover each tilt axis is

    theta'' = k_rate (k_angle (theta_sp - theta) - theta'),  omega_n^2 = k_rate k_angle, 2 zeta omega_n = k_rate

so the gains are given as a natural frequency and a damping. The MPC of the attitude interface plans on
`attitude_model`: the hover linearisation closed by this loop, stepped exactly as the world steps it
(the loop's discrete law at each physics step, the setpoint held over the control period).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm.core.choices import ControlInterface
from swarm.core.vehicle import (
    ANG,
    CF2X,
    N_INPUTS,
    N_STATES,
    PHYSICS_HZ,
    RATE,
    DroneParams,
    LinearModel,
    Mixer,
    NonlinearQuadrotor,
    continuous_hover_model,
    disturbance_zoh,
    zero_order_hold,
)

# The setpoints the loop takes (it clips to these; the world refuses commands beyond them).
MAX_TILT_SETPOINT_RAD = 0.6
MAX_YAW_RATE_SETPOINT_RADPS = 3.5  # 200 deg/s, the Crazyflie's default yaw-rate limit


@dataclass(frozen=True)
class AttitudeGains:
    """Tilt: natural frequency (rad/s) and damping of the linearised closed loop; yaw: rate gain (1/s).

    25 rad/s (4 Hz) with damping 0.9 holds a 0.3 rad step within 0.15 s on the nonlinear plant with no
    overshoot worth the name, and stays well inside what 240 Hz can do (omega_n dt = 0.1)."""

    tilt_natural_radps: float = 25.0
    tilt_damping: float = 0.9
    yaw_rate_gain_per_s: float = 15.0

    @property
    def rate_gain_per_s(self) -> float:
        return 2.0 * self.tilt_damping * self.tilt_natural_radps

    @property
    def angle_gain_per_s(self) -> float:
        return self.tilt_natural_radps**2 / self.rate_gain_per_s


DEFAULT_GAINS = AttitudeGains()


def setpoint_limits(params: DroneParams = CF2X) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) (4,) absolute setpoints the loop takes: thrust up to all four motors at full speed."""
    tilt, yaw_rate = MAX_TILT_SETPOINT_RAD, MAX_YAW_RATE_SETPOINT_RADPS
    return (np.array([0.0, -tilt, -tilt, -yaw_rate]),
            np.array([4.0 * params.max_motor_thrust_n, tilt, tilt, yaw_rate]))


class AttitudeLoop:
    """The firmware's attitude controller for many drones at once (rows are drones)."""

    def __init__(self, params: DroneParams = CF2X, gains: AttitudeGains = DEFAULT_GAINS):
        self.params = params
        self.gains = gains
        self.mixer = Mixer(params)
        self.lower, self.upper = setpoint_limits(params)
        inertia = np.diag(params.inertia_kgm2)
        k_rate, k_angle = gains.rate_gain_per_s, gains.angle_gain_per_s
        self._tilt_angle_gain = inertia[:2] * k_rate * k_angle  # N m per rad of error
        self._tilt_rate_gain = inertia[:2] * k_rate  # N m per rad/s
        self._yaw_rate_gain = inertia[2] * gains.yaw_rate_gain_per_s

    def wrench(self, euler_rad: np.ndarray, body_rates_radps: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
        """(n, 4) [T, tau_x, tau_y, tau_z] asked of the motors for (n, 4) setpoints (clipped to the limits)."""
        sp = np.minimum(np.maximum(setpoints, self.lower), self.upper)
        out = np.empty_like(sp)
        out[:, 0] = sp[:, 0]
        out[:, 1:3] = self._tilt_angle_gain * (sp[:, 1:3] - euler_rad[:, :2]) - self._tilt_rate_gain * body_rates_radps[:, :2]
        out[:, 3] = self._yaw_rate_gain * (sp[:, 3] - body_rates_radps[:, 2])
        return out

    def rpm(self, euler_rad: np.ndarray, body_rates_radps: np.ndarray, setpoints: np.ndarray) -> np.ndarray:
        """(n, 4) motor speeds, saturated attitude first."""
        return self.mixer.attitude_first_rpm(self.wrench(euler_rad, body_rates_radps, setpoints))

    def linear_feedback(self) -> tuple[np.ndarray, np.ndarray]:
        """(K_x (4, 12), K_u (4, 4)): the deviation wrench as K_x x + K_u du near hover."""
        k_x = np.zeros((N_INPUTS, N_STATES))
        k_u = np.zeros((N_INPUTS, N_INPUTS))
        k_u[0, 0] = 1.0
        for axis in range(2):
            k_x[1 + axis, ANG.start + axis] = -self._tilt_angle_gain[axis]
            k_x[1 + axis, RATE.start + axis] = -self._tilt_rate_gain[axis]
            k_u[1 + axis, 1 + axis] = self._tilt_angle_gain[axis]
        k_x[3, RATE.start + 2] = -self._yaw_rate_gain
        k_u[3, 3] = self._yaw_rate_gain
        return k_x, k_u


def attitude_model(dt_s: float, physics_dt_s: float, params: DroneParams = CF2X,
                   gains: AttitudeGains = DEFAULT_GAINS) -> LinearModel:
    """The attitude interface's model at control period dt_s (a whole number of physics steps): each
    physics step x+ = (A_s + B_s K_x) x + B_s K_u du, composed over the period."""
    substeps = int(round(dt_s / physics_dt_s))
    if substeps < 1 or abs(substeps * physics_dt_s - dt_s) > 1e-9:
        raise ValueError(f"the control period {dt_s} s is not a whole number of physics steps of {physics_dt_s} s")
    a_c, b_c = continuous_hover_model(params)
    a_s, b_s = zero_order_hold(a_c, b_c, physics_dt_s)
    e_s = disturbance_zoh(a_c, physics_dt_s)
    k_x, k_u = AttitudeLoop(params, gains).linear_feedback()
    step_a, step_b = a_s + b_s @ k_x, b_s @ k_u
    a, b, e = np.eye(N_STATES), np.zeros((N_STATES, N_INPUTS)), np.zeros((N_STATES, 3))
    for _ in range(substeps):
        a, b, e = step_a @ a, step_a @ b + step_b, step_a @ e + e_s
    lower, upper = setpoint_limits(params)
    hover = params.hover_input
    return LinearModel(a=a, b=b, dt_s=dt_s, params=params, interface=ControlInterface.ATTITUDE, disturbance_b=e,
                       input_matrix=np.eye(N_INPUTS), input_lower=lower - hover, input_upper=upper - hover,
                       input_scale=np.array([params.weight_n, MAX_TILT_SETPOINT_RAD, MAX_TILT_SETPOINT_RAD,
                                             MAX_YAW_RATE_SETPOINT_RADPS]))


class FirmwarePlant:
    """The nonlinear plant flown through the attitude loop at physics rate: a test plant for the
    attitude interface (no PyBullet). step() takes absolute setpoints held over dt_s."""

    def __init__(self, physics_dt_s: float = 1.0 / PHYSICS_HZ, params: DroneParams = CF2X,
                 gains: AttitudeGains = DEFAULT_GAINS, mass_kg: float | None = None,
                 force_world_n: np.ndarray | None = None):
        self.physics_dt_s = physics_dt_s
        self.loop = AttitudeLoop(params, gains)
        self.body = NonlinearQuadrotor(params, mass_kg=mass_kg, force_world_n=force_world_n, substeps=1)

    def step(self, state: np.ndarray, setpoint: np.ndarray, dt_s: float) -> np.ndarray:
        x = np.asarray(state, float).copy()
        sp = np.asarray(setpoint, float)[None, :]
        for _ in range(int(round(dt_s / self.physics_dt_s))):
            thrusts = self.loop.mixer.attitude_first_thrusts(self.loop.wrench(x[None, ANG], x[None, RATE], sp))[0]
            x = self.body.step(x, self.loop.mixer.wrench(thrusts), self.physics_dt_s)
        return x
