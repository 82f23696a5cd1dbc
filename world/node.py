"""The world process: steps PyBullet, publishes drone states every control tick, applies motor commands.

Run as `python -m world --run-dir DIR --run-id RUN --listen ENDPOINT`. It hosts the run's Zenoh
router (every other process connects to its endpoint), answers join requests, watches the agents'
liveliness, and holds any drone whose agent died or went silent with an on-board hover-hold.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.core.command_buffer import MAX_DELAY_TICKS, CommandBuffer
from swarm.core.hold import HoverHold
from swarm.core.scenario import Scenario, load_scenario, to_toml
from swarm.protocol import keys, wire
from swarm.protocol.bus import Bus, BusConfig
from swarm.shell.runtime import OncePerKind, RunDir, setup_logging, stop_on_signals, write_json_atomic
from world.link_faults import DelayLine, LinkFaults
from world.physics import PhysicsWorld

log = logging.getLogger("world")

# An agent whose last command is older than this goes to hover-hold (and is no longer waited for):
# a stopped agent is held within HANG_TIMEOUT_S of its stop, and so within half a second.
HANG_TIMEOUT_S = 0.4
# A gap in a drone's commands (late, lost) is bridged by the hover-hold controller following the
# agent's own predicted trajectory, closed loop on the true state, for at most this many ticks past
# the tick the trajectory was made at; after that it stops where the plan got to.
BRIDGE_TICKS = 12
LOSS_CONFIRM_S = 0.1  # a lost agent is reported this long after it is held (unless the run is stopping)
# ... but every agent gets at least this long to answer a tick, however old its last command (after a
# tick that waited for a slow neighbour, the fast ones' last commands are old already)
ANSWER_GRACE_S = 0.25

# Realtime: an agent whose commands came in time to be flown (for their tick or the one after) for
# fewer than LATE_HOLD_FRACTION of the last LATE_WINDOW_TICKS ticks cannot fly its drone (an
# overloaded machine: it answers late and rarely, the gaps between are bridged); the world holds the
# drone until its commands come in time for LATE_RESUME_FRACTION of the ticks again.
LATE_WINDOW_TICKS = 48
LATE_HOLD_FRACTION = 0.5
LATE_RESUME_FRACTION = 0.8

FLOWN, HOVER_HOLD, WAITING = int(wire.DroneMode.FLOWN), int(wire.DroneMode.HOVER_HOLD), int(wire.DroneMode.WAITING)


@dataclass
class Slot:
    """One drone body and what the world knows of the agent that flies it."""

    drone_id: int
    start_m: np.ndarray
    goal_m: np.ndarray
    mode: int = WAITING  # until its agent says "ready": held in place, not waited for
    # the motor speeds of the last few commands: rpm for their first tick and the planned ones after
    rpm_plans: CommandBuffer = field(default_factory=CommandBuffer)
    command_tick: int = -1  # the state tick the latest command answers
    command_lag_ticks: int = -1  # how late it came (world tick it arrived for - command_tick)
    command_wall_s: float = 0.0
    agent_alive: bool = True
    hold_position_m: np.ndarray | None = None
    hold_yaw_rad: float = 0.0
    joined_tick: int = 0
    pid: int = 0
    misses_in_row: int = 0
    ready: bool = False
    trajectory_m: np.ndarray | None = None  # the agent's last predicted positions, relayed to all
    gap_hold_m: np.ndarray | None = None  # flown, but no command covers the tick: held here meanwhile
    gap_yaw_rad: float = 0.0
    hold_kind: str = ""  # why it is in hover-hold (agent_lost, agent_silent, agent_late)
    # realtime: the first tick of each recent command that came in time to be flown, by tick % LATE_WINDOW
    in_time_ticks: np.ndarray = field(default_factory=lambda: np.full(LATE_WINDOW_TICKS, -1, dtype=np.int64))
    flown_since_tick: int = 0
    trajectory_tick: int = -1


@dataclass
class WorldStats:
    ticks: int = 0
    deadline_misses: int = 0
    too_late: int = 0  # commands not flown: more than MAX_DELAY_TICKS late
    collisions: int = 0
    contacts: list = field(default_factory=list)
    faults: list = field(default_factory=list)
    joins: int = 0
    leaves: int = 0


class WorldNode:
    def __init__(self, scenario: Scenario, run_id: str, bus: Bus, wait_for: int = 0,
                 command_deadline_s: float = 2.0, hang_timeout_s: float = HANG_TIMEOUT_S):
        self.scenario = scenario
        self.run_id = run_id
        self.bus = bus
        w = scenario.world
        self.control_dt_s = w.control_dt_s
        self.substeps = w.physics_steps_per_control
        self.clock = w.clock
        self.duration_s = w.duration_s
        self.wait_for = wait_for
        self.command_deadline_s = command_deadline_s
        self.hang_timeout_s = hang_timeout_s
        self.hang_grace_s = min(ANSWER_GRACE_S, hang_timeout_s)
        self.physics = PhysicsWorld(physics_hz=w.physics_hz, bounds=w.bounds, aero=w.aero)
        self.obstacle_bodies = {}
        for ob in w.obstacles:
            self.obstacle_bodies[self.physics.add_obstacle(ob.kind, ob.center, ob.size)] = ob
        self.hover_hold = HoverHold(self.control_dt_s)
        self.masses = {d.id: d.mass_kg for d in scenario.drones}
        self.slots: dict[int, Slot] = {}
        self.pending: list[Slot] = []
        self.lock = threading.Lock()
        self.commands_changed = threading.Condition(self.lock)
        self.stop = threading.Event()
        self.stop_reason = ""
        self.tick = 0
        self._open_tick = 0  # the tick whose step has not taken its commands yet
        self.stats = WorldStats()
        self.rejected = OncePerKind(log, "message")
        self.link_faults = LinkFaults.from_scenario(scenario)
        self._delay_line = DelayLine("link-faults") if self.link_faults.faults else None
        self._touching: set[tuple] = set()
        # every agent's prediction rides along with the states: one message per agent per tick
        # instead of a fan-out of n^2 trajectory messages, and lockstep gets exactly tick t-1's
        self._trajectory_len = scenario.mpc.horizon + 1
        self._trajectories = np.zeros((0, self._trajectory_len, 3))
        self._scenario_toml = to_toml(scenario)
        # lockstep needs every state and command: block rather than drop when zenoh's queue is full
        self._states_pub = bus.publisher(keys.states(run_id), express=True, priority="real_time", block_when_congested=True)
        self._events_pub = bus.publisher(keys.events(run_id), block_when_congested=True)
        bus.queryable(keys.join(run_id), self._on_join)
        bus.subscribe(keys.all_commands(run_id), self._on_command)
        bus.subscribe(keys.control(run_id), self._on_control)
        bus.subscribe(keys.events(run_id), self._on_event)
        self._agents_alive = bus.watch_alive(keys.alive_role(run_id, "agent"), self._on_agent_alive)
        self._token = bus.token(keys.alive(run_id, "world"))

    # ---- bus callbacks (zenoh threads) ------------------------------------------------------------

    def _on_join(self, _key: str, payload: bytes) -> bytes:
        try:
            req = wire.JoinRequest.unpack(payload)
        except wire.WireError as err:
            self.rejected(err.kind, str(err))
            return self._join_reply(False, f"bad join request: {err}")
        with self.lock:
            slot = self.slots.get(req.drone_id)
            queued = any(p.drone_id == req.drone_id for p in self.pending)
            if queued or (slot is not None and slot.agent_alive and slot.mode in (FLOWN, WAITING)):
                return self._join_reply(False, f"drone id {req.drone_id} is already flown by a live agent")
            if not self.scenario.world.contains(tuple(req.start_m)):
                return self._join_reply(False, f"start {list(req.start_m)} is outside the world bounds")
            if slot is not None:  # a restarted agent takes its drone back from the hover-hold
                slot.agent_alive, slot.pid, slot.ready = True, req.pid, False
                slot.mode = WAITING
                slot.goal_m = req.goal_m.copy()
                slot.command_wall_s = time.monotonic()
                slot.misses_in_row = 0
                # nothing of the previous agent is applied or relayed for the new one
                slot.trajectory_m, slot.trajectory_tick = None, -1
                slot.rpm_plans.clear()
                slot.in_time_ticks.fill(-1)
                slot.command_lag_ticks = -1
                self._event("rejoin", req.drone_id, f"agent pid {req.pid} on {req.host} took drone {req.drone_id} back")
            else:
                self.pending.append(Slot(req.drone_id, req.start_m.copy(), req.goal_m.copy(), pid=req.pid))
            self.commands_changed.notify_all()
        return self._join_reply(True, "")

    def _join_reply(self, ok: bool, reason: str) -> bytes:
        w = self.scenario.world
        reply = wire.JoinReply(ok=ok, reason=reason, run_id=self.run_id, physics_hz=float(w.physics_hz),
                               control_hz=float(w.control_hz), clock=self.clock, tick=self.tick,
                               scenario_toml=self._scenario_toml)
        return reply.pack()

    def _on_command(self, key: str, payload: bytes) -> None:
        try:
            cmd = wire.MotorCommand.unpack(payload)
            if keys.parse_agent_key(key) != cmd.drone_id:
                raise wire.WireError("forged", f"command for drone {cmd.drone_id} on the key of another drone")
        except wire.WireError as err:
            self.rejected(err.kind, str(err))
            return
        except ValueError as err:
            self.rejected("key", str(err))
            return
        if self._delay_line is None or not self.link_faults.any_for(cmd.drone_id):
            self._accept_command(cmd, take_rpm=True, take_trajectory=True)
            return
        with self.lock:  # the counts are the world's
            rpm_ms, trajectory_ms = self.link_faults.answer_delays_ms(cmd.drone_id, cmd.tick)
        self._after_ms(rpm_ms or 0.0, self._accept_command, cmd, rpm_ms is not None, False)
        if trajectory_ms is not None and len(cmd.trajectory_m):
            self._after_ms(trajectory_ms, self._accept_trajectory, cmd)

    def _after_ms(self, delay_ms: float, callback, *args) -> None:
        if delay_ms > 0:
            self._delay_line.after(delay_ms / 1000.0, callback, *args)
        else:
            callback(*args)

    def _accept_trajectory(self, cmd: wire.MotorCommand) -> None:
        """A trajectory that came late over a lossy link (its command went ahead)."""
        with self.lock:
            slot = self.slots.get(cmd.drone_id)
            if slot is not None and slot.agent_alive and cmd.tick > slot.trajectory_tick:
                slot.trajectory_m, slot.trajectory_tick = cmd.trajectory_m, cmd.tick

    def _accept_command(self, cmd: wire.MotorCommand, take_rpm: bool, take_trajectory: bool) -> None:
        """The agent answered tick cmd.tick; its rpm and trajectory take effect unless they were lost."""
        with self.lock:
            slot = self.slots.get(cmd.drone_id)
            if slot is None or not slot.agent_alive:
                return
            if cmd.tick < slot.command_tick:
                return  # older than what we have: out of order
            if take_rpm:
                slot.command_lag_ticks = max(self._open_tick - cmd.tick, 0)
                # one that came later than an agent can plan ahead for is not flown: an overloaded
                # machine or a slow link is better served by the hover-hold than by stale plans
                if slot.command_lag_ticks <= MAX_DELAY_TICKS:
                    rows = np.vstack((cmd.rpm, cmd.rpm_ahead)) if len(cmd.rpm_ahead) else cmd.rpm[None, :]
                    slot.rpm_plans.add(cmd.first_tick, rows)
                else:
                    self.stats.too_late += 1
            if take_trajectory and len(cmd.trajectory_m):
                slot.trajectory_m, slot.trajectory_tick = cmd.trajectory_m, cmd.tick
            slot.command_tick = cmd.tick
            slot.command_wall_s = time.monotonic()
            # flown at all: in time for its tick, or the one after (a command covers that one too)
            if take_rpm and self._open_tick <= cmd.first_tick + 1 and slot.command_lag_ticks <= MAX_DELAY_TICKS:
                slot.in_time_ticks[cmd.first_tick % LATE_WINDOW_TICKS] = cmd.first_tick
            # a hung agent that speaks again takes its drone back (a late one must be in time again)
            if slot.mode == HOVER_HOLD and slot.hold_kind != "agent_late":
                slot.mode, slot.hold_kind, slot.flown_since_tick = FLOWN, "", self.tick
                self._record_fault(slot.drone_id, "resume")
                self._event("resume", slot.drone_id, f"agent of drone {slot.drone_id} answers again")
            self.commands_changed.notify_all()

    def _on_control(self, _key: str, payload: bytes) -> None:
        msg = self.rejected.unpack(wire.Control, payload)
        if msg is None:
            return
        if msg.command != "shutdown":
            self.rejected("range", f"unknown control command {msg.command!r}")
            return
        self.stop_reason = msg.reason or "shutdown requested"
        self.stop.set()
        with self.lock:
            self.commands_changed.notify_all()

    def _on_event(self, _key: str, payload: bytes) -> None:
        ev = self.rejected.unpack(wire.Event, payload)
        if ev is None:
            return
        if ev.kind == "ready" and ev.drone_id >= 0:
            with self.lock:
                slot = self.slots.get(ev.drone_id) or next((p for p in self.pending if p.drone_id == ev.drone_id), None)
                if slot is not None and slot.mode == WAITING:
                    slot.ready = True
                    self.commands_changed.notify_all()
            return
        if ev.kind == "leave" and ev.drone_id >= 0:
            with self.lock:
                slot = self.slots.get(ev.drone_id)
                if slot is not None:
                    slot.agent_alive = False
                    slot.mode = -1  # removed at the next tick
                    self.commands_changed.notify_all()

    def _on_agent_alive(self, key: str, alive: bool) -> None:
        try:
            _, drone_id = keys.parse_alive(key)
        except ValueError:
            return
        if drone_id is None or alive or self.stop.is_set():
            with self.lock:  # agents leave when the run stops: no fault (wait_agents_gone is told)
                self.commands_changed.notify_all()
            return
        with self.lock:
            slot = self.slots.get(drone_id)
            if slot is None or not slot.agent_alive:
                return
            slot.agent_alive = False
            if slot.mode != -1:
                # held at once; reported a moment later unless a shutdown came meanwhile (the agents
                # hear it too and may be gone before the world's own copy of it is handled)
                self._hold(slot, "agent_lost", "", report=False)
                timer = threading.Timer(LOSS_CONFIRM_S, self._report_loss, args=(drone_id, time.time()))
                timer.daemon = True
                timer.start()
            self.commands_changed.notify_all()

    def _report_loss(self, drone_id: int, noticed_wall_unix_s: float) -> None:
        if self.stop.is_set():
            return
        with self.lock:
            self._record_fault(drone_id, "agent_lost", noticed_wall_unix_s)
            self._event("agent_lost", drone_id, f"agent of drone {drone_id} is gone (liveliness lost)")

    # ---- helpers (called with the lock held where they touch slots) --------------------------------

    def _hold(self, slot: Slot, kind: str, text: str, report: bool = True) -> None:
        slot.mode = HOVER_HOLD
        slot.hold_kind = kind
        try:
            state = self.physics.state_vector(slot.drone_id)
            slot.hold_position_m = state[:3].copy()
            slot.hold_yaw_rad = float(state[8])
        except KeyError:
            slot.hold_position_m = slot.start_m.copy()
        if report:
            self._record_fault(slot.drone_id, kind)
            self._event(kind, slot.drone_id, text)

    def _record_fault(self, drone_id: int, kind: str, noticed_wall_unix_s: float | None = None) -> None:
        """A fault (or the recovery from one) as the world saw it, with the wall time it noticed it."""
        self.stats.faults.append({"t": round(self.tick * self.control_dt_s, 4), "id": drone_id, "kind": kind,
                                  "source": "world",
                                  "detected_wall_unix_s": noticed_wall_unix_s or time.time()})

    def _event(self, kind: str, drone_id: int, text: str) -> None:
        log.info("event %s drone %s: %s", kind, drone_id, text)
        ev = wire.Event(sim_time_s=self.tick * self.control_dt_s, tick=self.tick, kind=kind, drone_id=drone_id, text=text)
        self._events_pub.put(ev.pack())

    # ---- the loop ---------------------------------------------------------------------------------

    def _admit_pending(self) -> None:
        with self.lock:
            pending, self.pending = self.pending, []
            for slot in pending:
                self.physics.add_drone(slot.drone_id, slot.start_m, mass_kg=self.masses.get(slot.drone_id))
                slot.joined_tick = self.tick
                slot.command_wall_s = time.monotonic()
                self.slots[slot.drone_id] = slot
                self.stats.joins += 1
                self._event("join", slot.drone_id, f"drone {slot.drone_id} spawned at {np.round(slot.start_m, 3).tolist()}")
            for slot in self.slots.values():
                if slot.mode == WAITING and slot.ready:
                    slot.mode, slot.hold_kind, slot.flown_since_tick = FLOWN, "", self.tick
                    slot.command_wall_s = time.monotonic()
                    slot.command_tick = self.tick - 1
            for drone_id in [i for i, s in self.slots.items() if s.mode == -1]:
                self.physics.remove_drone(drone_id)
                del self.slots[drone_id]
                self.stats.leaves += 1
                self._event("leave", drone_id, f"drone {drone_id} left; its body was removed")

    def _publish_states(self) -> np.ndarray:
        st = self.physics.states()
        trajectories = self._trajectories
        trajectories.fill(0.0)
        ticks = np.full(len(st.ids), -1, dtype=np.int32)
        with self.lock:
            modes = np.array([self.slots[i].mode for i in st.ids], dtype=np.int32)
            lags = np.array([self.slots[i].command_lag_ticks for i in st.ids], dtype=np.int32)
            if trajectories.shape[0] != len(st.ids):
                self._trajectories = trajectories = np.zeros((len(st.ids), self._trajectory_len, 3))
            for row, drone_id in enumerate(st.ids):
                slot = self.slots[int(drone_id)]
                if slot.trajectory_m is not None and slot.mode == FLOWN:
                    take = min(len(slot.trajectory_m), self._trajectory_len)
                    trajectories[row, :take] = slot.trajectory_m[:take]
                    trajectories[row, take:] = slot.trajectory_m[take - 1]  # a shorter horizon: hold the end
                    ticks[row] = slot.trajectory_tick
        # straight from PyBullet's arrays, unvalidated on the way out (receivers validate)
        self._states_pub.put(wire.DroneStates.pack_fields(
            tick=self.tick, sim_time_s=self.tick * self.control_dt_s, ids=st.ids, position_m=st.position,
            quaternion_xyzw=st.quaternion, euler_rad=st.euler, velocity_mps=st.velocity,
            body_rates_radps=st.body_rates, mode=modes, trajectories_m=trajectories, trajectory_tick=ticks,
            command_lag_ticks=lags, rpm_flown=self.physics.all_rpm()))
        return st.state12

    def _waiting_on(self) -> list[Slot]:
        return [s for s in self.slots.values() if s.mode == FLOWN and s.agent_alive and s.command_tick < self.tick]

    def _collect_commands(self, tick_start_wall: float) -> None:
        """Lockstep: wait for this tick's command of every live agent.

        A missing agent whose last command is older than hang_timeout_s (and that has had at least
        hang_grace_s of this tick to answer) goes to hover-hold at once and is no longer waited for;
        the others are waited for up to command_deadline_s."""
        deadline = tick_start_wall + self.command_deadline_s
        with self.lock:
            while not self.stop.is_set():
                now = time.monotonic()
                missing = self._hold_silent(self._waiting_on(), now, tick_start_wall)
                if not missing:
                    return
                remaining = deadline - now
                if remaining <= 0:
                    break
                first_silent_s = min(self._silent_at(s, tick_start_wall) for s in missing) - now
                self.commands_changed.wait(timeout=max(0.001, min(remaining, first_silent_s, 0.05)))
            if not self.stop.is_set():  # a shutdown is no miss of anybody's
                self._count_misses(self._waiting_on())

    def _silent_at(self, slot: Slot, asked_wall: float) -> float:
        """Monotonic time at which a slot that has not answered the tick asked at asked_wall is silent."""
        return max(slot.command_wall_s + self.hang_timeout_s, asked_wall + self.hang_grace_s)

    def _hold_silent(self, missing: list[Slot], now: float, asked_wall: float) -> list[Slot]:
        """Put every missing slot that has gone silent in hover-hold; returns the ones still awaited."""
        awaited = []
        for slot in missing:
            if now < self._silent_at(slot, asked_wall):
                awaited.append(slot)
                continue
            self.stats.deadline_misses += 1
            slot.misses_in_row += 1
            self._hold(slot, "agent_silent", f"no command from drone {slot.drone_id}'s agent for "
                                             f"{now - slot.command_wall_s:.3f} s")
        return awaited

    def _count_misses(self, late: list[Slot]) -> None:
        now = time.monotonic()
        for slot in late:
            self.stats.deadline_misses += 1
            slot.misses_in_row += 1
            if now - slot.command_wall_s > self.hang_timeout_s and slot.mode == FLOWN:
                self._hold(slot, "agent_silent", f"no command from drone {slot.drone_id}'s agent for "
                                                 f"{now - slot.command_wall_s:.2f} s")

    def _judge_lateness(self) -> None:
        """Realtime, once a tick: hold the drones whose agents cannot keep up; give them back once
        they do again."""
        window_start = self.tick - LATE_WINDOW_TICKS
        for slot in self.slots.values():
            if not slot.agent_alive or slot.mode not in (FLOWN, HOVER_HOLD):
                continue
            in_time = int(np.count_nonzero(slot.in_time_ticks > window_start))
            fraction = in_time / LATE_WINDOW_TICKS
            if slot.mode == FLOWN and self.tick - slot.flown_since_tick >= LATE_WINDOW_TICKS \
                    and fraction < LATE_HOLD_FRACTION:
                self._hold(slot, "agent_late", f"drone {slot.drone_id}'s agent answered only {100 * fraction:.0f} % "
                                               f"of the last {LATE_WINDOW_TICKS} ticks in time: held")
            elif slot.mode == HOVER_HOLD and slot.hold_kind == "agent_late" and fraction >= LATE_RESUME_FRACTION:
                slot.mode, slot.hold_kind, slot.flown_since_tick = FLOWN, "", self.tick
                self._record_fault(slot.drone_id, "resume")
                self._event("resume", slot.drone_id, f"drone {slot.drone_id}'s agent is in time again")

    def _late(self) -> list[Slot]:
        """Realtime: flown drones with no command aimed at this tick (it was late, lost or not sent)."""
        return [s for s in self.slots.values()
                if s.mode == FLOWN and s.agent_alive and not s.rpm_plans.row_for(self.tick)[1]]

    def _planned_point(self, slot: Slot) -> tuple[np.ndarray, np.ndarray] | None:
        """Where the agent's latest predicted trajectory puts its drone at this tick, and how fast it
        moves there; None when there is none covering the tick (or it is older than BRIDGE_TICKS)."""
        trajectory = slot.trajectory_m
        if trajectory is None or slot.trajectory_tick < 0:
            return None
        k = self.tick - slot.trajectory_tick
        if not 0 <= k <= min(BRIDGE_TICKS, len(trajectory) - 2):
            return None
        return trajectory[k], (trajectory[k + 1] - trajectory[k]) / self.control_dt_s

    def _apply_commands(self, state12: np.ndarray, ids: np.ndarray) -> None:
        with self.lock:
            self._open_tick = self.tick + 1  # what arrives from now on is for the next step
            for row, drone_id in enumerate(ids):
                slot = self.slots[int(drone_id)]
                rpm, fresh = slot.rpm_plans.row_for(self.tick) if slot.mode == FLOWN else (None, False)
                if rpm is not None:
                    self.physics.set_rpm(slot.drone_id, rpm)
                    slot.misses_in_row = 0 if fresh else slot.misses_in_row
                    slot.gap_hold_m = None
                    continue
                velocity = None
                if slot.mode == FLOWN:  # a gap in its commands: follow its plan closed loop, else stop
                    if slot.gap_hold_m is None:
                        slot.gap_hold_m, slot.gap_yaw_rad = state12[row, :3].copy(), float(state12[row, 8])
                    hold, yaw = slot.gap_hold_m, slot.gap_yaw_rad
                    planned = self._planned_point(slot)
                    if planned is not None:
                        hold, velocity = planned
                        slot.gap_hold_m = hold  # where it stops if the plan runs out
                else:
                    hold = slot.hold_position_m if slot.hold_position_m is not None else slot.start_m
                    yaw = slot.hold_yaw_rad
                self.physics.set_rpm(slot.drone_id, self.hover_hold.rpm(state12[row], hold, yaw, velocity))

    def _check_contacts(self) -> None:
        touching = set()
        for kind, a, b in self.physics.contacts():
            pair = (kind, a, b)
            touching.add(pair)
            if pair not in self._touching:
                what = f"obstacle {b}" if kind == "drone-obstacle" else ("the ground" if kind == "drone-ground" else f"drone {b}")
                self.stats.collisions += 1
                self.stats.contacts.append({"t": self.tick * self.control_dt_s, "kind": kind, "a": int(a), "b": int(b)})
                self._event("collision", int(a), f"{kind}: drone {a} touches {what}")
        self._touching = touching

    def _wait_for_agents(self, timeout_s: float = 60.0) -> None:
        """Time does not start until the scenario's agents have joined (or the timeout passes)."""
        deadline = time.monotonic() + timeout_s
        while not self.stop.is_set() and time.monotonic() < deadline:
            with self.lock:
                ready = sum(s.ready for s in self.pending) + sum(s.ready for s in self.slots.values())
                if ready >= self.wait_for:
                    return
                self.commands_changed.wait(timeout=0.05)
        if not self.stop.is_set():
            log.warning("starting with %d of %d agents ready after %.0f s",
                        sum(s.ready for s in self.pending) + sum(s.ready for s in self.slots.values()),
                        self.wait_for, timeout_s)

    def run(self) -> None:
        self._event("world_started", -1, f"world up: {self.clock} clock, {self.scenario.world.physics_hz} Hz physics")
        self._wait_for_agents()
        wall_start = time.monotonic()
        while not self.stop.is_set():
            tick_wall = time.monotonic()
            self._admit_pending()
            state12 = self._publish_states()
            ids = np.array(self.physics.drone_ids, dtype=np.int64)
            if self.clock == "lockstep":
                self._collect_commands(tick_wall)
            else:
                target = wall_start + (self.tick + 1) * self.control_dt_s
                with self.lock:
                    self.commands_changed.wait_for(self.stop.is_set, timeout=max(0.0, target - time.monotonic()))
                    self._count_misses(self._late())
                    self._judge_lateness()
            if self.stop.is_set():
                break
            self._apply_commands(state12, ids)
            self.physics.step(self.substeps)
            self._check_contacts()
            self.tick += 1
            self.stats.ticks = self.tick
            if self.duration_s is not None and self.tick * self.control_dt_s >= self.duration_s - 1e-9:
                self.stop_reason = "duration reached"
                break
        self._event("world_stopped", -1, f"world stopped at tick {self.tick}: {self.stop_reason or 'stopped'}")
        if not self.stop.is_set():  # it stopped by itself: say so before its token vanishes (no "world lost")
            self.bus.put(keys.control(self.run_id), wire.Control(command="shutdown", reason=self.stop_reason).pack())

    def wait_agents_gone(self, timeout_s: float = 2.0) -> None:
        """After the loop: the world hosts the router, so it leaves last. Agents that were told to stop
        may otherwise see its liveliness token vanish (declarations overtake data) before the shutdown
        message reaches them, and take a normal end for a world crash."""
        deadline = time.monotonic() + timeout_s
        with self.lock:
            while self._agents_alive.alive_now() and time.monotonic() < deadline:
                self.commands_changed.wait(timeout=max(0.0, min(0.05, deadline - time.monotonic())))

    def close(self) -> None:
        """Drop the messages still in flight on lossy links; release PyBullet."""
        if self._delay_line is not None:
            self._delay_line.close()
        self.physics.close()

    def _loss_counts(self) -> dict:
        """A consistent copy of the lossy links' counts (commands still come in while the world stops)."""
        if not self.link_faults.faults:
            return {}
        with self.lock:
            return {key: dict(counts) for key, counts in self.link_faults.counts.items()}

    def summary(self) -> dict:
        return {"ticks": self.tick, "sim_time_s": self.tick * self.control_dt_s,
                "deadline_misses": self.stats.deadline_misses, "too_late_commands": self.stats.too_late,
                "collisions": self.stats.collisions,
                "contacts": self.stats.contacts, "faults": self.stats.faults, "joins": self.stats.joins,
                "leaves": self.stats.leaves, "rejected_messages": dict(self.rejected.counts),
                "losses": self._loss_counts(),
                "stop_reason": self.stop_reason}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="world")
    parser.add_argument("--run-dir", required=True)
    parser.add_argument("--run-id", required=True)
    parser.add_argument("--listen", default="tcp/127.0.0.1:7447")
    parser.add_argument("--wait-for", type=int, default=0, help="agents to wait for before time starts")
    parser.add_argument("--command-deadline-s", type=float, default=2.0)
    parser.add_argument("--hang-timeout-s", type=float, default=HANG_TIMEOUT_S,
                        help="an agent silent this long goes to hover-hold")
    args = parser.parse_args(argv)
    setup_logging("world")
    run_dir = RunDir(Path(args.run_dir))
    scenario = load_scenario(str(run_dir.scenario))
    run_dir.register("world")
    with Bus(BusConfig.router(args.listen), name="world") as bus:
        node = WorldNode(scenario, args.run_id, bus, wait_for=args.wait_for, command_deadline_s=args.command_deadline_s,
                         hang_timeout_s=args.hang_timeout_s)
        stop_on_signals(node.stop)
        profile_dir = os.environ.get("SWARM_PROFILE_DIR")  # developer aid: cProfile of the world loop
        try:
            if profile_dir:
                import cProfile

                profiler = cProfile.Profile()
                profiler.runcall(node.run)
                profiler.dump_stats(str(Path(profile_dir) / "world.prof"))
            else:
                node.run()
        finally:
            write_json_atomic(run_dir.world_stats, node.summary())
            node.wait_agents_gone()
            node.close()
    log.info("world exits after %d ticks (%s)", node.tick, node.stop_reason)
    return 0


if __name__ == "__main__":
    sys.exit(main())
