"""Everything one drone's agent computes per control tick, free of any transport: reference window,
separating planes from what it knows of its neighbours, output MPC, and the command: motor speeds, or
setpoints for the drone's attitude loop (the interface is the config's)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agents.control.coast import CoastSettings, on_plan, plan_arrives, planes_clear, reference_moved_on
from agents.control.delay import MAX_DELAY_TICKS, InputSchedule, predict_ahead
from agents.control.mpc import MpcResult, OutputMpc, RegularMpc
from agents.control.observer import OBSERVER_GAIN, DisturbanceObserver
from agents.control.planes import Neighbours, NeighbourTrack, PlaneBuilder, PlaneSet, PlaneSettings
from agents.control.qp import MpcSettings
from agents.control.terminal_set import TerminalSet
from agents.control.wake import near_rows, wake_accel_mps2
from agents.planning.reference import Reference, ReferenceTracker, polyline_reference
from swarm.core.attitude import attitude_model
from swarm.core.choices import ControlInterface, MpcController
from swarm.core.scenario import MpcConfig, PlannerConfig, WorldConfig
from swarm.core.vehicle import CF2X, N_STATES, POS, DroneParams, LinearModel

_NO_COMMAND_AHEAD = np.zeros((0, 4))
_NO_TRAJECTORY = np.zeros((0, 3))

# a scenario's defaults, the library's too (a default PilotConfig is what pilot_config makes of a default
# scenario; tests/unit/test_config_defaults.py checks they agree)
_WORLD, _MPC, _PLANNER = WorldConfig(), MpcConfig(), PlannerConfig()


@dataclass(frozen=True)
class PilotConfig:
    """A pilot's settings: control period, interface, MPC and plane settings, cruise speed, observer,
    controller, terminal set and wake prediction."""

    dt_s: float = _WORLD.control_dt_s
    """Control period (s): the MPC's step."""
    interface: ControlInterface = _MPC.interface
    """What the pilot commands: motor speeds, or setpoints for the drone's attitude loop."""
    physics_dt_s: float = _WORLD.physics_dt_s
    """The attitude loop's period (s), with the attitude interface."""
    mpc: MpcSettings = field(default_factory=MpcSettings)
    """The MPC's settings (agents.control.qp)."""
    planes: PlaneSettings = field(default_factory=PlaneSettings)
    """The separating planes' settings (agents.control.planes)."""
    cruise_speed_mps: float = _PLANNER.max_speed_mps
    """The reference's speed along a path."""
    cruise_accel_mps2: float = 1.0
    """The reference's acceleration at its start and end."""
    max_lag_m: float = 0.3
    """The reference holds its progress while the drone is farther than this behind it."""
    observer_gain: float | None = OBSERVER_GAIN if _MPC.observer else None
    """The disturbance observer's gain (offset-free tracking of constant disturbances); None: off."""
    commands_ahead_ticks: int = 0
    """Planned commands sent beyond the aimed tick, flown if a command is late."""
    controller: MpcController = _MPC.controller
    """The output MPC with target selection, or the paper's regular MPC."""
    terminal_set: TerminalSet | None = None
    """The terminal set of the config's model and weights (agents.control.terminal_set, pilot_model):
    hard constraints on the last stage around its target; None: off."""
    predict_wakes: bool = _WORLD.aero and _MPC.predict_wakes
    """Predict the neighbours' wakes over the horizon as a known disturbance (agents.control.wake)."""
    coast: CoastSettings = field(default_factory=CoastSettings)
    """When a tick flies the last plan on without a solve (agents.control.coast)."""
    late_pace_per_tick: float = 0.5
    """A late agent's reference moves at 1 / (1 + this * its late ticks) of its speed."""
    max_late_ticks: int = MAX_DELAY_TICKS
    """Lateness beyond this many ticks is taken as this many (the world holds such an agent's drone)."""

    @classmethod
    def paper(cls, **changes) -> PilotConfig:
        """The paper's pilot: motor speeds at 48 Hz on the hover model, no wake prediction (a still plant),
        a solve every tick
        (`swarm bench mpc` and the controller's unit tests fly it, so their figures stay comparable)."""
        fields = {"dt_s": 1.0 / 48.0, "interface": ControlInterface.MOTORS, "predict_wakes": False,
                  "coast": CoastSettings(max_ticks=0), **changes}
        return cls(**fields)


def pilot_model(config: PilotConfig, params: DroneParams = CF2X) -> LinearModel:
    """The linear model a pilot of this config plans with (its interface's)."""
    return (LinearModel.hover(config.dt_s, params) if config.interface is ControlInterface.MOTORS
            else attitude_model(config.dt_s, config.physics_dt_s, params))


@dataclass
class PilotStep:
    """What a pilot computed for one tick: the MPC result, the command, the planes and the reference used."""

    result: MpcResult
    command: np.ndarray  # (4,) motor rpm, or [thrust N, roll rad, pitch rad, yaw rate rad/s] setpoints
    planes: PlaneSet
    reference_m: np.ndarray  # (N+1, 3) the position reference window used (stage 0 = aim_tick)
    aim_tick: int = 0  # the tick the plan starts at and the command is for: the state's tick + the command delay
    # (K, 4) the planned commands for aim_tick + 1 .. aim_tick + K
    command_ahead: np.ndarray = field(default_factory=lambda: _NO_COMMAND_AHEAD)
    # (N+1, 3) predicted positions from the state's tick on
    trajectory_m: np.ndarray = field(default_factory=lambda: _NO_TRAJECTORY)
    tick: int = 0  # the state's tick
    lateness_s: float = 0.0  # how much later than planned the command may be flown: what the planes grew for

    @property
    def lead_ticks(self) -> int:
        """How many ticks after the state's own tick the plan starts (0 without command delay)."""
        return self.aim_tick - self.tick


class Pilot:
    """One drone's agent without a transport: each tick, from its state and its neighbours, a reference
    window, separating planes, the MPC solve and the command."""

    def __init__(self, drone_id: int, start_m, goal_m, config: PilotConfig = PilotConfig(), params: DroneParams = CF2X):
        self.drone_id = drone_id
        self.config = config
        self.model = pilot_model(config, params)
        self.controller: OutputMpc | RegularMpc = (
            RegularMpc(self.model, np.asarray(goal_m, float), config.mpc, config.terminal_set)
            if config.controller is MpcController.REGULAR
            else OutputMpc(self.model, config.mpc, config.terminal_set))
        self.n = config.mpc.horizon
        self.planes = PlaneBuilder(self.n, config.mpc.max_neighbours, config.dt_s, config.planes)
        self.goal_m = np.asarray(goal_m, float)
        self._ego_guess = np.zeros((self.n + 1, 3))
        self.observer = None if config.observer_gain is None else DisturbanceObserver(self.model, config.observer_gain)
        self.schedule = InputSchedule(self.n + MAX_DELAY_TICKS + 2)
        self._ahead = np.zeros((MAX_DELAY_TICKS + 1, N_STATES))
        self._trajectory = np.zeros((self.n + 1, 3))
        self._du_plan = np.zeros((self.n, 4))
        self._last_aim_tick: int | None = None
        self._prev_tick = -2
        self._coasted = 0  # ticks in a row flown on the last plan
        self._last_window = np.full((self.n + 1, 3), np.nan)  # the reference window of the last step
        self._plan_wakes: np.ndarray | None = None  # (N, 12) the wakes the last solve predicted
        self.set_path(np.vstack([np.asarray(start_m, float), self.goal_m]))

    def set_path(self, waypoints_m: np.ndarray) -> None:
        """Follow a new path (W, 3) from its start; its last point becomes the goal."""
        self._coasted = self.config.coast.max_ticks  # a new path is solved for at once
        ref = polyline_reference(waypoints_m, self.config.cruise_speed_mps, self.config.cruise_accel_mps2, self.config.dt_s)
        self.goal_m = ref.goal_m.copy()
        self.tracker = ReferenceTracker(ref, self.config.max_lag_m)
        if isinstance(self.controller, RegularMpc):  # no path: straight to the goal as a fixed target
            self.controller.set_target(self.goal_m)

    def set_reference(self, reference: Reference) -> None:
        """Follow a ready-made (e.g. timed, space-time) reference as it is, without re-timing it; its
        last sample becomes the goal. Progress is still held back while the drone lags (max_lag_m)."""
        self._coasted = self.config.coast.max_ticks
        self.goal_m = reference.goal_m.copy()
        self.tracker = ReferenceTracker(reference, self.config.max_lag_m)
        if isinstance(self.controller, RegularMpc):
            self.controller.set_target(self.goal_m)

    def _predicted_wakes(self, ego_m: np.ndarray, tick_now: int, lead_ticks: int, neighbours) -> np.ndarray | None:
        """(N, 12) the neighbours' wakes' effect on each step of the horizon, or None where there is none.
        The planes just predicted the paths of the nearest neighbours; when they took every one within
        their range (3 m: a wake from further off pushes with under 3 % of the weight) those are all it needs."""
        if self.planes.saw_every_neighbour:
            paths = self.planes.paths_m
        else:
            rows = near_rows(neighbours.positions_m, ego_m[0])
            if len(rows) == 0:
                return None
            everyone = self.planes.everyone_paths_m  # predicted this tick by the planes' ranking
            paths = (everyone[:, rows] if everyone is not None
                     else neighbours.predicted_paths(rows, tick_now, self.n, self.config.dt_s, lead_ticks)[0])
        if paths.shape[1] == 0:
            return None
        params = self.model.params
        accel = wake_accel_mps2(ego_m, paths, params.weight_n, params.mass_kg)
        if not accel[:-1].any():
            return None
        return accel[:-1, None] * self.model.disturbance_b[:, 2][None, :]

    def _may_coast(self, x_plan: np.ndarray, window_m: np.ndarray, ego_m: np.ndarray, planes: PlaneSet) -> bool:
        """Whether this step flies the last plan on (agents.control.coast): fewer than max_ticks in a
        row so far, the drone on that plan, the reference moved on as planned, and this tick's planes clear
        of the plan (ego_m (N+1, 3): the plan shifted, as the planes were built around)."""
        rule = self.config.coast
        if self._coasted >= rule.max_ticks:
            return False
        mpc = self.controller.mpc
        predicted = mpc.coast_prediction()
        if predicted is None or not on_plan(predicted, x_plan, rule):
            return False
        if isinstance(self.controller, RegularMpc):
            window_m = self.controller.x_ref[:, POS]
        elif not reference_moved_on(self._last_window, window_m, rule):
            return False
        if not plan_arrives(ego_m, window_m, rule):
            return False
        return planes_clear(planes.world_coefficients(planes.normals_scaled), planes.offsets(planes.normals_scaled),
                            planes.active, ego_m[1:], rule.clearance_m)

    def step(self, tick: int, state: np.ndarray, neighbours: Neighbours | list[NeighbourTrack], delay_ticks: int = 0,
             flown_wrench: np.ndarray | None = None, late_ticks: int = 0) -> PilotStep:
        """state: (12,) measured at `tick`; neighbours: what is known of the others at this tick;
        delay_ticks: how many ticks late the command will be flown (agents.control.delay). With a delay the
        MPC plans from the state predicted for tick + delay_ticks (with the inputs already sent).
        flown_wrench: (4,) what was really flown from tick - 1 to tick, if the plant says (the
        disturbance estimate must not take a late command or a hold for a disturbance).
        late_ticks: how much later than that the command may be flown (an agent falling behind): the
        planes grow by what a neighbour covers meanwhile, and the reference slows down."""
        mpc = self.controller.mpc
        late = min(max(int(late_ticks), 0), self.config.max_late_ticks)
        lateness_s = late * self.config.dt_s
        d = min(max(int(delay_ticks), 0), MAX_DELAY_TICKS, self.n - 1)
        disturbance = None
        if self.observer is not None:
            if self._prev_tick != tick - 1:
                self.observer.forget()  # ticks were skipped: its one-step prediction is not for this one
            elif flown_wrench is not None:
                self.observer.flown(flown_wrench - self.model.params.hover_input)
            self.observer.update(state)
            disturbance = self.observer.step_term
        pace = 1.0 / (1.0 + self.config.late_pace_per_tick * late) if late else 1.0
        y_all, v_all = self.tracker.window(state[POS], self.n + d, pace)
        x_plan = state
        if d:
            ahead = predict_ahead(self.model, state, self.schedule, tick, d, disturbance, out=self._ahead)
            x_plan = ahead[d]
        # stage 0 moved on by one tick, unless ticks were skipped (a busy realtime agent) or d changed
        mpc.set_advance(1 if self._last_aim_tick is None else tick + d - self._last_aim_tick)
        self._last_aim_tick = tick + d
        ego = mpc.ego_guess(x_plan, self._ego_guess)
        if self.config.predict_wakes and not isinstance(neighbours, Neighbours):
            neighbours = Neighbours.from_tracks(neighbours)
        planes = self.planes.build(self.drone_id, ego, tick + d, neighbours, lead_ticks=d, lateness_s=lateness_s)
        window = y_all[d:]
        coast = self._may_coast(x_plan, window, ego, planes)
        self._last_window[:] = window
        wakes = (self._predicted_wakes(ego, tick + d, d, neighbours) if self.config.predict_wakes and not coast
                 else None)
        if coast:
            result = mpc.coast(x_plan)
            self._coasted += 1
            plan_wakes = self._plan_wakes  # the last solve's, moved on by the ticks since
            step_wake = None if plan_wakes is None else plan_wakes[min(self._coasted, len(plan_wakes) - 1)]
            if isinstance(self.controller, RegularMpc):
                y_all[:] = self.goal_m
        elif isinstance(self.controller, RegularMpc):  # the paper's regular MPC: the goal, no path, no observer
            result = self.controller.step(x_plan, planes)
            y_all[:] = self.goal_m
        else:
            result = self.controller.step(x_plan, y_all[d:], v_all[d:], planes, disturbance, known_steps=wakes)
        if not coast:
            self._coasted = 0
            self._plan_wakes = wakes
            step_wake = None if wakes is None else wakes[0]
        hover = self.model.params.hover_input
        du_plan = self._du_plan
        du_plan[:] = result.inputs
        du_plan[0] = result.wrench - hover  # a fallback's wrench is what gets flown
        self.schedule.store(tick + d, du_plan)
        if self.observer is not None:
            # unless the plant says otherwise; the wake it expects is not for the estimate to learn
            self.observer.predict(state, self.schedule.at(tick), step_wake)
            self._prev_tick = tick
        # a failed solve has no plan worth flying open loop: the world's own hold bridges its gaps
        k = min(self.config.commands_ahead_ticks, self.n - 1) if result.ok else 0
        if self.model.interface is ControlInterface.MOTORS:
            command = self.model.mixer.rpm(result.wrench)
            command_ahead = self.model.mixer.rpm((hover[None, :] + du_plan[1:k + 1]).T).T if k else _NO_COMMAND_AHEAD
        else:
            command = result.wrench
            command_ahead = (hover[None, :] + np.clip(du_plan[1:k + 1], self.model.input_lower, self.model.input_upper)
                             if k else _NO_COMMAND_AHEAD)
        trajectory = self._trajectory
        if d:
            trajectory[:d] = ahead[:d, POS]
        trajectory[d:] = result.states[: self.n + 1 - d, POS]
        return PilotStep(result=result, command=command, planes=planes, reference_m=y_all[d:], aim_tick=tick + d,
                         command_ahead=command_ahead, trajectory_m=trajectory, tick=tick, lateness_s=lateness_s)
