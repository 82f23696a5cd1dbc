"""The wake below a quadrotor and the push it gives a drone under it: pure numpy, shared by the world's
physics (world.aero) and the agents' prediction of their neighbours' wakes (agents.control.wake)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CF2X_PROP_RADIUS_M = 2.31348e-2  # a Crazyflie 2.x propeller
# A drone further than this off another's axis is outside its wake: 2.5 m below a drone (the bounds'
# height) the wake's half-velocity radius is 0.27 m, so at 1 m its push is below 1e-5 of the centre's.
WAKE_RADIUS_M = 1.0


@dataclass(frozen=True)
class WakeParams:
    """A round turbulent jet carrying the source's thrust as its momentum flux. Classical far-field
    values for a round jet (Pope, Turbulent Flows, ch. 5): the half-velocity radius grows as 0.094
    of the distance from the virtual origin."""

    prop_radius_m: float = CF2X_PROP_RADIUS_M
    air_density_kg_m3: float = 1.225
    jet_spread_rate: float = 0.094
    # the lower drone: the wake's dynamic pressure on its four rotor disks, flat-plate-like
    wake_drag_coefficient: float = 1.0
    # below the source's rotor plane the wake forms over about this depth (no push at or above it)
    wake_onset_m: float = 0.03

    @property
    def rotor_disk_area_m2(self) -> float:
        """The four rotor disks of a drone."""
        return 4.0 * np.pi * self.prop_radius_m**2


DEFAULT_WAKE = WakeParams()


def wake_velocity_mps(depth_m: np.ndarray, radial_m: np.ndarray, thrust_n: np.ndarray,
                      aero: WakeParams = DEFAULT_WAKE) -> np.ndarray:
    """Mean downward air speed in a drone's wake, `depth_m` below its rotor plane and `radial_m` off its
    axis (arrays of one shape), for a source of total thrust `thrust_n`.

    The model (written from classical jet theory; its use for quadrotors after Bauersfeld et al.,
    "Robotics meets Fluid Dynamics", RA-L 2025, arXiv 2403.13321, who show from flight data that the
    combined rotor flow behaves as a round turbulent jet from about 2.5 drone sizes below):
    * the wake's momentum flux equals the thrust (momentum theory), and a round jet keeps it while it
      spreads: with a Gaussian profile u = u_c exp(-ln2 (r / r_half)^2) and r_half = S (s + s0),
      rho * integral(u^2 dA) = T gives u_c = sqrt(2 ln2 T / (rho pi)) / r_half, falling as 1 / distance;
    * s0 (the virtual origin above the rotor plane) is where the jet would start so that at the rotor
      plane it moves at momentum theory's fully contracted wake speed 2 v_h, v_h = sqrt(T / (2 rho A));
    * the wake forms below the rotors: the speed ramps from 0 at the rotor plane over `wake_onset_m`
      (smoothly, 1 - exp(-s / onset)), and is 0 at or above it.
    Valid for a hovering or slow source (the wake is taken vertical), in its far field (a few drone
    sizes below) to the accuracy of the classical jet constants; closer it is an interpolation that
    keeps the right limits. No thrust, no wake.
    """
    s = np.asarray(depth_m, float)
    r = np.asarray(radial_m, float)
    thrust = np.maximum(np.asarray(thrust_n, float), 0.0)
    rho, spread = aero.air_density_kg_m3, aero.jet_spread_rate
    k = np.sqrt(2.0 * np.log(2.0) * thrust / (rho * np.pi))  # u_c * r_half, conserved
    v_h = np.sqrt(thrust / (2.0 * rho * aero.rotor_disk_area_m2))
    with np.errstate(divide="ignore", invalid="ignore"):
        s0 = np.where(v_h > 0, k / (spread * 2.0 * np.maximum(v_h, 1e-12)), 1.0)
    below = np.maximum(s, 0.0)
    r_half = spread * (below + s0)
    u_centre = k / r_half
    onset = 1.0 - np.exp(-below / aero.wake_onset_m)
    return np.where(s > 0.0, u_centre * onset * np.exp(-np.log(2.0) * (r / r_half) ** 2), 0.0)


# where a wake's push has fallen to this share of its push on the axis at the same depth, it is left out
WAKE_EDGE_PUSH_SHARE = 1e-6


def wake_reach_m(depth_m: np.ndarray, aero: WakeParams = DEFAULT_WAKE) -> np.ndarray:
    """How far off a source's axis its wake reaches at `depth_m` below it: beyond it the push is under
    WAKE_EDGE_PUSH_SHARE of the push on the axis. The virtual origin s0 = sqrt(4 ln2) R / S does not
    depend on the thrust (R the propeller radius, S the spread rate), and the push goes as
    exp(-2 ln2 (r / r_half)^2), so the reach is a cone: 0.12 m at the rotor plane of a Crazyflie,
    0.86 m 2.5 m below it. Drones beside each other at about one height are outside it."""
    s0 = np.sqrt(4.0 * np.log(2.0)) * aero.prop_radius_m / aero.jet_spread_rate
    ratio = np.sqrt(np.log(1.0 / WAKE_EDGE_PUSH_SHARE) / (2.0 * np.log(2.0)))
    return ratio * aero.jet_spread_rate * (np.maximum(np.asarray(depth_m, float), 0.0) + s0)


def wake_force_n(wake_speed_mps: np.ndarray, aero: WakeParams = DEFAULT_WAKE) -> np.ndarray:
    """Downward force of a wake moving at this speed through a drone's rotors: its dynamic pressure on
    the four rotor disks (1/2 rho C A u^2)."""
    u = np.asarray(wake_speed_mps, float)
    return 0.5 * aero.air_density_kg_m3 * aero.wake_drag_coefficient * aero.rotor_disk_area_m2 * u * u


# With the wake model on, the separating planes stretch vertically (agents.control.planes) until a drone
# on the safety region's edge straight below a hovering neighbour is pushed down by at most this share
# of its weight. On the axis of a hovering Crazyflie the push is 45 % of the weight at 0.2 m below,
# 33 % at 0.3 m, 25 % at 0.4 m and 8 % at 1 m; beside it (0.2 m off its axis) it stays under 1 % down
# to 2 m. A third (0.30 m, a scale of 1.36 on the planes' 0.22 m): at a quarter (0.41 m, 1.86) the
# crowd of a 16-drone swap could no longer pass over and under each other and came to 0.189 m.
WAKE_PUSH_LIMIT_WEIGHTS = 1.0 / 3.0
_DEPTH_GRID_M = np.linspace(0.0, 5.0, 5001)  # 1 mm steps; the push falls monotonically past its peak


def wake_depth_m(push_limit_weights: float, thrust_n: float, weight_n: float, aero: WakeParams = DEFAULT_WAKE) -> float:
    """How far below a source of thrust `thrust_n`, on its axis, its wake's push on a drone of weight
    `weight_n` falls to `push_limit_weights` of that weight and stays below (0 if it never exceeds it,
    the grid's 5 m if it does not fall that far)."""
    zero = np.zeros_like(_DEPTH_GRID_M)
    push = wake_force_n(wake_velocity_mps(_DEPTH_GRID_M, zero, zero + thrust_n, aero), aero)
    over = np.flatnonzero(push > push_limit_weights * weight_n)
    return 0.0 if len(over) == 0 else float(_DEPTH_GRID_M[min(over[-1] + 1, len(_DEPTH_GRID_M) - 1)])


def wake_vertical_scale(safety_radius_m: float, weight_n: float, push_limit_weights: float = WAKE_PUSH_LIMIT_WEIGHTS,
                        aero: WakeParams = DEFAULT_WAKE) -> float:
    """The planes' vertical scale (the safety region's vertical over its horizontal semi-axis) that keeps
    a drone of weight `weight_n` out of a hovering neighbour's wake where it pushes harder than
    `push_limit_weights` of the weight; never below 1 (the region is at least a ball)."""
    return max(1.0, wake_depth_m(push_limit_weights, weight_n, weight_n, aero) / safety_radius_m)
