"""Constant-disturbance estimator for offset-free MPC (the paper's future work, Sec. VI-B).

The model is augmented with an unknown constant acceleration d (m/s², world frame) on the three
velocity states: x+ = A x + B du + B_d d. A wrong mass, a constant wind or a thrust constant that is
off all look like such a d. Each step the estimate moves a fraction of the way towards the
disturbance that explains what the last prediction missed (a Luenberger observer on d with the full
state measured). The MPC then predicts with d and OTS picks the steady state that cancels it.
"""

from __future__ import annotations

import numpy as np

from swarm.core.vehicle import LinearModel

OBSERVER_GAIN = 0.2  # the share of each tick's prediction error taken into the estimate


class DisturbanceObserver:
    """Estimates a constant disturbance acceleration from what each one-step prediction missed."""

    def __init__(self, model: LinearModel, gain: float = OBSERVER_GAIN, max_accel_mps2: float = 5.0):
        if not 0 < gain <= 1:
            raise ValueError(f"gain must be in (0, 1], got {gain}")
        self.a, self.b = model.a, model.b
        self.bd = model.disturbance_b  # through the attitude loop too, for the attitude interface's model
        self._bd_pinv = np.linalg.pinv(self.bd)
        self.gain = gain
        self.max_accel_mps2 = max_accel_mps2
        self.estimate_mps2 = np.zeros(3)
        self._predicted: np.ndarray | None = None
        self._from: tuple[np.ndarray, np.ndarray | None] | None = None  # (state, known step) of that prediction

    def update(self, state: np.ndarray) -> np.ndarray:
        """Correct d from the state just measured; returns the (3,) estimate."""
        if self._predicted is not None and np.isfinite(state).all():
            missed = self._bd_pinv @ (state - self._predicted)
            self.estimate_mps2 = np.clip(self.estimate_mps2 + self.gain * missed,
                                         -self.max_accel_mps2, self.max_accel_mps2)
        return self.estimate_mps2

    def forget(self) -> None:
        """Drop the last prediction (the next state is not one step after it): no correction then."""
        self._predicted = None
        self._from = None

    def predict(self, state: np.ndarray, du_applied: np.ndarray, known_step: np.ndarray | None = None) -> None:
        """Remember where the model expects the drone one step after applying du (deviation input);
        known_step: (12,) a disturbance of this step predicted elsewhere (a neighbour's wake), so the
        estimate learns only what that prediction misses."""
        self._predicted = self.a @ state + self.b @ du_applied + self.bd @ self.estimate_mps2
        if known_step is not None:
            self._predicted = self._predicted + known_step
        self._from = (np.array(state, float), None if known_step is None else np.array(known_step, float))

    def flown(self, du_flown: np.ndarray) -> None:
        """The plant says the last step flew du_flown, not the input predicted with (a late command, a
        hold): predict that step again from the same state, with the same known disturbance (left out,
        the estimate would learn a wake the MPC is told of as well, and the two would lift the drone
        as far as the wake pushed it)."""
        if self._from is not None:
            self.predict(self._from[0], du_flown, self._from[1])

    @property
    def step_term(self) -> np.ndarray:
        """(12,) B_d d: the estimated disturbance's effect on one step."""
        return self.bd @ self.estimate_mps2
