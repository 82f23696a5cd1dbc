"""Everything one drone's agent computes per control tick, free of any transport: reference window,
separating planes from what it knows of its neighbours, output MPC, motor speeds."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents.model import CF2X, POS, DroneParams, LinearModel
from agents.mpc import MpcResult, MpcSettings, OutputMpc
from agents.observer import DisturbanceObserver
from agents.planes import NeighbourTrack, PlaneBuilder, PlaneSet, PlaneSettings
from agents.reference import Reference, ReferenceTracker, polyline_reference


@dataclass(frozen=True)
class PilotConfig:
    dt_s: float = 1.0 / 48.0
    mpc: MpcSettings = field(default_factory=MpcSettings)
    planes: PlaneSettings = field(default_factory=PlaneSettings)
    cruise_speed_mps: float = 0.8
    cruise_accel_mps2: float = 1.0
    max_lag_m: float = 0.3
    observer_gain: float | None = 0.2  # offset-free tracking of constant disturbances; None: off


@dataclass
class PilotStep:
    result: MpcResult
    rpm: np.ndarray  # (4,)
    planes: PlaneSet
    reference_m: np.ndarray  # (N+1, 3) the position reference window used


class Pilot:
    def __init__(self, drone_id: int, start_m, goal_m, config: PilotConfig = PilotConfig(), params: DroneParams = CF2X):
        self.drone_id = drone_id
        self.config = config
        self.model = LinearModel.hover(config.dt_s, params)
        self.controller = OutputMpc(self.model, config.mpc)
        self.n = config.mpc.horizon
        self.planes = PlaneBuilder(self.n, config.mpc.max_neighbours, config.dt_s, config.planes)
        self.goal_m = np.asarray(goal_m, float)
        self._ego_guess = np.zeros((self.n + 1, 3))
        self.observer = None if config.observer_gain is None else DisturbanceObserver(self.model, config.observer_gain)
        self.set_path(np.vstack([np.asarray(start_m, float), self.goal_m]))

    def set_path(self, waypoints_m: np.ndarray) -> None:
        """Follow a new path (W, 3) from its start; its last point becomes the goal."""
        ref = polyline_reference(waypoints_m, self.config.cruise_speed_mps, self.config.cruise_accel_mps2, self.config.dt_s)
        self.goal_m = ref.goal_m.copy()
        self.tracker = ReferenceTracker(ref, self.config.max_lag_m)

    def set_reference(self, reference: Reference) -> None:
        """Follow a ready-made (e.g. timed, space-time) reference as it is, without re-timing it; its
        last sample becomes the goal. Progress is still held back while the drone lags (max_lag_m)."""
        self.goal_m = reference.goal_m.copy()
        self.tracker = ReferenceTracker(reference, self.config.max_lag_m)

    def step(self, tick: int, state: np.ndarray, neighbours: list[NeighbourTrack]) -> PilotStep:
        """state: (12,) measured; neighbours: what is known of the others at this tick."""
        mpc = self.controller.mpc
        y_ref, v_ref = self.tracker.window(state[POS], self.n)
        ego = mpc.ego_guess(state, self._ego_guess)
        planes = self.planes.build(self.drone_id, ego, tick, neighbours)
        disturbance = None
        if self.observer is not None:
            self.observer.update(state)
            disturbance = self.observer.step_term
        result = self.controller.step(state, y_ref, v_ref, planes, disturbance)
        if self.observer is not None:
            self.observer.predict(state, result.wrench - self.model.params.hover_input)
        rpm = self.model.mixer.rpm(result.wrench)
        return PilotStep(result=result, rpm=rpm, planes=planes, reference_m=y_ref)
