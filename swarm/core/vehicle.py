"""Crazyflie 2.x ("cf2x") quadrotor: constants, mixer, linear hover model and a nonlinear test plant.

State layout (12): [x y z, vx vy vz, roll pitch yaw, p q r] — world-frame position (m) and velocity
(m/s), Z-Y-X Euler angles (rad), body angular rates (rad/s).
Input layout (4) of the motor interface: [T, tau_x, tau_y, tau_z] — total thrust (N) and body torques
(N m); of the attitude interface (swarm.core.attitude): [T, roll, pitch, yaw rate] setpoints (N, rad,
rad/s) for the drone's own attitude loop. Linear models work in deviation coordinates
du = u - u_hover, u_hover = [m g, 0, 0, 0] for both, so gravity drops out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg import expm

from swarm.core.choices import ControlInterface

N_STATES = 12
N_INPUTS = 4
POS = slice(0, 3)
VEL = slice(3, 6)
ANG = slice(6, 9)
RATE = slice(9, 12)

# The flight envelope the controllers keep (the MPC's state box, the world's hover hold) and the speed a
# neighbour is assumed to be able to fly unseen (the planes' growth with data age)
MAX_SPEED_MPS = 2.0
MAX_TILT_RAD = 0.5
# PyBullet's step rate, at which the drones' own attitude loops run too ([world] physics_hz's default)
PHYSICS_HZ = 240


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class DroneParams:
    """Physical constants of one quadrotor (defaults: Bitcraze Crazyflie 2.x, X configuration).

    What follows from them is computed once per instance (the control loops read it every tick);
    the arrays are read-only."""

    mass_kg: float = 0.027
    arm_m: float = 0.0397
    ixx_kgm2: float = 1.4e-5
    iyy_kgm2: float = 1.4e-5
    izz_kgm2: float = 2.17e-5
    kf_n_per_rpm2: float = 3.16e-10
    km_nm_per_rpm2: float = 7.94e-12
    thrust_to_weight: float = 2.25
    gravity_mps2: float = 9.8
    collision_radius_m: float = 0.06
    collision_height_m: float = 0.025

    @cached_property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @cached_property
    def inertia_kgm2(self) -> np.ndarray:
        return _read_only(np.diag([self.ixx_kgm2, self.iyy_kgm2, self.izz_kgm2]))

    @cached_property
    def max_rpm(self) -> float:
        return float(np.sqrt(self.thrust_to_weight * self.weight_n / (4.0 * self.kf_n_per_rpm2)))

    @cached_property
    def hover_rpm(self) -> float:
        return float(np.sqrt(self.weight_n / (4.0 * self.kf_n_per_rpm2)))

    @cached_property
    def max_motor_thrust_n(self) -> float:
        return self.kf_n_per_rpm2 * self.max_rpm**2

    @cached_property
    def yaw_per_thrust_m(self) -> float:
        """Yaw drag torque per newton of thrust of one motor (KM/KF)."""
        return self.km_nm_per_rpm2 / self.kf_n_per_rpm2

    @cached_property
    def motor_positions_m(self) -> np.ndarray:
        """(4, 2) body-frame (x, y) of motors 0..3, the gym-pybullet-drones cf2x layout."""
        d = self.arm_m / np.sqrt(2.0)
        return _read_only(np.array([[d, -d], [-d, -d], [-d, d], [d, d]]))

    @cached_property
    def motor_yaw_signs(self) -> np.ndarray:
        """Sign of each motor's drag torque about body z: tau_z = KM/KF * (-F0 + F1 - F2 + F3)."""
        return _read_only(np.array([-1.0, 1.0, -1.0, 1.0]))

    @cached_property
    def hover_input(self) -> np.ndarray:
        return _read_only(np.array([self.weight_n, 0.0, 0.0, 0.0]))


CF2X = DroneParams()


class Mixer:
    """Linear map between per-motor thrusts F (N) and the wrench u = [T, tau_x, tau_y, tau_z].

    tau = sum_i r_i x (0, 0, F_i) gives tau_x = sum y_i F_i and tau_y = -sum x_i F_i.
    """

    def __init__(self, params: DroneParams = CF2X):
        self.params = params
        xy = params.motor_positions_m
        self.thrust_to_wrench = np.vstack(
            [np.ones(4), xy[:, 1], -xy[:, 0], params.yaw_per_thrust_m * params.motor_yaw_signs]
        )
        self.wrench_to_thrust = np.linalg.inv(self.thrust_to_wrench)

    def wrench(self, motor_thrust_n: np.ndarray) -> np.ndarray:
        return self.thrust_to_wrench @ motor_thrust_n

    def motor_thrusts(self, wrench: np.ndarray) -> np.ndarray:
        return self.wrench_to_thrust @ wrench

    def saturated_thrusts(self, wrench: np.ndarray) -> np.ndarray:
        """(4,) per-motor thrusts (N) for a wrench, each clipped to what a motor can give: [0, F_max]."""
        return np.clip(self.motor_thrusts(wrench), 0.0, self.params.max_motor_thrust_n)

    def saturate(self, wrench: np.ndarray) -> np.ndarray:
        """The wrench the motors really produce when asked for `wrench` (per-motor saturation)."""
        return self.wrench(self.saturated_thrusts(wrench))

    def rpm(self, wrench: np.ndarray) -> np.ndarray:
        """Motor speeds (rpm) for a wrench, each clipped to [0, MAX_RPM]."""
        return np.sqrt(self.saturated_thrusts(wrench) / self.params.kf_n_per_rpm2)

    def attitude_first_thrusts(self, wrench: np.ndarray) -> np.ndarray:
        """Per-motor thrusts (N) in [0, F_max] for one wrench (4,) or many (n, 4), giving up what the
        motors cannot do in the order flight firmware does: collective thrust first, then yaw torque,
        roll and pitch torque last. Clipping each motor instead gives up roll and pitch with the rest,
        and a drone asked for more than its motors have (a recovery from a fast, tilted, spinning
        state) flips."""
        w = np.asarray(wrench, float)
        many = np.atleast_2d(w)
        f_max = self.params.max_motor_thrust_n
        exact = many @ self.wrench_to_thrust.T  # what the motors must do: where they can, they do it
        # (ufunc reductions: numpy's min/max/all wrappers cost more than the work, 240 times a second)
        can = (np.minimum.reduce(exact, axis=1) >= 0.0) & (np.maximum.reduce(exact, axis=1) <= f_max)
        if not np.logical_and.reduce(can):
            exact[~can] = self._attitude_first(many[~can])
        return exact if w.ndim == 2 else exact[0]

    def _attitude_first(self, many: np.ndarray) -> np.ndarray:
        """(n, 4) thrusts for (n, 4) wrenches the motors cannot give exactly (see attitude_first_thrusts)."""
        f_max = self.params.max_motor_thrust_n
        roll_pitch = many[:, 1:3] @ self.wrench_to_thrust[:, 1:3].T  # (n, 4)
        spread = roll_pitch.max(axis=1) - roll_pitch.min(axis=1)
        roll_pitch *= (f_max / np.maximum(spread, f_max))[:, None]
        yaw = many[:, 3:4] * self.wrench_to_thrust[None, :, 3]
        # the largest share s of the yaw torque with spread(roll_pitch + s yaw) <= f_max: for each
        # pair of motors whose difference grows with s, (f_max - (rp_i - rp_j)) / (yaw_i - yaw_j)
        grows = yaw[:, :, None] - yaw[:, None, :]
        room = f_max - (roll_pitch[:, :, None] - roll_pitch[:, None, :])
        rising = grows > 1e-12
        limits = np.where(rising, room / np.where(rising, grows, 1.0), np.inf)
        share = np.clip(limits.min(axis=(1, 2)), 0.0, 1.0)
        torques = roll_pitch + share[:, None] * yaw
        # collective thrust: as asked where it fits beside the torques, else the nearest that does
        each = np.clip(self.wrench_to_thrust[0, 0] * many[:, 0], -torques.min(axis=1), f_max - torques.max(axis=1))
        return np.clip(each[:, None] + torques, 0.0, f_max)

    def attitude_first_rpm(self, wrench: np.ndarray) -> np.ndarray:
        """Motor speeds (rpm) for one wrench (4,) or many (n, 4), saturated attitude first (see
        attitude_first_thrusts)."""
        return np.sqrt(self.attitude_first_thrusts(wrench) / self.params.kf_n_per_rpm2)

    def wrench_from_rpm(self, rpm: np.ndarray) -> np.ndarray:
        rpm = np.clip(rpm, 0.0, self.params.max_rpm)
        return self.wrench(self.params.kf_n_per_rpm2 * rpm**2)


def continuous_hover_model(params: DroneParams = CF2X) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the hover linearisation at yaw 0, in deviation input coordinates."""
    g = params.gravity_mps2
    a = np.zeros((N_STATES, N_STATES))
    a[POS, VEL] = np.eye(3)
    a[3, 7] = g  # vx' = g * pitch
    a[4, 6] = -g  # vy' = -g * roll
    a[ANG, RATE] = np.eye(3)
    b = np.zeros((N_STATES, N_INPUTS))
    b[5, 0] = 1.0 / params.mass_kg
    b[9, 1] = 1.0 / params.ixx_kgm2
    b[10, 2] = 1.0 / params.iyy_kgm2
    b[11, 3] = 1.0 / params.izz_kgm2
    return a, b


def zero_order_hold(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of x' = A x + B u with u held constant over dt_s."""
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a
    block[:n, n:] = b
    phi = expm(block * dt_s)
    return phi[:n, :n], phi[:n, n:]


def disturbance_zoh(a_c: np.ndarray, dt_s: float) -> np.ndarray:
    """(12, 3) how a constant world-frame acceleration (m/s²) on the velocity states enters one step of
    x' = A_c x held over dt_s."""
    e = np.zeros((N_STATES, 3))
    e[VEL] = np.eye(3)
    return zero_order_hold(a_c, e, dt_s)[1]


@dataclass(frozen=True)
class LinearModel:
    """Discrete model x+ = A x + B du (+ B_d d, a constant acceleration d) at a fixed control period.

    interface: what du is (see the module docstring). input_matrix, input_lower, input_upper: what
    the drone can do, as G du in [lower, upper] (motors: each motor's thrust deviation; attitude: the
    setpoints' own limits). input_scale: the size of each input, to keep a QP well conditioned.
    """

    a: np.ndarray
    b: np.ndarray
    dt_s: float
    params: DroneParams
    interface: ControlInterface
    disturbance_b: np.ndarray  # (12, 3) B_d
    input_matrix: np.ndarray  # (r, 4) G
    input_lower: np.ndarray  # (r,)
    input_upper: np.ndarray  # (r,)
    input_scale: np.ndarray  # (4,)

    @classmethod
    def hover(cls, dt_s: float, params: DroneParams = CF2X) -> LinearModel:
        """The motor interface: the rigid body at hover, inputs thrust and torques held over dt_s."""
        if not dt_s > 0:
            raise ValueError(f"dt_s must be positive, got {dt_s}")
        a_c, b_c = continuous_hover_model(params)
        a_d, b_d = zero_order_hold(a_c, b_c, dt_s)
        hover_motor = params.weight_n / 4.0
        max_torque = params.max_motor_thrust_n * params.arm_m / np.sqrt(2.0)
        return cls(a=a_d, b=b_d, dt_s=dt_s, params=params, interface=ControlInterface.MOTORS,
                   disturbance_b=disturbance_zoh(a_c, dt_s), input_matrix=Mixer(params).wrench_to_thrust,
                   input_lower=np.full(4, -hover_motor), input_upper=np.full(4, params.max_motor_thrust_n - hover_motor),
                   input_scale=np.array([params.weight_n, max_torque, max_torque,
                                         params.max_motor_thrust_n * params.yaw_per_thrust_m]))

    @cached_property
    def mixer(self) -> Mixer:
        return Mixer(self.params)

    def realised(self, u: np.ndarray) -> np.ndarray:
        """(4,) the absolute input the drone really takes when asked for u: the motors' saturation, or
        the setpoint clipped to the attitude loop's limits."""
        if self.interface is ControlInterface.MOTORS:
            return self.mixer.saturate(u)
        hover = self.params.hover_input
        return hover + np.clip(np.asarray(u, float) - hover, self.input_lower, self.input_upper)


def rotation_matrix(euler_rad: np.ndarray) -> np.ndarray:
    """Body-to-world rotation R = Rz(yaw) Ry(pitch) Rx(roll)."""
    phi, theta, psi = euler_rad
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf],
            [sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf],
            [-st, ct * sf, ct * cf],
        ]
    )


def euler_rates(euler_rad: np.ndarray, body_rates: np.ndarray) -> np.ndarray:
    """Z-Y-X Euler angle derivatives from body angular rates."""
    phi, theta, _ = euler_rad
    cf, sf = np.cos(phi), np.sin(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    p, q, r = body_rates
    return np.array([p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct])


class NonlinearQuadrotor:
    """Rigid-body quadrotor integrated with RK4; a test plant for the controllers (no PyBullet).

    Inputs are absolute wrenches; they are realised through the mixer with per-motor saturation, so
    the plant cannot do what the motors cannot. `mass_kg` may differ from the controller's model, and
    `force_world_n` adds a constant external force (wind), both to test robustness.
    """

    def __init__(
        self,
        params: DroneParams = CF2X,
        mass_kg: float | None = None,
        force_world_n: np.ndarray | None = None,
        substeps: int = 5,
    ):
        self.params = params
        self.mixer = Mixer(params)
        self.mass_kg = params.mass_kg if mass_kg is None else mass_kg
        self.force_world_n = np.zeros(3) if force_world_n is None else np.asarray(force_world_n, float)
        self.inertia = params.inertia_kgm2
        self.inertia_inv = np.linalg.inv(self.inertia)
        self.substeps = substeps

    def saturate(self, wrench: np.ndarray) -> np.ndarray:
        return self.mixer.saturate(wrench)

    def derivative(self, state: np.ndarray, wrench: np.ndarray) -> np.ndarray:
        euler = state[ANG]
        omega = state[RATE]
        rot = rotation_matrix(euler)
        accel = rot[:, 2] * wrench[0] / self.mass_kg + self.force_world_n / self.mass_kg
        accel[2] -= self.params.gravity_mps2
        omega_dot = self.inertia_inv @ (wrench[1:] - np.cross(omega, self.inertia @ omega))
        return np.concatenate([state[VEL], accel, euler_rates(euler, omega), omega_dot])

    def step(self, state: np.ndarray, wrench: np.ndarray, dt_s: float) -> np.ndarray:
        """Advance `state` by dt_s holding the (saturated) wrench constant."""
        u = self.saturate(np.asarray(wrench, float))
        h = dt_s / self.substeps
        x = np.asarray(state, float).copy()
        for _ in range(self.substeps):
            k1 = self.derivative(x, u)
            k2 = self.derivative(x + 0.5 * h * k1, u)
            k3 = self.derivative(x + 0.5 * h * k2, u)
            k4 = self.derivative(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return x
