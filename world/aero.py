"""Simple quadrotor aerodynamics (ground effect, rotor drag, downwash) as pure numpy formulas.

All functions are vectorised over n drones. Coefficients are the published Crazyflie 2.x fits used by
gym-pybullet-drones; the formulas are written from their physical meaning:

* ground effect: a rotor close to a surface produces extra thrust, growing as (prop radius / height)^2;
* rotor drag: spinning rotors tilt their thrust against the relative wind (blade flapping / induced
  drag), a force opposite to the body-frame velocity, proportional to the total rotor speed;
* downwash: the wake below a thrusting drone pushes drones under it down; the wake widens and
  weakens with vertical distance, with a Gaussian profile across it.

The drag coefficients are per rad/s of rotor speed (at hover, sum of the four rotor speeds is about
6000 rad/s, which gives a velocity time constant of a few seconds); rpm is converted here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RPM_TO_RAD_S = 2.0 * np.pi / 60.0


@dataclass(frozen=True)
class AeroParams:
    """Aerodynamic coefficients (Crazyflie 2.x fits)."""

    ground_effect_coeff: float = 11.36859
    prop_radius_m: float = 2.31348e-2
    # Cap on the ground-effect thrust gain: the classic image-rotor model 1 / (1 - (R / 4z)^2) is only
    # valid down to about z = R / 2, where it predicts +1/3; below that the gain is held constant.
    ground_effect_max_gain: float = 1.0 / 3.0
    drag_xy_n_per_mps_rads: float = 9.1785e-7
    drag_z_n_per_mps_rads: float = 10.311e-7
    downwash_coeff_1: float = 2267.18
    downwash_coeff_2: float = 0.16
    downwash_coeff_3: float = -0.11
    # The wake-width fit c2 * dz + c3 goes negative below dz ~ 0.7 m; close under a rotor the wake is
    # about as wide as the drone, so the width is floored there.
    downwash_min_width_m: float = 0.06
    # Drones further apart than this horizontally do not interact (the Gaussian is ~0 long before).
    downwash_radius_m: float = 2.0


DEFAULT_AERO = AeroParams()


def ground_effect_gain(prop_height_m: np.ndarray, aero: AeroParams = DEFAULT_AERO) -> np.ndarray:
    """Extra thrust as a fraction of the free-air thrust, per rotor; prop_height_m any shape (m above ground)."""
    h = np.maximum(np.asarray(prop_height_m, float), 1e-6)
    gain = aero.ground_effect_coeff * (aero.prop_radius_m / (4.0 * h)) ** 2
    return np.minimum(gain, aero.ground_effect_max_gain)


def ground_effect_thrust_n(
    motor_thrust_n: np.ndarray, prop_height_m: np.ndarray, upright: np.ndarray, aero: AeroParams = DEFAULT_AERO
) -> np.ndarray:
    """(n, 4) extra thrust along body z per rotor; zero for drones that are not upright (n,) bool."""
    extra = motor_thrust_n * ground_effect_gain(prop_height_m, aero)
    return np.where(np.asarray(upright, bool)[:, None], extra, 0.0)


def drag_force_body_n(rpm: np.ndarray, velocity_body_mps: np.ndarray, aero: AeroParams = DEFAULT_AERO) -> np.ndarray:
    """(n, 3) body-frame drag force from (n, 4) rotor rpm and (n, 3) body-frame velocity."""
    rotor_speed_rad_s = np.sum(np.asarray(rpm, float), axis=1) * RPM_TO_RAD_S
    coeff = np.array([aero.drag_xy_n_per_mps_rads, aero.drag_xy_n_per_mps_rads, aero.drag_z_n_per_mps_rads])
    return -coeff[None, :] * rotor_speed_rad_s[:, None] * np.asarray(velocity_body_mps, float)


def downwash_force_world_n(
    position_m: np.ndarray, thrust_n: np.ndarray, hover_thrust_n: float, aero: AeroParams = DEFAULT_AERO
) -> np.ndarray:
    """(n, 3) world-frame downwash force on each drone from every drone above it.

    position_m (n, 3) world; thrust_n (n,) total thrust of each drone. The fit is for a hovering source,
    so its strength scales with the source's thrust / hover_thrust_n (no wake from a dead drone), and
    the push can never exceed the source's own thrust (the wake carries no more momentum than that).
    """
    pos = np.asarray(position_m, float)
    thrust = np.asarray(thrust_n, float)
    n = pos.shape[0]
    force = np.zeros((n, 3))
    if n < 2:
        return force
    # [i, j]: drone j relative to drone i (j above i when dz > 0).
    dz = pos[None, :, 2] - pos[:, None, 2]
    dxy = np.linalg.norm(pos[None, :, :2] - pos[:, None, :2], axis=2)
    above = (dz > 0.0) & (dxy < aero.downwash_radius_m)
    if not np.any(above):
        return force
    dz_safe = np.where(above, dz, 1.0)
    alpha = aero.downwash_coeff_1 * (aero.prop_radius_m / (4.0 * dz_safe)) ** 2
    alpha = alpha * (thrust[None, :] / hover_thrust_n)
    width = np.maximum(aero.downwash_coeff_2 * dz_safe + aero.downwash_coeff_3, aero.downwash_min_width_m)
    push = alpha * np.exp(-0.5 * (dxy / width) ** 2)
    push = np.minimum(push, np.maximum(thrust[None, :], 0.0))
    force[:, 2] = -np.sum(np.where(above, push, 0.0), axis=1)
    return force
