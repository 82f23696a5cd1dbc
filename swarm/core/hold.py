"""Position hold by LQR on the hover model: the world's on-board failsafe (like flight-controller
firmware) when a drone's agent is dead, silent or late, and the MPC's last-resort fallback.

Errors are expressed in the drone's heading frame so the yaw-0 linearisation holds at any yaw.
"""

from __future__ import annotations

import numpy as np

from swarm.core.choices import ControlInterface
from swarm.core.lqr import Lqr
from swarm.core.vehicle import ANG, CF2X, MAX_TILT_RAD, N_STATES, POS, RATE, VEL, DroneParams, LinearModel, Mixer

# Bryson-style weights: 1 / (acceptable deviation)^2.
_Q_DIAG = 1.0 / np.array([0.2, 0.2, 0.2, 0.5, 0.5, 0.5, 0.2, 0.2, 0.5, 2.0, 2.0, 2.0]) ** 2
_R_DIAG = 1.0 / np.array([0.1, 2e-3, 2e-3, 1e-3]) ** 2
_R_DIAG_ATTITUDE = 1.0 / np.array([0.1, 0.2, 0.2, 1.0]) ** 2  # N, rad, rad, rad/s


# The world's firmware keeps a flown drone off the ground, whoever commands it: one lower than
# GUARD_HEIGHT_M above the floor of the bounds, or that could not stop above it (GUARD_LOOKAHEAD_S at its
# present descent rate, to level out, then braking at GUARD_BRAKE_MPS2), is held (world.arbiter). (Late
# motor commands on a loaded machine flew a drone down at 2.5 m/s into the ground; one caught at 0.58 m,
# falling at 1.7 m/s while it flew 3 m/s across, still touched it: the hold levels it out before it can
# brake the fall.)
GUARD_HEIGHT_M = 0.1
GUARD_LOOKAHEAD_S = 0.3
GUARD_BRAKE_MPS2 = 4.0  # PyBullet, motors at 48 Hz: the hold stops 1.7 m/s in 0.14-0.45 m (level to tilted at 3 m/s)
# A pilot's plans keep this much above the guard's line, so the firmware never takes a planned descent
# (0.05 cost a 32-drone swap 2 cm of separation in-process, 0.02 none: the chord is conservative already)
GROUND_APPROACH_MARGIN_M = 0.02

# A drone brought to a stop (an agent's brake fallback, the world's hold of a drone it takes over) comes to
# rest where braking at this deceleration along its velocity brings it: gentle, and well within what the
# hover-hold does at the speeds flown
BRAKE_MPS2 = 2.0


def brake_path(position_m: np.ndarray, velocity_mps: np.ndarray, times_s: np.ndarray,
               brake_mps2: float = BRAKE_MPS2) -> np.ndarray:
    """(len(times_s), 3) positions of a drone braking to rest at brake_mps2 along its velocity; the last
    row of a long enough time span is where it stops."""
    velocity = np.asarray(velocity_mps, float)
    speed = float(np.linalg.norm(velocity))
    t = np.minimum(np.asarray(times_s, float), speed / brake_mps2)[:, None]
    direction = velocity / speed if speed > 0.0 else np.zeros(3)
    return np.asarray(position_m, float)[None, :] + velocity[None, :] * t - 0.5 * brake_mps2 * t * t * direction[None, :]


def brake_point(position_m: np.ndarray, velocity_mps: np.ndarray, brake_mps2: float = BRAKE_MPS2) -> np.ndarray:
    """(3,) where a drone at position_m moving at velocity_mps comes to rest braking at brake_mps2."""
    speed = float(np.linalg.norm(velocity_mps))
    return np.asarray(position_m, float) + np.asarray(velocity_mps, float) * speed / (2.0 * brake_mps2)


def ground_approach(max_descent_mps: float) -> tuple[float, float]:
    """(k s, h m): a plan whose every stage keeps z + k vz >= floor + h is never caught by the ground guard.
    The guard holds a drone when height - (|vz| GUARD_LOOKAHEAD_S + vz² / (2 GUARD_BRAKE_MPS2)) < GUARD_HEIGHT_M;
    with |vz| <= max_descent_mps the square is at most |vz| max_descent_mps / (2 GUARD_BRAKE_MPS2), a line."""
    return (GUARD_LOOKAHEAD_S + max_descent_mps / (2.0 * GUARD_BRAKE_MPS2),
            GUARD_HEIGHT_M + GROUND_APPROACH_MARGIN_M)

def wrap_angle(angle_rad):
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


class HoverHold:
    """Hold a position (and optionally a heading) at a fixed control period: with motor commands on the
    hover model, or with setpoints for the attitude loop on its model (swarm.core.attitude).

    model: a LinearModel, or a control period dt_s (s) for the motor interface's.
    gain: the (4, 12) LQR gain K (du = -K dx); by default the firmware's, from Bryson weights.
    """

    def __init__(
        self,
        model: LinearModel | float,
        params: DroneParams = CF2X,
        max_position_error_m: float = 0.5,
        max_tilt_rad: float = MAX_TILT_RAD,
        gain: np.ndarray | None = None,
    ):
        self.model = model if isinstance(model, LinearModel) else LinearModel.hover(float(model), params)
        self.dt_s = self.model.dt_s
        self.params = params = self.model.params
        self.mixer = Mixer(params)
        r_diag = _R_DIAG if self.model.interface is ControlInterface.MOTORS else _R_DIAG_ATTITUDE
        self.k = Lqr.from_model(self.model, _Q_DIAG, r_diag).k if gain is None else np.asarray(gain, float)
        self.max_position_error_m = float(max_position_error_m)
        self.max_tilt_rad = float(max_tilt_rad)

    def error(self, state12: np.ndarray, hold_position, yaw_rad: float | None = None,
              velocity_mps: np.ndarray | None = None) -> np.ndarray:
        """(12,) state error in the heading frame, position error clipped to max_position_error_m per axis;
        velocity_mps: the velocity wanted at hold_position (a point moving along a plan), else zero."""
        x = np.asarray(state12, float)
        yaw = x[8]
        c, s = np.cos(yaw), np.sin(yaw)
        # World -> heading frame (rotate by -yaw): roll/pitch in Z-Y-X Euler already live in this frame.
        to_heading = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        dx = np.empty(N_STATES)
        limit = self.max_position_error_m
        pos_err = np.clip(x[POS] - np.asarray(hold_position, float), -limit, limit)
        dx[POS] = to_heading @ pos_err
        dx[VEL] = to_heading @ (x[VEL] if velocity_mps is None else x[VEL] - velocity_mps)
        dx[ANG] = x[ANG]
        dx[8] = 0.0 if yaw_rad is None else wrap_angle(yaw - yaw_rad)
        dx[RATE] = x[RATE]
        return dx

    def wrench(self, state12: np.ndarray, hold_position, yaw_rad: float | None = None,
               velocity_mps: np.ndarray | None = None) -> np.ndarray:
        """(4,) the absolute input, hover + LQR correction: [T N, tau_x, tau_y, tau_z N m] (motors) or
        [T N, roll, pitch rad, yaw rate rad/s] setpoints (attitude); yaw_rad None keeps the current heading."""
        x = np.asarray(state12, float)
        du = -self.k @ self.error(x, hold_position, yaw_rad, velocity_mps)
        u = self.params.hover_input + du
        # Thrust acts along the tilted body z; scale so its vertical part still carries the weight.
        tilt_cos = np.cos(np.clip(x[6], -self.max_tilt_rad, self.max_tilt_rad)) * np.cos(
            np.clip(x[7], -self.max_tilt_rad, self.max_tilt_rad)
        )
        u[0] = u[0] / tilt_cos
        return u

    def rpm(self, state12: np.ndarray, hold_position, yaw_rad: float | None = None,
            velocity_mps: np.ndarray | None = None) -> np.ndarray:
        """(4,) motor rpm in [0, max_rpm], saturated attitude first by the mixer (motor interface only)."""
        return self.mixer.attitude_first_rpm(self.wrench(state12, hold_position, yaw_rad, velocity_mps))
