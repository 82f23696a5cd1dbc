"""The world's drone-slot policy: who flies each drone body, and what it flies each tick.

Pure: no bus, no physics engine, no threads, no clock of its own. The world node calls it with its
lock held, passes in the times (monotonic seconds), the tick and the drones' physics states, and acts
on what it returns: `Report`s to publish (events, and faults for the statistics), and per drone per
tick a `FlyRow` (the agent's motor speeds, or its setpoints for the attitude loop) or a `HoverAt` (the
hover-hold controller's target).

A drone's slot goes WAITING (spawned, until its agent says "ready") -> FLOWN -> HELD (agent lost,
silent or late; a silent one that answers again, or a late one in time again, is FLOWN again), and
LEAVING once its agent says "leave" (its body is removed at the next tick). A new agent may take a
drone back that is held, or whose agent is gone.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from swarm.core.attitude import setpoint_limits
from swarm.core.choices import ControlInterface, DroneMode, EventKind, HoldReason
from swarm.core.command_buffer import MAX_DELAY_TICKS, CommandBuffer
from swarm.core.hold import GUARD_BRAKE_MPS2, GUARD_HEIGHT_M, GUARD_LOOKAHEAD_S
from swarm.core.scenario import MAX_FAULT_DELAY_MS
from swarm.core.vehicle import CF2X
from world.hold_point import HOLD_LOOKAHEAD_S, hold_point, predicted_positions

COMMAND_DEADLINE_S = 2.0  # lockstep: the longest the world waits for a tick's answers (wall clock)
# An agent whose last command is older than this goes to hover-hold (and is no longer waited for):
# a stopped agent is held within HANG_TIMEOUT_S of its stop, and so within half a second.
HANG_TIMEOUT_S = 0.4
# ... but every agent gets at least this long to answer a tick, however old its last command (after a
# tick that waited for a slow neighbour, the fast ones' last commands are old already)
ANSWER_GRACE_S = 0.25
# ... and only while at least this fraction of the flown drones' agents have answered the tick: an
# agent behind the others is hung, agents late together are a slow machine (waited for to the deadline)
SILENT_ANSWERED_FRACTION = 0.5
# An agent's first answer after it (re)joins may take this long before it counts as silent: its first
# solve on a machine busy starting many agents is slow, not hung (a SIGSTOP later is held as before)
FIRST_ANSWER_TIMEOUT_S = 10.0
WARM_UP_ANSWERS = 1
# Lockstep: an agent is silent only once it has been quiet SLOW_ANSWER_FACTOR times longer than the
# slowest answer the others gave over the last SLOW_ANSWER_WINDOW_TICKS ticks (and at least the hang
# timeout): 32 agents on 2 cores answer the first ticks up to ~0.4 s late, all of them, and that is
# a slow machine; a stopped agent in a swarm answering in milliseconds is still held after 0.4 s.
SLOW_ANSWER_FACTOR = 4.0
SLOW_ANSWER_WINDOW_TICKS = 48
# A gap in a drone's commands (late, lost) is bridged by the hover-hold controller following the
# agent's own predicted trajectory, closed loop on the true state, for at most this many ticks past
# the tick the trajectory was made at; after that it stops where the plan got to.
BRIDGE_TICKS = 12
LOSS_CONFIRM_S = 0.1  # a lost agent is reported this long after it is held (unless the run is stopping)

# Realtime: an agent whose commands came in time to be flown (for their tick or the one after) for
# fewer than LATE_HOLD_FRACTION of the last LATE_WINDOW_TICKS ticks cannot fly its drone (an
# overloaded machine: it answers late and rarely, the gaps between are bridged); the world holds the
# drone until its commands come in time for LATE_RESUME_FRACTION of the ticks again.
LATE_WINDOW_TICKS = 48
LATE_HOLD_FRACTION = 0.5
LATE_RESUME_FRACTION = 0.8

# The world's firmware keeps a flown drone off the ground (swarm.core.hold: GUARD_HEIGHT_M, GUARD_LOOKAHEAD_S,
# GUARD_BRAKE_MPS2, shared with the pilots, which plan no descent it would catch) and holds it until it has
# hovered at or above the flight floor for GUARD_HOLD_S.
GUARD_HOLD_S = 0.5
GUARD_SETTLED_MPS = 0.3

# A command must answer a tick the world has published (one from the future would become the slot's
# latest and make every real command look out of order: the drone frozen), and one no older than
# this: as long as a scenario's link faults can hold an answer up (its states and its command each
# delayed by MAX_FAULT_DELAY_MS) and then some for a machine too busy to answer. Anything between
# MAX_DELAY_TICKS and this late is taken as today: not flown, counted too late.
MAX_ANSWER_AGE_S = 2 * MAX_FAULT_DELAY_MS / 1000.0 + 10.0
# A command's rpm above the motor limit (what the world flies, and what an agent's mixer clips to)
# are refused; this much above it is float noise. So are setpoints beyond the attitude loop's limits.
RPM_TOLERANCE = 1.0
SETPOINT_TOLERANCE = 1e-6
SETPOINT_NAMES = ("thrust_n", "roll_rad", "pitch_rad", "yaw_rate_radps")
# The attitude loop's watchdog: with no new setpoint it keeps flying the last one this long (s), then
# levels and holds position (the bridging hover-hold), reported as a fault (the Crazyflie levels
# after 0.5 s; a swarm's neighbours are closer than that)
WATCHDOG_S = 0.1

_YAW = 8  # index of the yaw in a (12,) state [pos 3, vel 3, roll pitch yaw, body rates 3]

StateOf = Callable[[int], np.ndarray | None]  # a drone's current (12,) state, None when it has no body


class SlotState(enum.Enum):
    """Where a drone's slot in the world stands: waiting for its agent, flown, held or leaving."""

    WAITING = "waiting"  # spawned, until its agent says "ready": held in place, not waited for
    FLOWN = "flown"  # flown by its agent's commands (the gaps between them bridged)
    HELD = "held"  # in hover-hold: its agent is lost, silent or late (see Slot.hold_reason)
    LEAVING = "leaving"  # its agent left: held until its body is removed at the next tick

    @property
    def wire_mode(self) -> DroneMode:
        """What `DroneStates.mode` says of it."""
        if self is SlotState.FLOWN:
            return DroneMode.FLOWN
        if self is SlotState.WAITING:
            return DroneMode.WAITING
        return DroneMode.HOVER_HOLD


class Command(Protocol):
    """What the arbiter reads of a command (`swarm.protocol.wire.MotorCommand` and `AttitudeCommand`)."""

    INTERFACE: ControlInterface  # what its rows are: motor rpm, or attitude setpoints
    drone_id: int
    tick: int  # the state tick it answers
    trajectory_m: np.ndarray  # (T, 3) the agent's predicted positions, stage 0 = tick; may be empty

    @property
    def first_tick(self) -> int: ...  # the tick at whose step its first row is flown

    def rows(self) -> np.ndarray: ...  # (1 + K, 4) for its first tick and the K after


@dataclass
class Slot:
    """One drone body and what the world knows of the agent that flies it."""

    drone_id: int
    start_m: np.ndarray
    goal_m: np.ndarray
    state: SlotState = SlotState.WAITING
    # the last few commands' rows (rpm or setpoints) for their first tick and the planned ones after
    plans: CommandBuffer = field(default_factory=CommandBuffer)
    interface: ControlInterface = ControlInterface.MOTORS  # of its latest command
    command_tick: int = -1  # the state tick the latest command answers
    command_lag_ticks: int = -1  # how late it came (world tick it arrived for - command_tick)
    command_wall_s: float = 0.0
    agent_alive: bool = True
    hold_position_m: np.ndarray | None = None
    hold_yaw_rad: float = 0.0
    joined_tick: int = 0
    pid: int = 0
    host: str = ""
    misses_in_row: int = 0
    ready: bool = False
    trajectory_m: np.ndarray | None = None  # the agent's last predicted positions, relayed to all
    gap_hold_m: np.ndarray | None = None  # flown, but no command covers the tick: held here meanwhile
    gap_yaw_rad: float = 0.0
    hold_reason: HoldReason | None = None  # why it is HELD
    # realtime: the first tick of each recent command that came in time to be flown, by tick % LATE_WINDOW
    in_time_ticks: np.ndarray = field(default_factory=lambda: np.full(LATE_WINDOW_TICKS, -1, dtype=np.int64))
    flown_since_tick: int = 0
    trajectory_tick: int = -1
    answers: int = 0  # commands its agent has sent since it (re)joined
    first_command_tick: int = -1  # the tick its first flown command since it (re)joined aims at
    key: bytes = b""  # its agent's key (swarm.protocol.auth): what it sends carries this key's tag
    guard_since_s: float = 0.0  # when the ground guard caught it
    place_hold: bool = False  # just held: its hold point is chosen clear of the others at the next decide()
    gap_braked: bool = False  # this gap's bridging would have closed on another drone: it stopped instead
    hold_choice: str = ""  # which (world.hold_point.HOLD_CHOICES), for the event and the tests


@dataclass(frozen=True)
class Report:
    """Something to publish as an event (and, if `fault`, to record among the world's faults)."""

    kind: EventKind
    drone_id: int
    text: str
    fault: bool = False
    after_s: float = 0.0  # report it this much later, unless the run is stopping by then


@dataclass
class Outcome:
    """What a message did to the slots."""

    changed: bool = False  # the slots changed: whoever waits on them looks again
    reports: list[Report] = field(default_factory=list)
    refusal: str = ""  # a refused join, or a command out of range: why


@dataclass
class Admission:
    """The start of a tick: bodies to spawn and to remove, and what to report of them."""

    spawned: list[Slot] = field(default_factory=list)
    removed: list[int] = field(default_factory=list)
    reports: list[Report] = field(default_factory=list)


@dataclass
class Awaited:
    """Lockstep: the drones whose command for the tick is still awaited, and when the first of them
    goes silent (monotonic s; None when none is awaited)."""

    drone_ids: list[int] = field(default_factory=list)
    silent_at: float | None = None
    reports: list[Report] = field(default_factory=list)


@dataclass(frozen=True)
class FlyRow:
    """Fly the agent's command for the tick: (4,) motor rpm, or setpoints for the attitude loop."""

    drone_id: int
    interface: ControlInterface
    values: np.ndarray


@dataclass(frozen=True)
class HoverAt:
    """Fly the hover-hold controller to this position and heading (moving at velocity, if given): by
    motor speeds, or through the drone's attitude loop (`interface`, the one its agent flies by)."""

    drone_id: int
    position_m: np.ndarray
    yaw_rad: float
    velocity_mps: np.ndarray | None = None
    interface: ControlInterface = ControlInterface.MOTORS


Flight = FlyRow | HoverAt


@dataclass
class Counts:
    """The arbiter's tallies for the world's statistics: deadline misses, late commands, watchdog trips,
    joins and leaves."""

    deadline_misses: int = 0
    too_late: int = 0  # commands not flown: more than MAX_DELAY_TICKS late
    watchdog: int = 0  # attitude loops that ran out of setpoints
    joins: int = 0
    leaves: int = 0


class Arbiter:
    """The slots of the world's drones and the rules they change by (not thread-safe: the caller locks)."""

    def __init__(self, contains: Callable[[tuple[float, ...]], bool], control_dt_s: float,
                 hang_timeout_s: float = HANG_TIMEOUT_S, max_rpm: float = CF2X.max_rpm,
                 warm_up_answers: int = WARM_UP_ANSWERS, interface: ControlInterface = ControlInterface.MOTORS,
                 join_clearance_m: float = 0.0, scenario_starts: dict[int, np.ndarray] | None = None,
                 hold_volume_m: tuple[np.ndarray, np.ndarray] | None = None, hold_keep_m: float = 0.0):
        self.contains = contains  # whether a start position lies inside the world's bounds
        self.control_dt_s = control_dt_s
        # how late (world ticks past the tick answered) a command may come and still be taken
        self.max_answer_age_ticks = max(math.ceil(MAX_ANSWER_AGE_S / control_dt_s - 1e-9), MAX_DELAY_TICKS + 1)
        self.max_rpm = max_rpm  # the motor limit the world's physics flies (world.physics: CF2X)
        self.setpoint_lower, self.setpoint_upper = setpoint_limits(CF2X)
        self._setpoint_floor = self.setpoint_lower - SETPOINT_TOLERANCE  # what a command may ask, per setpoint
        self._setpoint_ceiling = self.setpoint_upper + SETPOINT_TOLERANCE
        self.watchdog_ticks = max(1, round(WATCHDOG_S / control_dt_s))
        self.interface = interface  # the run's: how a drone is held before its agent has said otherwise
        self.join_clearance_m = join_clearance_m  # a new drone keeps this far from every other (0: no rule)
        self.scenario_starts = {} if scenario_starts is None else dict(scenario_starts)
        # a held drone's hold point lies in this volume (lower, upper corners) and keeps hold_keep_m from the
        # others' predicted positions where it can (world.hold_point); 0: held where it is, as it was
        self.hold_volume_m = (np.full(3, -np.inf), np.full(3, np.inf)) if hold_volume_m is None else hold_volume_m
        self.hold_keep_m = hold_keep_m
        self._lookahead_ticks = max(1, round(HOLD_LOOKAHEAD_S / control_dt_s))
        self.watchdog_reports: list[Report] = []  # of the last decide(): attitude loops out of setpoints
        self._hang_base_s = hang_timeout_s  # at 1x real time (set_speed scales them)
        self.hang_timeout_s = hang_timeout_s
        self.hang_grace_s = min(ANSWER_GRACE_S, hang_timeout_s)
        self.warm_up_answers = warm_up_answers  # answers an agent may give slowly after it joins
        self.slots: dict[int, Slot] = {}
        self.pending: list[Slot] = []  # joined, spawned at the next tick
        self.open_tick = 0  # the tick whose step has not taken its commands yet
        self.counts = Counts()
        self._asked: tuple[int, float] = (-1, 0.0)  # lockstep: the tick awaited, and when it was asked
        self._unanswered: set[int] = set()  # lockstep: the drones awaited at the ask that have not answered
        self._slowest_answer_s = np.zeros(SLOW_ANSWER_WINDOW_TICKS)  # per tick (ring): its slowest answer

    def set_speed(self, speed: float) -> None:
        """A realtime clock at `speed` of real time: an agent has 1 / speed times as long to answer
        before it counts as silent (the lateness hold counts ticks: it scales by itself)."""
        scale = 1.0 / speed if speed > 0.0 else 1.0
        self.hang_timeout_s = self._hang_base_s * scale
        self.hang_grace_s = min(ANSWER_GRACE_S, self._hang_base_s) * scale

    # ---- messages ---------------------------------------------------------------------------------

    def join(self, drone_id: int, start_m: np.ndarray, goal_m: np.ndarray, pid: int, host: str, now: float,
             key: bytes = b"", others_m: np.ndarray | None = None) -> Outcome:
        """An agent asks to fly drone_id; refused (Outcome.refusal) while its agent is alive (flown,
        waiting or held: a held drone's agent may come back, and nobody else may take the drone from
        it) or one is queued for it, or the start is out of bounds. A drone whose agent is gone is
        taken back: nothing of the previous agent is flown or relayed for the new one, and its key
        (`key_of`) becomes `key`. The same agent asking again keeps the key it was given. A new body
        is refused within join_clearance_m of the others (others_m: where the bodies of the other
        drones are; the queued ones count at their starts) unless the scenario places it there."""
        slot = self.slots.get(drone_id)
        queued_slot = next((p for p in self.pending if p.drone_id == drone_id), None)
        asked = queued_slot or slot
        if asked is not None and asked.agent_alive and asked.state is SlotState.WAITING \
                and (asked.pid, asked.host) == (pid, host):
            # the same agent asking again: its first reply was lost (a busy world answered after the
            # agent's query timed out). It has the slot: say so again.
            return Outcome()
        queued = queued_slot is not None
        if queued or (slot is not None and slot.agent_alive):
            return Outcome(refusal=f"drone id {drone_id} is already flown by a live agent")
        if not self.contains(tuple(start_m)):
            return Outcome(refusal=f"start {[round(float(v), 3) for v in start_m]} is outside the world bounds")
        if slot is None:
            nearest_m = self._clearance(drone_id, start_m, others_m)
            if nearest_m < self.join_clearance_m:
                return Outcome(refusal=f"start {[round(float(v), 3) for v in start_m]} is {nearest_m:.3f} m from "
                                       f"another drone: a new drone keeps the safety radius "
                                       f"({self.join_clearance_m:g} m) from every other")
            self.pending.append(self._slot(drone_id, start_m, goal_m, pid, host))
            self.pending[-1].key = key
            return Outcome(changed=True)
        slot.key = key
        slot.agent_alive, slot.pid, slot.host, slot.ready = True, pid, host, False
        slot.state = SlotState.WAITING
        slot.goal_m = goal_m.copy()
        slot.command_wall_s = now
        slot.misses_in_row = 0
        slot.trajectory_m, slot.trajectory_tick = None, -1
        slot.plans.clear()
        slot.in_time_ticks.fill(-1)
        slot.command_lag_ticks = -1
        slot.answers = 0
        slot.first_command_tick = -1
        return Outcome(True, [Report(EventKind.REJOIN, drone_id, f"agent pid {pid} on {host} took drone {drone_id} back")])

    def _slot(self, drone_id: int, start_m: np.ndarray, goal_m: np.ndarray, pid: int, host: str) -> Slot:
        slot = Slot(drone_id, start_m.copy(), goal_m.copy(), pid=pid, host=host)
        self._fly_by(slot, self.interface)
        return slot

    def _fly_by(self, slot: Slot, interface: ControlInterface) -> None:
        """From now on the slot's commands (and its holds) are of this interface."""
        slot.interface = interface
        slot.plans.clear()
        slot.plans.last_row_ticks = 1 if interface is ControlInterface.MOTORS else self.watchdog_ticks

    def _clearance(self, drone_id: int, start_m: np.ndarray, others_m: np.ndarray | None) -> float:
        """How far start_m is from the nearest other drone (inf where the scenario puts this one)."""
        placed = self.scenario_starts.get(drone_id)
        if placed is not None and np.allclose(placed, start_m, atol=1e-6):
            return math.inf  # the scenario's own placement (checked when it was loaded)
        points = [p.start_m for p in self.pending if p.drone_id != drone_id]
        if others_m is not None and len(others_m):
            points.extend(np.asarray(others_m, float).reshape(-1, 3))
        if not points:
            return math.inf
        return float(np.linalg.norm(np.asarray(points) - np.asarray(start_m, float), axis=1).min())

    def _slot_or_queued(self, drone_id: int) -> Slot | None:
        """drone_id's slot, or its queued one before the spawn."""
        return self.slots.get(drone_id) or next((p for p in self.pending if p.drone_id == drone_id), None)

    def roster(self) -> list[dict]:
        """Every drone the world has a slot for, and the agent that flies it, as plain values (the
        run directory's drones.json): id, state ("queued" until spawned), pid, host, start and goal
        as the join gave them, and whether its agent is alive."""
        rows = [(slot, slot.state.value) for slot in self.slots.values()] + [(p, "queued") for p in self.pending]
        return [{"id": slot.drone_id, "state": state, "agent_alive": slot.agent_alive, "pid": slot.pid,
                 "host": slot.host, "joined_tick": slot.joined_tick,
                 "start_m": [round(float(v), 4) for v in slot.start_m],
                 "goal_m": [round(float(v), 4) for v in slot.goal_m]}
                for slot, state in sorted(rows, key=lambda row: row[0].drone_id)]

    def key_of(self, drone_id: int) -> bytes:
        """The key of the agent that joined drone_id last (b"": no such drone)."""
        slot = self._slot_or_queued(drone_id)
        return b"" if slot is None else slot.key

    def ready(self, drone_id: int) -> Outcome:
        """Its agent is ready: a waiting drone is flown from the next tick on."""
        slot = self._slot_or_queued(drone_id)
        if slot is None or slot.state is not SlotState.WAITING:
            return Outcome()
        slot.ready = True
        return Outcome(changed=True)

    def leave(self, drone_id: int) -> Outcome:
        """Its agent leaves: the drone is held until its body is removed at the next tick."""
        slot = self.slots.get(drone_id)
        if slot is None:
            return Outcome()
        slot.agent_alive = False
        slot.state = SlotState.LEAVING
        return Outcome(changed=True)

    def agent_lost(self, drone_id: int, state_of: StateOf) -> Outcome:
        """Its agent's liveliness vanished: held at once, reported LOSS_CONFIRM_S later."""
        slot = self.slots.get(drone_id)
        if slot is None or not slot.agent_alive:
            return Outcome()
        slot.agent_alive = False  # (a leaving one is not alive already: its token goes with it, no fault)
        self._hold(slot, HoldReason.AGENT_LOST, state_of)
        return Outcome(True, [Report(EventKind.AGENT_LOST, drone_id, f"agent of drone {drone_id} is gone (liveliness lost)",
                                     fault=True, after_s=LOSS_CONFIRM_S)])

    def accept_command(self, cmd: Command, tick: int, now: float, take_values: bool = True,
                       take_trajectory: bool = True) -> Outcome:
        """The agent answered tick cmd.tick (at `now`, while the world is at `tick`, the newest tick
        whose states it has published); its rpm and trajectory take effect unless they were lost
        (take_values, take_trajectory False). One out of range (see `out_of_range`) is refused
        (Outcome.refusal): the caller counts it as a rejected message."""
        slot = self.slots.get(cmd.drone_id)
        if slot is None or not slot.agent_alive:
            return Outcome()  # nobody's
        rows = cmd.rows()
        refusal = self.out_of_range(cmd, tick, rows)
        if refusal:
            return Outcome(refusal=refusal)
        if cmd.tick < slot.command_tick:
            return Outcome()  # older than what we have: out of order
        first_tick = cmd.first_tick
        flyable = False
        if take_values:
            slot.command_lag_ticks = max(self.open_tick - cmd.tick, 0)
            # one that came later than an agent can plan ahead for is not flown: an overloaded
            # machine or a slow link is better served by the hover-hold than by stale plans
            flyable = slot.command_lag_ticks <= MAX_DELAY_TICKS
            if flyable:
                if cmd.INTERFACE is not slot.interface:  # an agent that changes what it sends
                    self._fly_by(slot, cmd.INTERFACE)
                slot.plans.add(first_tick, rows)
                if slot.first_command_tick < 0:
                    slot.first_command_tick = first_tick
            else:
                self.counts.too_late += 1
        if take_trajectory and len(cmd.trajectory_m):
            slot.trajectory_m, slot.trajectory_tick = cmd.trajectory_m, cmd.tick
        slot.command_tick = cmd.tick
        slot.command_wall_s = now
        slot.answers += 1
        if cmd.tick >= self._asked[0]:
            self._unanswered.discard(slot.drone_id)
        if cmd.tick == self._asked[0]:
            ring = cmd.tick % SLOW_ANSWER_WINDOW_TICKS
            self._slowest_answer_s[ring] = max(self._slowest_answer_s[ring], now - self._asked[1])
        # flown at all: in time for its tick, or the one after (a command covers that one too)
        if flyable and self.open_tick <= first_tick + 1:
            slot.in_time_ticks[first_tick % LATE_WINDOW_TICKS] = first_tick
        # a hung agent that speaks again takes its drone back with a command it can fly: not with the
        # answer it was solving when it stopped, to a tick long gone (a late one must be in time
        # again, one caught by the ground guard must have settled)
        if slot.state is SlotState.HELD and flyable \
                and slot.hold_reason not in (HoldReason.AGENT_LATE, HoldReason.GROUND_GUARD):
            return Outcome(True, [self._resume(slot, tick, f"agent of drone {slot.drone_id} answers again")])
        return Outcome(changed=True)

    def out_of_range(self, cmd: Command, tick: int, rows: np.ndarray | None = None) -> str:
        """Why a well-formed command cannot be an agent's answer ("" if it can): it answers a tick the
        world (at `tick`) has not published, or one more than max_answer_age_ticks before the tick
        it is taken at; it aims more than MAX_DELAY_TICKS past its tick (no agent plans further
        ahead); or it asks a motor for more than the motor limit (an agent's mixer clips to it), or the
        attitude loop for a setpoint beyond its limits."""
        if cmd.tick > tick:
            return f"command for tick {cmd.tick}: the world is at tick {tick}"
        if self.open_tick - cmd.tick > self.max_answer_age_ticks:
            return (f"command for tick {cmd.tick}: more than {self.max_answer_age_ticks} ticks before "
                    f"tick {self.open_tick}")
        lead = cmd.first_tick - cmd.tick
        if not 0 <= lead <= MAX_DELAY_TICKS:
            return f"command for tick {cmd.tick} aims at tick {cmd.first_tick}: more than {MAX_DELAY_TICKS} ticks ahead"
        rows = cmd.rows() if rows is None else rows
        if cmd.INTERFACE is ControlInterface.MOTORS:
            fastest = float(rows.max())
            if not fastest <= self.max_rpm + RPM_TOLERANCE:
                return f"command for tick {cmd.tick}: {fastest:.1f} rpm is above the motor limit {self.max_rpm:.1f} rpm"
            return ""
        outside = (rows < self._setpoint_floor) | (rows > self._setpoint_ceiling)
        if outside.any():
            row, col = (int(i[0]) for i in np.nonzero(outside))
            return (f"command for tick {cmd.tick}: {SETPOINT_NAMES[col]} {rows[row, col]:.3g} is outside the attitude "
                    f"loop's [{self.setpoint_lower[col]:.3g}, {self.setpoint_upper[col]:.3g}]")
        return ""

    def accept_trajectory(self, drone_id: int, tick: int, trajectory_m: np.ndarray) -> None:
        """A trajectory that came apart from its command (a lossy link delayed it)."""
        slot = self.slots.get(drone_id)
        if slot is not None and slot.agent_alive and tick > slot.trajectory_tick:
            slot.trajectory_m, slot.trajectory_tick = trajectory_m, tick

    def ready_count(self) -> int:
        """Agents that said "ready" (spawned or not)."""
        return sum(s.ready for s in self.pending) + sum(s.ready for s in self.slots.values())

    # ---- the tick ---------------------------------------------------------------------------------

    def admit(self, tick: int, now: float) -> Admission:
        """The start of tick `tick`: spawn the joined drones, fly the ready ones, remove the left ones."""
        out = Admission()
        pending, self.pending = self.pending, []
        for slot in pending:
            slot.joined_tick = tick
            slot.command_wall_s = now
            self.slots[slot.drone_id] = slot
            self.counts.joins += 1
            out.spawned.append(slot)
            out.reports.append(Report(EventKind.JOIN, slot.drone_id,
                                      f"drone {slot.drone_id} spawned at {np.round(slot.start_m, 3).tolist()}"))
        for slot in self.slots.values():
            if slot.state is SlotState.WAITING and slot.ready:
                slot.state, slot.hold_reason, slot.flown_since_tick = SlotState.FLOWN, None, tick
                slot.command_wall_s = now
                slot.command_tick = tick - 1
        for drone_id in [i for i, s in self.slots.items() if s.state is SlotState.LEAVING]:
            del self.slots[drone_id]
            self.counts.leaves += 1
            out.removed.append(drone_id)
            out.reports.append(Report(EventKind.LEAVE, drone_id, f"drone {drone_id} left; its body was removed"))
        return out

    def relay(self, ids: np.ndarray, trajectories_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The states message's per-drone fields, rows in `ids` order: (mode, command_lag_ticks,
        trajectory_tick); the flown drones' predictions are written into trajectories_m (n, T, 3),
        which the caller zeroed (a shorter prediction holds its end)."""
        slots = [self.slots[int(i)] for i in ids]
        modes = np.array([s.state.wire_mode for s in slots], dtype=np.int32)
        lags = np.array([s.command_lag_ticks for s in slots], dtype=np.int32)
        ticks = np.full(len(slots), -1, dtype=np.int32)
        length = trajectories_m.shape[1]
        for row, slot in enumerate(slots):
            if slot.trajectory_m is not None and slot.state is SlotState.FLOWN:
                take = min(len(slot.trajectory_m), length)
                trajectories_m[row, :take] = slot.trajectory_m[:take]
                trajectories_m[row, take:] = slot.trajectory_m[take - 1]
                ticks[row] = slot.trajectory_tick
        return modes, lags, ticks

    def silent_at(self, slot: Slot, asked_at: float) -> float:
        """Monotonic time at which a slot that has not answered the tick asked at asked_at is silent."""
        return max(slot.command_wall_s + self._hang_timeout(slot), asked_at + self.hang_grace_s)

    def _hang_timeout(self, slot: Slot) -> float:
        if slot.answers < self.warm_up_answers:
            return max(self.hang_timeout_s, FIRST_ANSWER_TIMEOUT_S)
        return max(self.hang_timeout_s, SLOW_ANSWER_FACTOR * float(self._slowest_answer_s.max()))

    def _waiting_on(self, tick: int) -> list[Slot]:
        return [s for s in self.slots.values() if s.state is SlotState.FLOWN and s.agent_alive and s.command_tick < tick]

    def asked(self, tick: int, asked_at: float) -> None:
        """Lockstep: the states of tick `tick` went out at asked_at; answers to it are timed from then."""
        self._asked = (tick, asked_at)
        self._unanswered = {s.drone_id for s in self._waiting_on(tick)}
        self._slowest_answer_s[tick % SLOW_ANSWER_WINDOW_TICKS] = 0.0

    def all_answered(self) -> bool:
        """Lockstep: every drone awaited when the tick was asked has answered it (or no tick was asked).
        The collector looks again only then, not at every one of n answers: n scans of n slots a tick
        were the world's one n^2 term."""
        return not self._unanswered

    def hold_silent(self, tick: int, now: float, asked_at: float, state_of: StateOf) -> Awaited:
        """Lockstep, while waiting for tick `tick`'s commands (asked at asked_at): hold every flown
        drone whose agent has not answered and has gone silent; the others are still awaited."""
        out = Awaited()
        awaited = []
        waiting = self._waiting_on(tick)
        flown = sum(s.state is SlotState.FLOWN and s.agent_alive for s in self.slots.values())
        if flown - len(waiting) < SILENT_ANSWERED_FRACTION * flown:
            # most agents are late together: the machine is slow (start-up, overload), not they hung;
            # they are awaited up to the command deadline
            out.drone_ids = [s.drone_id for s in waiting]
            return out
        for slot in waiting:
            if now < self.silent_at(slot, asked_at):
                awaited.append(slot)
                continue
            self.counts.deadline_misses += 1
            slot.misses_in_row += 1
            out.reports.append(self._hold(slot, HoldReason.AGENT_SILENT, state_of,
                                          f"no command from drone {slot.drone_id}'s agent for "
                                          f"{now - slot.command_wall_s:.3f} s"))
        out.drone_ids = [s.drone_id for s in awaited]
        out.silent_at = min((self.silent_at(s, asked_at) for s in awaited), default=None)
        return out

    def miss_deadline(self, tick: int, now: float, state_of: StateOf) -> list[Report]:
        """Lockstep: the wait for tick `tick` timed out; the agents still awaited missed it."""
        return self._count_misses(self._waiting_on(tick), now, state_of)

    def judge_realtime(self, tick: int, now: float, state_of: StateOf) -> list[Report]:
        """Realtime, once a tick at its deadline: count the flown drones no command aims at (late, lost
        or not sent); hold the drones whose agents cannot keep up, give them back once they do again."""
        late = [s for s in self.slots.values()
                if s.state is SlotState.FLOWN and s.agent_alive and not s.plans.row_for(tick)[1]]
        reports = self._count_misses(late, now, state_of)
        window_start = tick - LATE_WINDOW_TICKS
        for slot in self.slots.values():
            if not slot.agent_alive or slot.state not in (SlotState.FLOWN, SlotState.HELD):
                continue
            in_time = int(np.count_nonzero(slot.in_time_ticks > window_start))
            fraction = in_time / LATE_WINDOW_TICKS
            if slot.state is SlotState.FLOWN and tick - slot.flown_since_tick >= LATE_WINDOW_TICKS \
                    and fraction < LATE_HOLD_FRACTION:
                reports.append(self._hold(slot, HoldReason.AGENT_LATE, state_of,
                                          f"drone {slot.drone_id}'s agent answered only {100 * fraction:.0f} % "
                                          f"of the last {LATE_WINDOW_TICKS} ticks in time: held"))
            elif slot.state is SlotState.HELD and slot.hold_reason is HoldReason.AGENT_LATE \
                    and fraction >= LATE_RESUME_FRACTION:
                reports.append(self._resume(slot, tick, f"drone {slot.drone_id}'s agent is in time again"))
        return reports

    def guard_ground(self, tick: int, ids: np.ndarray, state12: np.ndarray, floor_m: float, flight_floor_m: float,
                     now: float) -> list[Report]:
        """Before `decide`: hold every flown drone heading into the ground (see GUARD_HEIGHT_M), and
        give back each one held so that has hovered at or above the flight floor for GUARD_HOLD_S."""
        reports = []
        height = state12[:, 2] - floor_m
        descent = np.minimum(state12[:, 5], 0.0)
        stopping_m = -descent * GUARD_LOOKAHEAD_S + descent * descent / (2.0 * GUARD_BRAKE_MPS2)
        falling = height - stopping_m < GUARD_HEIGHT_M
        settled = (state12[:, 2] >= flight_floor_m - 0.05) & (np.abs(state12[:, 3:6]).max(axis=1) < GUARD_SETTLED_MPS)
        # per tick and drone: only the rows falling, and those of drones the guard holds (rarely any)
        guarded = [s.drone_id for s in self.slots.values() if s.hold_reason is HoldReason.GROUND_GUARD]
        rows = set(np.flatnonzero(falling).tolist())
        if guarded:
            rows.update(np.flatnonzero(np.isin(ids, guarded)).tolist())
        for row in sorted(rows):
            slot = self.slots[int(ids[row])]
            if slot.state is SlotState.FLOWN and falling[row]:
                position = state12[row, :3].copy()
                position[2] = max(position[2], flight_floor_m)
                slot.state, slot.hold_reason = SlotState.HELD, HoldReason.GROUND_GUARD
                slot.hold_position_m, slot.hold_yaw_rad = position, float(state12[row, _YAW])
                slot.guard_since_s = now
                reports.append(Report(EventKind.GROUND_GUARD, slot.drone_id,
                                      f"drone {slot.drone_id} at {height[row]:.2f} m, descending at "
                                      f"{-descent[row]:.2f} m/s: held off the ground", fault=True))
            elif slot.state is SlotState.HELD and slot.hold_reason is HoldReason.GROUND_GUARD and slot.agent_alive \
                    and settled[row] and now - slot.guard_since_s >= GUARD_HOLD_S:
                reports.append(self._resume(slot, tick, f"drone {slot.drone_id} is off the ground again"))
        return reports

    def decide(self, tick: int, ids: np.ndarray, state12: np.ndarray) -> list[Flight]:
        """What each drone flies at tick `tick` (rows of state12 and of the answer in `ids` order); from
        now on the commands that arrive are for the next tick."""
        self.open_tick = tick + 1
        self.watchdog_reports = []
        flights: list[Flight] = []
        predicted = None  # the others' predictions, when a hold or a bridge needs them (rarely)
        if any(s.place_hold for s in self.slots.values()):
            predicted = self._place_holds(tick, ids, state12)
        for row, drone_id in enumerate(ids):
            slot = self.slots[int(drone_id)]
            flown = slot.state is SlotState.FLOWN
            values, fresh = slot.plans.row_for(tick) if flown else (None, False)
            if values is not None:
                slot.misses_in_row = 0 if fresh else slot.misses_in_row
                slot.gap_hold_m = None
                slot.gap_braked = False
                flights.append(FlyRow(slot.drone_id, slot.interface, values))
                continue
            velocity = None
            if flown:  # a gap in its commands: follow its plan closed loop, else stop
                if slot.gap_hold_m is None:
                    # (one whose commands start later, e.g. at its first tick in pipelined, just hovers)
                    if slot.interface is ControlInterface.ATTITUDE and 0 <= slot.first_command_tick < tick:
                        self.counts.watchdog += 1
                        self.watchdog_reports.append(Report(
                            EventKind.WATCHDOG, slot.drone_id, f"no setpoint for drone {slot.drone_id} for "
                            f"{self.watchdog_ticks * self.control_dt_s:.2f} s: levelled and held", fault=True))
                    slot.gap_hold_m, slot.gap_yaw_rad = state12[row, :3].copy(), float(state12[row, _YAW])
                hold, yaw = slot.gap_hold_m, slot.gap_yaw_rad
                planned = None if slot.gap_braked else self._planned_point(slot, tick)
                if planned is not None and self.hold_keep_m > 0.0:
                    if predicted is None:
                        predicted = self._predictions(tick, ids, state12)
                    if not self._bridge_clear(slot, row, tick, predicted):
                        # its plan, bridged, would close on another drone: it stops clear of them instead
                        slot.gap_braked, planned = True, None
                        slot.gap_hold_m, slot.hold_choice = hold_point(
                            state12[row, :3], state12[row, 3:6], np.delete(predicted, row, axis=1), self.hold_keep_m,
                            *self.hold_volume_m)
                        hold = slot.gap_hold_m
                        predicted[:, row] = hold
                if planned is not None:
                    hold, velocity = planned
                    slot.gap_hold_m = hold  # where it stops if the plan runs out
            else:
                hold = slot.hold_position_m if slot.hold_position_m is not None else slot.start_m
                yaw = slot.hold_yaw_rad
            flights.append(HoverAt(slot.drone_id, hold, yaw, velocity, slot.interface))
        return flights

    # ---- helpers ----------------------------------------------------------------------------------

    def _predictions(self, tick: int, ids: np.ndarray, state12: np.ndarray) -> np.ndarray:
        """(steps + 1, n, 3) where each drone (rows of state12) is going to be over the hold lookahead: a
        held one at its hold point, a flown one along its relayed trajectory, else at its velocity now."""
        steps = self._lookahead_ticks
        predicted = predicted_positions(state12[:, :3], state12[:, 3:6], steps, self.control_dt_s)
        for row, drone_id in enumerate(ids):
            slot = self.slots[int(drone_id)]
            if slot.state is not SlotState.FLOWN and slot.hold_position_m is not None and not slot.place_hold:
                predicted[:, row] = slot.hold_position_m
            elif slot.state is SlotState.FLOWN and slot.trajectory_m is not None and slot.trajectory_tick >= 0:
                k = np.clip(tick - slot.trajectory_tick + np.arange(steps + 1), 0, len(slot.trajectory_m) - 1)
                predicted[:, row] = slot.trajectory_m[k]
        return predicted

    def _bridge_clear(self, slot: Slot, row: int, tick: int, predicted: np.ndarray) -> bool:
        """Whether bridging the gap along the slot's trajectory (its own row of `predicted`) keeps half
        the hold distance (a safety radius) from every other drone's prediction."""
        gap = predicted - predicted[:, row:row + 1]
        distance = np.sqrt(np.add.reduce(gap * gap, axis=2))
        distance[:, row] = np.inf
        return bool(distance.min(initial=np.inf) >= 0.5 * self.hold_keep_m)

    def _place_holds(self, tick: int, ids: np.ndarray, state12: np.ndarray) -> np.ndarray:
        """The hold points of the drones just held, clear of where the others are going to be (their
        predictions, `_predictions`), in turn, so that drones held at once keep apart; returns the
        predictions with the new hold points in."""
        predicted = self._predictions(tick, ids, state12)
        slots = [self.slots[int(i)] for i in ids]
        lower, upper = self.hold_volume_m
        for row, slot in enumerate(slots):
            if not slot.place_hold:
                continue
            slot.place_hold = False
            if slot.state is SlotState.FLOWN:
                continue  # given back meanwhile
            others = np.delete(predicted, row, axis=1)
            point, slot.hold_choice = hold_point(state12[row, :3], state12[row, 3:6], others, self.hold_keep_m,
                                                 lower, upper)
            slot.hold_position_m = point
            predicted[:, row] = point
        return predicted

    def _planned_point(self, slot: Slot, tick: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Where the agent's latest predicted trajectory puts its drone at `tick`, and how fast it moves
        there; None when there is none covering the tick (or it is older than BRIDGE_TICKS)."""
        trajectory = slot.trajectory_m
        if trajectory is None or slot.trajectory_tick < 0:
            return None
        k = tick - slot.trajectory_tick
        if not 0 <= k <= min(BRIDGE_TICKS, len(trajectory) - 2):
            return None
        return trajectory[k], (trajectory[k + 1] - trajectory[k]) / self.control_dt_s

    def _count_misses(self, late: list[Slot], now: float, state_of: StateOf) -> list[Report]:
        reports = []
        for slot in late:
            self.counts.deadline_misses += 1
            slot.misses_in_row += 1
            if now - slot.command_wall_s > self._hang_timeout(slot) and slot.state is SlotState.FLOWN:
                reports.append(self._hold(slot, HoldReason.AGENT_SILENT, state_of,
                                          f"no command from drone {slot.drone_id}'s agent for "
                                          f"{now - slot.command_wall_s:.2f} s"))
        return reports

    def _hold(self, slot: Slot, reason: HoldReason, state_of: StateOf, text: str = "") -> Report:
        """Hold the drone where it is now (its start if it has no body)."""
        slot.state = SlotState.HELD
        slot.hold_reason = reason
        state = state_of(slot.drone_id)
        if state is None:
            slot.hold_position_m = slot.start_m.copy()
        else:
            slot.hold_position_m = state[:3].copy()
            slot.hold_yaw_rad = float(state[_YAW])
            slot.place_hold = self.hold_keep_m > 0.0
        return Report(EventKind(reason), slot.drone_id, text, fault=True)

    def _resume(self, slot: Slot, tick: int, text: str) -> Report:
        slot.state, slot.hold_reason, slot.flown_since_tick = SlotState.FLOWN, None, tick
        return Report(EventKind.RESUME, slot.drone_id, text, fault=True)
