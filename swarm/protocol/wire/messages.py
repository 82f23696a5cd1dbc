"""The messages on the swarm bus: one frozen dataclass per type, with its size limits and constants.

Each field carries its wire spec (swarm.protocol.wire.codec); constructing a message or unpacking one
validates every field the same way. Units are in the field names (``_m``, ``_s``, ``_mps``, ...).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from swarm.core.choices import Clock, ControlCommand, ControlInterface, DroneMode, EventKind, FallbackKind, PathStatus
from swarm.protocol.wire.codec import (
    _F64,
    _I32,
    _MAX_INT32,
    _MAX_INT64,
    _MESSAGE_TYPES,
    Message,
    WireError,
    _Array,
    _Bool,
    _Dim,
    _empty,
    _Float,
    _Int,
    _Str,
    _wire,
)

MAX_DRONES = 1024
MAX_HORIZON = 400  # MPC steps N; a Plan carries N + 1 predicted stages
MAX_PLANES = MAX_HORIZON * 16
MAX_REFERENCE_POINTS = 4096
MAX_WAYPOINTS = 4096
MAX_TEXT_CHARS = 4096
MAX_SCENARIO_CHARS = 256 * 1024
PLANES_EVERY_TICKS = 4  # an agent publishes its plan (with planes) on ticks divisible by this
MAX_EARLIER_TICKS = 64  # a plan's `earlier_*` rows: the solver figures of the ticks since the last plan
# the columns of a plan's `earlier_stats`: one row per answered tick since the agent's previous plan
EARLIER_STATS_COLUMNS = ("solve_ms", "ok", "tracking_error_m", "slack_max_m", "lead_ticks", "coasted")
MAX_LEAD_TICKS = 64  # how far past the answered tick a command may aim, and its planned rpm reach

PATH_STATUSES = tuple(PathStatus)
FALLBACK_KINDS = ("", *FallbackKind)

_N_DRONES = _Dim("n_drones", 0, MAX_DRONES)
_N_STAGES = _Dim("n_stages", 1, MAX_HORIZON + 1)
_N_PLANES = _Dim("n_planes", 0, MAX_PLANES)
_N_REFERENCE = _Dim("n_reference", 0, MAX_REFERENCE_POINTS)
_N_WAYPOINTS = _Dim("n_waypoints", 0, MAX_WAYPOINTS)
_N_TRAJECTORY = _Dim("n_trajectory", 0, MAX_HORIZON + 1)
_N_RELAYED = _Dim("n_relayed", 0, MAX_DRONES)
_N_LAGGED = _Dim("n_lagged", 0, MAX_DRONES)
_N_FLOWN = _Dim("n_flown", 0, MAX_DRONES)
_N_SETPOINTS_FLOWN = _Dim("n_setpoints_flown", 0, MAX_DRONES)
_N_AHEAD = _Dim("n_ahead", 0, MAX_LEAD_TICKS)
_N_EARLIER = _Dim("n_earlier", 0, MAX_EARLIER_TICKS)

_DRONE_ID = _Int(0, _MAX_INT32)
_TICK = _Int(0, _MAX_INT64)
_TIME_S = _Float(nonneg=True)
_VEC3 = _Array(_F64, (3,))


@dataclass(frozen=True, eq=False)
class DroneStates(Message):
    """States of all drones at one world tick (published on ``keys.states``).

    Row i of every array describes drone ``ids[i]``; ``n`` drones (0 <= n <= 1024).
    """

    TYPE: ClassVar[str] = "drone_states"

    tick: int = _wire(_TICK)  # physics tick counter
    sim_time_s: float = _wire(_TIME_S)
    ids: np.ndarray = _wire(_Array(_I32, (_N_DRONES,), lo=0))  # (n,) drone ids, unique
    position_m: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) world frame
    quaternion_xyzw: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 4)))  # (n,4) body->world
    euler_rad: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) Z-Y-X: roll, pitch, yaw
    velocity_mps: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) world frame
    body_rates_radps: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) body frame p,q,r
    mode: np.ndarray = _wire(_Array(_I32, (_N_DRONES,), lo=0, hi=int(max(DroneMode))))  # (n,) DroneMode
    # The agents' predicted positions, relayed by the world: row i is drone ids[i]'s prediction made
    # at tick trajectory_tick[i] (stage 0 = that tick; -1: none). Either n rows or none at all.
    trajectories_m: np.ndarray = _wire(_Array(_F64, (_N_RELAYED, _N_TRAJECTORY, 3)),
                                       default_factory=_empty(0, 0, 3))  # (n, T, 3) world
    trajectory_tick: np.ndarray = _wire(_Array(_I32, (_N_RELAYED,), lo=-1),
                                        default_factory=_empty(0, dtype=_I32))  # (n,)
    # How late each drone's latest command arrived: the world tick it came in for minus the tick it
    # answers (0: in time for its own tick; -1: none yet). Agents plan this many ticks ahead.
    command_lag_ticks: np.ndarray = _wire(_Array(_I32, (_N_LAGGED,), lo=-1),
                                          default_factory=_empty(0, dtype=_I32))  # (n,) or none
    # (n, 4) or none: the motor speeds the world flew in the step that led to these states, rev/min
    # (the command's, a planned row, or the hover-hold's): what an agent's estimator should assume
    rpm_flown: np.ndarray = _wire(_Array(_F64, (_N_FLOWN, 4), lo=0.0), default_factory=_empty(0, 4))
    # (n, 4) or none: the setpoints [thrust_n, roll_rad, pitch_rad, yaw_rate_radps] each drone's
    # attitude loop flew in that step (an attitude_command's, or the hover-hold's); zeros for a drone
    # flown by motor_command
    setpoints_flown: np.ndarray = _wire(_Array(_F64, (_N_SETPOINTS_FLOWN, 4)), default_factory=_empty(0, 4))
    # realtime: the fraction of real time the world's clock runs at (a tick every control_dt_s / speed of
    # wall time; agents scale their wall-clock solve budget by it); 0 while it is paced by the answers
    # (the measuring start of `--speed auto`); realtime only
    speed: float = _wire(_Float(nonneg=True), default=1.0)

    def _check(self) -> None:
        if self.trajectories_m.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "trajectories_m: needs one row per drone, or none")
        if self.command_lag_ticks.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "command_lag_ticks: needs one entry per drone, or none")
        if self.rpm_flown.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "rpm_flown: needs one row per drone, or none")
        if self.setpoints_flown.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "setpoints_flown: needs one row per drone, or none")
        if len(np.unique(self.ids)) != len(self.ids):
            raise WireError("range", "ids: duplicate drone ids")

    @property
    def n_drones(self) -> int:
        return int(self.ids.shape[0])

    def __contains__(self, drone_id: int) -> bool:
        return bool((self.ids == drone_id).any())

    def index_of(self, drone_id: int) -> int:
        """Row of ``drone_id`` in every array; raises KeyError if absent."""
        rows = np.flatnonzero(self.ids == drone_id)
        if rows.size == 0:
            raise KeyError(drone_id)
        return int(rows[0])

    def state_vector(self, drone_id: int) -> np.ndarray:
        """(12,) float64 ``[position_m(3), velocity_mps(3), euler_rad(3), body_rates_radps(3)]``.

        Position/velocity in world frame, Euler Z-Y-X (roll, pitch, yaw), body rates in
        body frame. Returns a new writable array; raises KeyError if absent.
        """
        i = self.index_of(drone_id)
        return np.concatenate(
            (self.position_m[i], self.velocity_mps[i], self.euler_rad[i], self.body_rates_radps[i])
        )


class _AimedCommand:
    """What both command kinds share: the tick they answer and the tick they aim at."""

    tick: int
    aim_tick: int

    def _check(self) -> None:
        if self.aim_tick != -1 and not self.tick <= self.aim_tick <= self.tick + MAX_LEAD_TICKS:
            raise WireError("range", f"aim_tick={self.aim_tick} must be -1 or within {MAX_LEAD_TICKS} ticks "
                                     f"from tick={self.tick} on")

    @property
    def first_tick(self) -> int:
        """The tick at whose step the first row is flown."""
        return self.tick if self.aim_tick < 0 else self.aim_tick


@dataclass(frozen=True, eq=False)
class MotorCommand(_AimedCommand, Message):
    """Motor speeds from one agent (``keys.command``), answering state tick ``tick``."""

    TYPE: ClassVar[str] = "motor_command"
    INTERFACE: ClassVar[ControlInterface] = ControlInterface.MOTORS

    drone_id: int = _wire(_DRONE_ID)
    tick: int = _wire(_TICK)  # the DroneStates.tick this command answers
    rpm: np.ndarray = _wire(_Array(_F64, (4,), lo=0.0))  # (4,) motor speeds, rev/min
    seq: int = _wire(_Int(0))  # per-agent sequence number
    # (T, 3) the agent's predicted positions, stage 0 = tick; the world relays them to every agent
    trajectory_m: np.ndarray = _wire(_Array(_F64, (_N_TRAJECTORY, 3)), default_factory=_empty(0, 3))
    # The tick whose step rpm are for (-1: tick itself). An agent whose commands arrive d ticks late
    # aims at tick + d; the world never flies them before that tick.
    aim_tick: int = _wire(_Int(-1, _MAX_INT64), default=-1)
    # (K, 4) the planned motor speeds for the K ticks after the aimed one, rev/min: the world flies
    # them while the next command is late or lost
    rpm_ahead: np.ndarray = _wire(_Array(_F64, (_N_AHEAD, 4), lo=0.0), default_factory=_empty(0, 4))

    def rows(self) -> np.ndarray:
        """(1 + K, 4) rpm for the first tick and the K after it."""
        # (concatenate, not vstack: the world calls this for every command, and vstack's wrappers cost more)
        return np.concatenate((self.rpm[None, :], self.rpm_ahead)) if len(self.rpm_ahead) else self.rpm[None, :]


@dataclass(frozen=True, eq=False)
class AttitudeCommand(_AimedCommand, Message):
    """Setpoints for the drone's own attitude loop from one agent (``keys.command``), answering state
    tick ``tick``: collective thrust along body z, Z-Y-X roll and pitch, body yaw rate."""

    TYPE: ClassVar[str] = "attitude_command"
    INTERFACE: ClassVar[ControlInterface] = ControlInterface.ATTITUDE

    drone_id: int = _wire(_DRONE_ID)
    tick: int = _wire(_TICK)  # the DroneStates.tick this command answers
    thrust_n: float = _wire(_Float(nonneg=True))  # N
    roll_rad: float = _wire(_Float())
    pitch_rad: float = _wire(_Float())
    yaw_rate_radps: float = _wire(_Float())
    seq: int = _wire(_Int(0))  # per-agent sequence number
    # (T, 3) the agent's predicted positions, stage 0 = tick; the world relays them to every agent
    trajectory_m: np.ndarray = _wire(_Array(_F64, (_N_TRAJECTORY, 3)), default_factory=_empty(0, 3))
    # the tick whose step the setpoint is for (-1: tick itself), as in motor_command
    aim_tick: int = _wire(_Int(-1, _MAX_INT64), default=-1)
    # (K, 4) planned setpoints [thrust_n, roll_rad, pitch_rad, yaw_rate_radps] for the K ticks after
    # the aimed one: the world flies them while the next command is late or lost
    setpoints_ahead: np.ndarray = _wire(_Array(_F64, (_N_AHEAD, 4)), default_factory=_empty(0, 4))

    @property
    def setpoint(self) -> np.ndarray:
        """(4,) [thrust_n, roll_rad, pitch_rad, yaw_rate_radps]."""
        return np.array([self.thrust_n, self.roll_rad, self.pitch_rad, self.yaw_rate_radps])

    def rows(self) -> np.ndarray:
        """(1 + K, 4) setpoints for the first tick and the K after it."""
        first = self.setpoint[None, :]
        return np.concatenate((first, self.setpoints_ahead)) if len(self.setpoints_ahead) else first


COMMAND_TYPES: tuple[type[MotorCommand] | type[AttitudeCommand], ...] = (MotorCommand, AttitudeCommand)
"""What an agent may send on ``keys.command``."""


@dataclass(frozen=True, eq=False)
class Plan(Message):
    """An agent's MPC solution (``keys.plan``): prediction, separating planes, solver stats.

    ``N + 1`` predicted stages (N <= 400), ``M`` planes (M <= 6400), ``R`` reference points.
    Plane j constrains stage ``plane_stage[j]``: ``normal . p <= offset + slack`` against
    neighbour ``plane_neighbour[j]``.
    """

    TYPE: ClassVar[str] = "plan"

    drone_id: int = _wire(_DRONE_ID)
    tick: int = _wire(_TICK)  # state tick the plan was computed from
    sim_time_s: float = _wire(_TIME_S)
    dt_s: float = _wire(_Float())  # stage spacing, > 0
    positions_m: np.ndarray = _wire(_Array(_F64, (_N_STAGES, 3)))  # (N+1,3) world
    velocities_mps: np.ndarray = _wire(_Array(_F64, (_N_STAGES, 3)))  # (N+1,3) world
    plane_normals: np.ndarray = _wire(_Array(_F64, (_N_PLANES, 3)))  # (M,3) unit, world
    plane_offsets: np.ndarray = _wire(_Array(_F64, (_N_PLANES,)))  # (M,) m
    plane_stage: np.ndarray = _wire(_Array(_I32, (_N_PLANES,), lo=0))  # (M,) stage index
    plane_neighbour: np.ndarray = _wire(_Array(_I32, (_N_PLANES,), lo=0))  # (M,) drone id
    slack_m: np.ndarray = _wire(_Array(_F64, (_N_PLANES,), lo=0.0))  # (M,) m
    solve_ms: float = _wire(_Float(nonneg=True))
    qp_iterations: int = _wire(_Int(0))
    status: str = _wire(_Str())  # short solver status, e.g. "solved"
    goal_m: np.ndarray = _wire(_VEC3)  # (3,) world
    reference_m: np.ndarray = _wire(
        _Array(_F64, (_N_REFERENCE, 3)), default_factory=_empty(0, 3)
    )  # (R,3) world, may be empty
    # stage 0 of positions/velocities/reference is tick + lead_ticks: an agent whose commands arrive
    # late plans from the state it predicts for the tick they will be flown
    lead_ticks: int = _wire(_Int(0, MAX_LEAD_TICKS), default=0)
    # the solver figures of the ticks answered since the previous plan (which were not published):
    # earlier_stats row k (EARLIER_STATS_COLUMNS; tracking_error_m -1 when there was no reference)
    # belongs to tick earlier_ticks[k]
    earlier_ticks: np.ndarray = _wire(_Array(_I32, (_N_EARLIER,), lo=0), default_factory=_empty(0, dtype=_I32))
    earlier_stats: np.ndarray = _wire(_Array(_F64, (_N_EARLIER, len(EARLIER_STATS_COLUMNS))),
                                      default_factory=_empty(0, len(EARLIER_STATS_COLUMNS)))
    # what the drone flies instead when the solve was not accepted (FallbackKind), "" when it was
    fallback: str = _wire(_Str(choices=FALLBACK_KINDS), default="")
    # this tick flew the agent's last plan on, moved by a tick, without a solve (solve_ms is then the
    # time that took, and qp_iterations 0)
    coasted: bool = _wire(_Bool(), default=False)
    # how much later than its lead the agent expected this command to be flown (it falls behind): its
    # planes grew by what a neighbour covers in that time, and its reference slowed (agents.control.pilot)
    lateness_s: float = _wire(_Float(nonneg=True), default=0.0)

    def _check(self) -> None:
        if self.dt_s <= 0.0:
            raise WireError("range", f"dt_s={self.dt_s} must be > 0")
        if self.plane_stage.size and self.plane_stage.max() >= self.positions_m.shape[0]:
            raise WireError("range", "plane_stage refers past the last predicted stage")

    @property
    def horizon(self) -> int:
        """N, the number of MPC steps (positions has N + 1 rows)."""
        return int(self.positions_m.shape[0]) - 1


@dataclass(frozen=True, eq=False)
class JoinRequest(Message):
    """Agent -> world query on ``keys.join``: spawn drone ``drone_id`` at ``start_m``."""

    TYPE: ClassVar[str] = "join_request"

    drone_id: int = _wire(_DRONE_ID)
    start_m: np.ndarray = _wire(_VEC3)  # (3,) world
    goal_m: np.ndarray = _wire(_VEC3)  # (3,) world
    pid: int = _wire(_Int(0))  # agent OS process id (diagnostics)
    host: str = _wire(_Str(255))


@dataclass(frozen=True, eq=False)
class JoinReply(Message):
    """World -> agent reply to a JoinRequest; ``reason`` explains a refusal."""

    TYPE: ClassVar[str] = "join_reply"

    ok: bool = _wire(_Bool())
    reason: str = _wire(_Str(MAX_TEXT_CHARS))
    run_id: str = _wire(_Str())
    physics_hz: float = _wire(_Float(nonneg=True))
    control_hz: float = _wire(_Float(nonneg=True))
    clock: str = _wire(_Str(choices=tuple(Clock)))  # the world's clock
    tick: int = _wire(_TICK)  # world tick at the time of the reply
    scenario_toml: str = _wire(_Str(MAX_SCENARIO_CHARS), default="")  # the run's resolved scenario
    # the agent's key, hex (swarm.protocol.auth): its commands and its ready and leave events carry
    # HMAC-SHA256(key, payload)[:16] as their zenoh attachment, or the world takes them as forged
    drone_key_hex: str = _wire(_Str(2 * 64), default="")


@dataclass(frozen=True, eq=False)
class PathRequest(Message):
    """Agent -> planner query on ``keys.planner``."""

    TYPE: ClassVar[str] = "path_request"

    drone_id: int = _wire(_DRONE_ID)
    start_m: np.ndarray = _wire(_VEC3)  # (3,) world
    goal_m: np.ndarray = _wire(_VEC3)  # (3,) world
    algorithm: str = _wire(_Str())  # e.g. "astar"
    max_speed_mps: float = _wire(_Float(nonneg=True))  # for timing the waypoints
    request_id: int = _wire(_Int(0))  # echoed in the reply


@dataclass(frozen=True, eq=False)
class PathReply(Message):
    """Planner -> agent reply: ``W`` timed waypoints (empty unless status == "ok")."""

    TYPE: ClassVar[str] = "path_reply"

    request_id: int = _wire(_Int(0))
    status: str = _wire(_Str(choices=PATH_STATUSES))
    waypoints_m: np.ndarray = _wire(_Array(_F64, (_N_WAYPOINTS, 3)))  # (W,3) world
    times_s: np.ndarray = _wire(_Array(_F64, (_N_WAYPOINTS,)))  # (W,) from start of the path
    planning_ms: float = _wire(_Float(nonneg=True))
    algorithm: str = _wire(_Str())


@dataclass(frozen=True, eq=False)
class Event(Message):
    """Something worth logging (``keys.events``): collision, join, shutdown, ..."""

    TYPE: ClassVar[str] = "event"

    sim_time_s: float = _wire(_TIME_S)
    tick: int = _wire(_TICK)
    kind: str = _wire(_Str(choices=tuple(EventKind)))  # swarm.core.choices.EventKind, e.g. "collision"
    drone_id: int = _wire(_Int(-1, _MAX_INT32))  # -1 when no drone is concerned
    text: str = _wire(_Str(MAX_TEXT_CHARS))


@dataclass(frozen=True, eq=False)
class Control(Message):
    """Run control on ``keys.control``; ``command`` is e.g. "shutdown"."""

    TYPE: ClassVar[str] = "control"

    command: str = _wire(_Str(choices=tuple(ControlCommand)))
    reason: str = _wire(_Str(MAX_TEXT_CHARS), default="")


MESSAGE_TYPES: dict[str, type[Message]] = _MESSAGE_TYPES
