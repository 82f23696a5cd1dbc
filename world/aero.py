"""Simple quadrotor aerodynamics (ground effect, rotor drag, downwash) as pure numpy formulas.

All functions are vectorised over n drones. Coefficients are the published Crazyflie 2.x fits used by
gym-pybullet-drones; the formulas are written from their physical meaning:

* ground effect: a rotor close to a surface produces extra thrust, growing as (prop radius / height)^2;
* rotor drag: spinning rotors tilt their thrust against the relative wind (blade flapping / induced
  drag), a force opposite to the body-frame velocity, proportional to the total rotor speed;
* downwash: the wake below a thrusting drone pushes drones under it down (see downwash_force_world_n).

The drag coefficients are per rad/s of rotor speed (at hover, sum of the four rotor speeds is about
6000 rad/s, which gives a velocity time constant of a few seconds); rpm is converted here.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from swarm.core.wake import (
    CF2X_PROP_RADIUS_M,
    DEFAULT_WAKE,
    WAKE_RADIUS_M,
    WakeParams,
    wake_force_n,
    wake_reach_m,
    wake_velocity_mps,
)

RPM_TO_RAD_S = 2.0 * np.pi / 60.0


@dataclass(frozen=True)
class AeroParams:
    """Aerodynamic coefficients (Crazyflie 2.x fits)."""

    ground_effect_coeff: float = 11.36859
    prop_radius_m: float = CF2X_PROP_RADIUS_M
    # Cap on the ground-effect thrust gain: the classic image-rotor model 1 / (1 - (R / 4z)^2) is only
    # valid down to about z = R / 2, where it predicts +1/3; below that the gain is held constant.
    ground_effect_max_gain: float = 1.0 / 3.0
    drag_xy_n_per_mps_rads: float = 9.1785e-7
    drag_z_n_per_mps_rads: float = 10.311e-7
    # the wake below each drone (swarm.core.wake: a round turbulent jet)
    wake: WakeParams = DEFAULT_WAKE
    # drones further apart than this horizontally do not interact: only the pairs this close are computed
    downwash_radius_m: float = WAKE_RADIUS_M


DEFAULT_AERO = AeroParams()


def aero_params(wake_strength: float = 1.0) -> AeroParams:
    """The world's coefficients with its wakes pushing `wake_strength` times what the model says
    ([world] wake_strength: the agents keep predicting with the model, a mismatch on purpose)."""
    if wake_strength == 1.0:
        return DEFAULT_AERO
    wake = dataclasses.replace(DEFAULT_AERO.wake, wake_drag_coefficient=DEFAULT_AERO.wake.wake_drag_coefficient * wake_strength)
    return dataclasses.replace(DEFAULT_AERO, wake=wake)


def ground_effect_gain(prop_height_m: np.ndarray, aero: AeroParams = DEFAULT_AERO) -> np.ndarray:
    """Extra thrust as a fraction of the free-air thrust, per rotor; prop_height_m any shape (m above ground)."""
    h = np.maximum(prop_height_m, 1e-6)
    ratio = aero.prop_radius_m / (4.0 * h)
    return np.minimum(aero.ground_effect_coeff * ratio * ratio, aero.ground_effect_max_gain)


def ground_effect_thrust_n(
    motor_thrust_n: np.ndarray, prop_height_m: np.ndarray, upright: np.ndarray, aero: AeroParams = DEFAULT_AERO
) -> np.ndarray:
    """(n, 4) extra thrust along body z per rotor; zero for drones that are not upright (n,) bool."""
    extra = motor_thrust_n * ground_effect_gain(prop_height_m, aero)
    return np.where(np.asarray(upright, bool)[:, None], extra, 0.0)


def drag_force_body_n(rpm: np.ndarray, velocity_body_mps: np.ndarray, aero: AeroParams = DEFAULT_AERO) -> np.ndarray:
    """(n, 3) body-frame drag force from (n, 4) rotor rpm and (n, 3) body-frame velocity."""
    rotor_speed_rad_s = np.add.reduce(np.asarray(rpm, float), axis=1) * RPM_TO_RAD_S
    coeff = (-aero.drag_xy_n_per_mps_rads, -aero.drag_xy_n_per_mps_rads, -aero.drag_z_n_per_mps_rads)
    return np.multiply(coeff, rotor_speed_rad_s[:, None]) * velocity_body_mps


def downwash_pairs(position_m: np.ndarray, velocity_mps: np.ndarray, horizon_s: float,
                   aero: AeroParams = DEFAULT_AERO) -> tuple[np.ndarray, np.ndarray]:
    """(below, above) index arrays of the pairs that may interact at any time within `horizon_s` from
    now: drone `above` above drone `below` (or close to it) and in its wake's reach, with room for both
    moving at up to their speed now plus 2 g of acceleration meanwhile. Screened once per control tick,
    they make every physics step's downwash_force_world_n the same as screening every pair there."""
    pos = np.asarray(position_m, float)
    n = pos.shape[0]
    if n < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    speed = float(np.sqrt(np.max(np.sum(np.asarray(velocity_mps, float) ** 2, axis=1))))
    margin = 2.0 * (speed + 2.0 * 9.81 * horizon_s) * horizon_s + 1e-3  # the most two drones can close in
    x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
    dx, dy = x[None, :] - x[:, None], y[None, :] - y[:, None]
    dz = z[None, :] - z[:, None]
    dxy = np.sqrt(dx * dx + dy * dy)
    # the reach grows with depth: the deepest the pair can be is dz + margin
    near = (dz > -margin) & (dxy < aero.downwash_radius_m + margin) & (dxy < wake_reach_m(dz + margin, aero.wake) + margin)
    np.fill_diagonal(near, False)
    below, above = np.nonzero(near)
    return below, above


def downwash_force_world_n(
    position_m: np.ndarray, thrust_n: np.ndarray, hover_thrust_n: float | None = None,
    aero: AeroParams = DEFAULT_AERO, pairs: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """(n, 3) world-frame downwash force on each drone from the wakes of the drones above it.

    position_m (n, 3) world; thrust_n (n,) total thrust of each drone. Each wake is wake_velocity_mps of
    its source, its force wake_force_n at the lower drone's centre, capped at the source's thrust (a
    wake carries no more momentum than that); forces from several drones above add.
    pairs: (below, above) the only pairs to look at (downwash_pairs), else every pair.
    hover_thrust_n: unused (the model needs the thrust only); kept for callers of the older fit.
    """
    pos = np.asarray(position_m, float)
    thrust = np.asarray(thrust_n, float)
    n = pos.shape[0]
    force = np.zeros((n, 3))
    if n < 2:
        return force
    if pairs is None:
        # the pairs that interact: drone `above` higher than drone `below`, within the radius in x-y
        x, y, z = pos[:, 0], pos[:, 1], pos[:, 2]
        dx, dy = x[None, :] - x[:, None], y[None, :] - y[:, None]
        below, above = np.nonzero((z[None, :] > z[:, None]) & (dx * dx + dy * dy < aero.downwash_radius_m**2))
    else:
        below, above = pairs
    if len(below) == 0:
        return force
    dz = pos[above, 2] - pos[below, 2]
    dxy = np.hypot(pos[above, 0] - pos[below, 0], pos[above, 1] - pos[below, 1])
    # above it, within the radius, in the cone where the wake is more than a trace
    inside = (dz > 0.0) & (dxy < aero.downwash_radius_m) & (dxy < wake_reach_m(dz, aero.wake))
    if not inside.any():
        return force
    below, above, dz, dxy = below[inside], above[inside], dz[inside], dxy[inside]
    sources = thrust[above]
    push = wake_force_n(wake_velocity_mps(dz, dxy, sources, aero.wake), aero.wake)
    push = np.minimum(push, np.maximum(sources, 0.0))
    np.add.at(force[:, 2], below, -push)
    return force
