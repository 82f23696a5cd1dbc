"""The neighbours' wakes this drone will fly through, predicted stage by stage over its horizon (pure).

Each neighbour's predicted path (its shared plan, else its measured state moved on) and this drone's own
guess of its path give, at each stage, how far below each neighbour it will be and how far off its axis;
swarm.core.wake turns that into the downward push of that neighbour's wake. The MPC takes the resulting
vertical acceleration as a known disturbance of each step, so it lifts before it passes under a
neighbour instead of after it sank, and the disturbance observer learns only what the model misses.
The neighbours are taken to hover-thrust (their thrust is not on the bus).
"""

from __future__ import annotations

import numpy as np

from swarm.core.wake import DEFAULT_WAKE, WAKE_RADIUS_M, WakeParams, wake_force_n, wake_reach_m, wake_velocity_mps

WAKE_RANGE_M = 1.5  # neighbours further off than this in x-y at stage 0 are not looked at (their push is ~0)


def wake_accel_mps2(ego_path_m: np.ndarray, neighbour_paths_m: np.ndarray, thrust_n: float, mass_kg: float,
                    wake: WakeParams = DEFAULT_WAKE) -> np.ndarray:
    """(S,) vertical acceleration (<= 0) at each stage: ego_path_m (S, 3), neighbour_paths_m (S, k, 3)."""
    accel = np.zeros(len(ego_path_m))
    if neighbour_paths_m.shape[1] == 0:
        return accel
    depth = neighbour_paths_m[:, :, 2] - ego_path_m[:, None, 2]
    offset = neighbour_paths_m[:, :, :2] - ego_path_m[:, None, :2]
    radial2 = np.einsum("skd,skd->sk", offset, offset)
    stage, row = np.nonzero((depth > 0.0) & (radial2 < WAKE_RADIUS_M**2))  # the (few) stages under a wake
    radial = np.sqrt(radial2[stage, row])
    inside = radial < wake_reach_m(depth[stage, row], wake)
    stage, row, radial = stage[inside], row[inside], radial[inside]
    if len(stage) == 0:
        return accel
    speed = wake_velocity_mps(depth[stage, row], radial, np.full(len(stage), thrust_n), wake)
    push = np.minimum(wake_force_n(speed, wake), thrust_n)
    np.add.at(accel, stage, -push / mass_kg)
    return accel


def near_rows(neighbour_positions_m: np.ndarray, ego_position_m: np.ndarray, range_m: float = WAKE_RANGE_M) -> np.ndarray:
    """The rows of the neighbours within range_m in x-y (only they can be over this drone soon)."""
    if len(neighbour_positions_m) == 0:
        return np.zeros(0, dtype=np.int64)
    xy = np.linalg.norm(neighbour_positions_m[:, :2] - ego_position_m[None, :2], axis=1)
    return np.nonzero(xy < range_m)[0]
