"""Where a drone the world takes over (its agent is late, silent or gone) holds: clear of the others.

Pure numpy. A held drone used to hover at the point where it was held: at speed it overshoots that
point and comes back, and nothing kept it from its neighbours, held or flown. Now the world picks,
from a few candidates, the hold point that stays farthest from where the others are going to be:
- "brake": where it comes to rest braking along its velocity now (swarm.core.hold.BRAKE_MPS2);
- "here": where it is (back against its velocity);
- "climb" and "descend": the brake point one step up or down, inside the flight volume.
The first candidate, in that order, that keeps `keep_m` from every other drone's predicted positions
over the lookahead wins; when none does, the one with the most room. A neighbour's prediction is its
hold point when it is held itself, its agent's relayed trajectory when it is flown, else its velocity
now held for the lookahead: two drones held at once pick points that keep apart.
"""

from __future__ import annotations

import numpy as np

from swarm.core.hold import brake_point

HOLD_LOOKAHEAD_S = 1.0  # how far ahead the others' predictions are looked at
HOLD_STEP_M = 0.4  # the climb or descent of those candidates: two safety radii
HOLD_CHOICES = ("brake", "here", "climb", "descend")


def hold_point(position_m: np.ndarray, velocity_mps: np.ndarray, others_m: np.ndarray, keep_m: float,
               lower_m: np.ndarray, upper_m: np.ndarray) -> tuple[np.ndarray, str]:
    """(point (3,), which of HOLD_CHOICES) for a drone at position_m moving at velocity_mps.

    others_m: (T, m, 3) the other drones' predicted positions over the lookahead (any T >= 1); lower_m,
    upper_m: (3,) the volume a hold point may lie in (the flight floor and the bounds)."""
    lower, upper = np.asarray(lower_m, float), np.asarray(upper_m, float)
    brake = np.clip(brake_point(position_m, velocity_mps), lower, upper)
    here = np.clip(np.asarray(position_m, float), lower, upper)
    step = np.array([0.0, 0.0, HOLD_STEP_M])
    candidates = [brake, here, np.clip(brake + step, lower, upper), np.clip(brake - step, lower, upper)]
    others = np.asarray(others_m, float).reshape(-1, 3)
    if len(others) == 0:
        return brake, HOLD_CHOICES[0]
    room = [float(np.sqrt(np.min(np.sum((others - c) ** 2, axis=1)))) for c in candidates]
    for point, clearance, name in zip(candidates, room, HOLD_CHOICES):
        if clearance >= keep_m:
            return point, name
    best = int(np.argmax(room))
    return candidates[best], HOLD_CHOICES[best]


def predicted_positions(positions_m: np.ndarray, velocities_mps: np.ndarray, steps: int, dt_s: float) -> np.ndarray:
    """(steps + 1, m, 3) positions moving on at their velocities now (the prediction of a drone without
    a plan)."""
    t = np.arange(steps + 1)[:, None, None] * dt_s
    return np.asarray(positions_m, float)[None] + t * np.asarray(velocities_mps, float)[None]
