"""The world process: steps PyBullet, publishes drone states every control tick, applies the agents'
commands (motor speeds, or setpoints for each drone's own attitude loop).

Run as `python -m world --run-dir DIR --run-id RUN --listen ENDPOINT`. It hosts the run's Zenoh
router (every other process connects to its endpoint), answers join requests, watches the agents'
liveliness, and holds any drone whose agent died or went silent with an on-board hover-hold (through
the drone's attitude loop, as its firmware would).

This is the shell: the bus callbacks, the tick loop, the physics and the publishing. Who flies each
drone, and what it flies each tick, is world.arbiter's to decide.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm.core.attitude import attitude_model
from swarm.core.choices import Clock, ControlCommand, ControlInterface, EventKind, ExitCode, Role, StopReason
from swarm.core.hold import HoverHold
from swarm.core.records import FaultRecord
from swarm.core.scenario import MIN_CONTROL_HZ, Scenario, load_scenario, to_toml
from swarm.protocol import auth, keys, wire
from swarm.protocol.bus import Bus, BusError
from swarm.shell.process import ProcessShell, control_handler, router_config, run_profiled, service_parser, states_queue_batches
from swarm.shell.runtime import OncePerKind, write_json_atomic
from world.aero import aero_params
from world.arbiter import COMMAND_DEADLINE_S, HANG_TIMEOUT_S, Arbiter, HoverAt, Report, SlotState
from world.link_faults import DelayLine, LinkFaults
from world.pace import RealtimePace, SpeedGovernor
from world.physics import PhysicsWorld
from world.ticks import ContactEdges, Phase, describe_contact, duration_reached, tick_phases

log = logging.getLogger(Role.WORLD)

# The events after which drones.json is rewritten: a drone came, went or lost its agent.
ROSTER_KINDS = frozenset({EventKind.JOIN, EventKind.REJOIN, EventKind.LEAVE, EventKind.AGENT_LOST})

# A held drone's hold point keeps this many safety radii from the others' predicted positions where it can,
# and this far inside the flight volume (world.hold_point)
HOLD_KEEP_RADII = 2.0
HOLD_INSET_M = 0.1

# A join waits this long for the agent's liveliness token to be seen, then is refused without it.
JOIN_TOKEN_WAIT_S = 1.0


@dataclass
class WorldStats:
    """What the world reports at the end (world_stats.json): ticks, collisions, contacts and faults."""

    ticks: int = 0
    collisions: int = 0
    contacts: list = field(default_factory=list)
    faults: list[FaultRecord] = field(default_factory=list)


class WorldNode:
    """The world process's bus shell: steps the physics each tick in its clock's order (world.ticks), takes the
    agents' commands and publishes the drones' states."""

    def __init__(self, scenario: Scenario, run_id: str, bus: Bus, wait_for: int = 0,
                 command_deadline_s: float = COMMAND_DEADLINE_S, hang_timeout_s: float = HANG_TIMEOUT_S,
                 stop: threading.Event | None = None, service_key: bytes = b"", roster_path: Path | None = None,
                 join_timeout_s: float | None = None):
        """wait_for: the agents that must be ready before time starts; join_timeout_s: how long they may
        take before the run fails to start (None: until stopped; `swarm up` judges the join itself)."""
        self.scenario = scenario
        self.run_id = run_id
        self.bus = bus
        self._service_key = service_key  # the run's (RunDir.service_key): its services check states with it
        self._roster_path = roster_path  # drones.json (RunDir.roster), rewritten when a drone comes or goes
        w = scenario.world
        self.control_dt_s = w.control_dt_s
        self.substeps = w.physics_steps_per_control
        self.clock = Clock(w.clock)
        self.duration_s = w.duration_s
        self.wait_for = wait_for
        self.join_timeout_s = join_timeout_s
        self.command_deadline_s = command_deadline_s
        lower, upper = (np.array(corner, float) for corner in w.bounds)
        lower[2] = w.flight_floor_m
        self.arbiter = Arbiter(w.contains, self.control_dt_s, hang_timeout_s, interface=scenario.mpc.interface,
                               join_clearance_m=scenario.mpc.safety_radius_m,
                               scenario_starts={d.id: np.array(d.start, float) for d in scenario.drones},
                               hold_volume_m=(lower + HOLD_INSET_M, upper - HOLD_INSET_M),
                               hold_keep_m=HOLD_KEEP_RADII * scenario.mpc.safety_radius_m)
        self._positions: tuple[np.ndarray, np.ndarray] = (np.zeros(0, np.int64), np.zeros((0, 3)))  # last states
        self.physics = PhysicsWorld(physics_hz=w.physics_hz, bounds=w.bounds, aero=w.aero,
                                    aero_params=aero_params(w.wake_strength))
        self.obstacle_bodies = {}
        for ob in w.obstacles:
            self.obstacle_bodies[self.physics.add_obstacle(ob.kind, ob.center, ob.size)] = ob
        # the firmware's fallback: position hold at the control rate, by motor speeds for a drone flown by
        # them (48 Hz and more), else on top of its attitude loop
        attitude_hold = HoverHold(attitude_model(self.control_dt_s, w.physics_dt_s))
        motor_rate = w.control_hz >= MIN_CONTROL_HZ[ControlInterface.MOTORS]
        self.hover_holds = {ControlInterface.MOTORS: HoverHold(self.control_dt_s) if motor_rate else attitude_hold,
                            ControlInterface.ATTITUDE: attitude_hold}
        self.masses = {d.id: d.mass_kg for d in scenario.drones}
        self.lock = threading.Lock()
        self.commands_changed = threading.Condition(self.lock)
        self.stop = threading.Event() if stop is None else stop  # set by a shutdown, a signal or the duration
        self.stop_reason = ""
        self.failed_to_start = False  # its agents did not all join within join_timeout_s
        self.tick = 0
        self.stats = WorldStats()
        self.rejected = OncePerKind(log, "message")
        self.link_faults = LinkFaults.from_scenario(scenario)
        self._delay_line = DelayLine("link-faults") if self.link_faults.faults else None
        self._contacts = ContactEdges()
        # realtime: at [world] speed, or the one the machine holds (world.pace)
        self.governor = SpeedGovernor(self.control_dt_s, w.speed, drones=len(scenario.drones))
        self.pace = RealtimePace(self.control_dt_s, self.governor.speed)
        self._tick_started_s = 0.0
        self._misses_before = 0  # the arbiter's deadline misses before this tick's judgement
        # what the phases of one tick hand on to each other (world.ticks)
        self._wall_start_s = 0.0  # realtime: when time started
        self._end_wall_s = 0.0  # when it stopped
        self._paced_from = (0, 0.0)  # realtime: the tick and wall time the wall-clock pacing started at
        self._asked_wall_s = 0.0  # when the states of the tick last asked went out
        self._state12 = np.zeros((0, 12))
        self._ids = np.zeros(0, dtype=np.int64)
        # every agent's prediction rides along with the states: one message per agent per tick
        # instead of a fan-out of n^2 trajectory messages, and lockstep gets exactly tick t-1's
        self._trajectory_len = scenario.mpc.horizon + 1
        self._trajectories = np.zeros((0, self._trajectory_len, 3))
        self._scenario_toml = to_toml(scenario)
        # not blocking when a link's queue is full: that link reads nothing (a stopped agent) and would
        # hold the world up for everyone; a healthy one has a second of queue (states_queue_batches)
        self._states_pub = bus.publisher(keys.states(run_id), express=True, priority="real_time")
        self._events_pub = bus.publisher(keys.events(run_id), block_when_congested=True)
        # tags the world's own events: it hears them too, and the supervisor acts on the world's
        # `world_stopped` only with this tag (the run's service key)
        self._own_key = service_key or auth.new_key()
        bus.queryable(keys.join(run_id), self._on_join)
        bus.subscribe_attached(keys.all_commands(run_id), self._on_command)
        bus.subscribe_attached(keys.control(run_id), control_handler(lambda: self._service_key, "the run's tag", self.rejected,
                                                                            self._shut_down))
        bus.subscribe_attached(keys.events(run_id), self._on_event)
        self._agents_alive = bus.watch_alive(keys.alive_role(run_id, Role.AGENT), self._on_agent_alive)
        self._token = bus.token(keys.alive(run_id, Role.WORLD))

    # ---- bus callbacks (zenoh threads) ------------------------------------------------------------

    def _on_join(self, _key: str, payload: bytes) -> bytes:
        try:
            req = wire.JoinRequest.unpack(payload)
        except wire.WireError as err:
            self.rejected(err.kind, str(err))
            return self._join_reply(False, f"bad join request: {err}")
        if not self._token_alive(req.drone_id):
            return self._join_reply(False, f"no liveliness token {keys.alive(self.run_id, 'agent', req.drone_id)}: "
                                           "declare it before joining (the world holds the drone when it vanishes)")
        with self.lock:
            ids, positions = self._positions
            outcome = self.arbiter.join(req.drone_id, req.start_m, req.goal_m, req.pid, req.host, time.monotonic(),
                                        key=auth.new_key(), others_m=positions[ids != req.drone_id])
            if outcome.refusal:
                return self._join_reply(False, outcome.refusal)
            self._report(outcome.reports)
            self._write_roster()
            self.commands_changed.notify_all()
            key = self.arbiter.key_of(req.drone_id)
        return self._join_reply(True, "", key)

    def _token_alive(self, drone_id: int) -> bool:
        """Whether the agent's liveliness token is seen, waiting JOIN_TOKEN_WAIT_S for it: the token
        and the query come in order over the agent's link, but they reach the world on two threads."""
        token = keys.alive(self.run_id, Role.AGENT, drone_id)
        deadline = time.monotonic() + JOIN_TOKEN_WAIT_S
        while not self._agents_alive.is_alive(token):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.005)
        return True

    def _join_reply(self, ok: bool, reason: str, key: bytes = b"") -> bytes:
        w = self.scenario.world
        reply = wire.JoinReply(ok=ok, reason=reason, run_id=self.run_id, physics_hz=float(w.physics_hz),
                               control_hz=float(w.control_hz), clock=self.clock, tick=self.tick,
                               scenario_toml=self._scenario_toml, drone_key_hex=key.hex())
        return reply.pack()

    def _tell_agents(self, control: wire.Control) -> None:
        """Relay the run's control to every agent on its own key, tagged with its key: agents take it
        from nobody else (the run-wide key is for the services, which hold the run's key)."""
        payload = control.pack()
        with self.lock:
            agents = [(slot.drone_id, slot.key) for slot in [*self.arbiter.slots.values(), *self.arbiter.pending]
                      if slot.key]
        for drone_id, key in agents:
            try:
                self.bus.put(keys.agent_control(self.run_id, drone_id), payload, attachment=auth.tag(key, payload))
            except BusError as err:
                log.warning("could not tell agent %d: %s", drone_id, err)

    def _authentic(self, drone_id: int, payload: bytes, attachment: bytes | None) -> bool:
        """Whether the message carries the tag of drone_id's agent's key."""
        with self.lock:
            key = self.arbiter.key_of(drone_id)
        return auth.verify(key, payload, attachment)

    def _on_command(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        try:
            cmd = wire.decode(payload)
            if not isinstance(cmd, wire.COMMAND_TYPES):
                raise wire.WireError("type", f"{cmd.TYPE} is not a command")
            if keys.parse_agent_key(key) != cmd.drone_id:
                raise wire.WireError("forged", f"command for drone {cmd.drone_id} on the key of another drone")
            if not self._authentic(cmd.drone_id, payload, attachment):
                raise wire.WireError("forged", f"command for drone {cmd.drone_id} without its agent's tag")
        except wire.WireError as err:
            self.rejected(err.kind, str(err))
            return
        except ValueError as err:
            self.rejected("key", str(err))
            return
        if self._delay_line is None or not self.link_faults.any_for(cmd.drone_id):
            self._accept_command(cmd, take_values=True, take_trajectory=True)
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

    def _accept_trajectory(self, cmd: wire.MotorCommand | wire.AttitudeCommand) -> None:
        """A trajectory that came late over a lossy link (its command went ahead)."""
        with self.lock:
            self.arbiter.accept_trajectory(cmd.drone_id, cmd.tick, cmd.trajectory_m)

    def _accept_command(self, cmd: wire.MotorCommand | wire.AttitudeCommand, take_values: bool,
                        take_trajectory: bool) -> None:
        """The agent answered tick cmd.tick; its rpm and trajectory take effect unless they were lost."""
        with self.lock:
            outcome = self.arbiter.accept_command(cmd, self.tick, time.monotonic(), take_values, take_trajectory)
            if outcome.refusal:  # a tick not published or too old, aimed too far ahead, rpm over the limit
                self.rejected("range", outcome.refusal)
            elif outcome.changed:
                self._report(outcome.reports)
                if outcome.reports or self.arbiter.all_answered():
                    self.commands_changed.notify_all()

    def _shut_down(self, msg: wire.Control) -> None:
        """The supervisor's shutdown: the agents are told, and the loop ends at its next look."""
        self.stop_reason = msg.reason or StopReason.SHUTDOWN
        self._tell_agents(msg)
        self.stop.set()
        with self.lock:
            self.commands_changed.notify_all()

    def _on_event(self, _key: str, payload: bytes, attachment: bytes | None = None) -> None:
        ev = self.rejected.unpack(wire.Event, payload)
        if ev is None or ev.drone_id < 0 or ev.kind not in (EventKind.READY, EventKind.LEAVE):
            return
        if auth.verify(self._own_key, payload, attachment):
            return  # its own report of a leave
        if not self._authentic(ev.drone_id, payload, attachment):
            self.rejected("forged", f"{ev.kind} of drone {ev.drone_id} without its agent's tag")
            return
        with self.lock:
            outcome = self.arbiter.ready(ev.drone_id) if ev.kind == EventKind.READY else self.arbiter.leave(ev.drone_id)
            if outcome.changed:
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
            # held at once; reported a moment later unless a shutdown came meanwhile (the agents
            # hear it too and may be gone before the world's own copy of it is handled)
            outcome = self.arbiter.agent_lost(drone_id, self._state_of)
            if outcome.changed:
                self._report(outcome.reports)
                self.commands_changed.notify_all()

    def _report_later(self, report: Report, noticed_wall_unix_s: float) -> None:
        if self.stop.is_set():
            return
        with self.lock:
            self._record_fault(report.drone_id, report.kind, noticed_wall_unix_s)
            self._event(report.kind, report.drone_id, report.text)

    # ---- helpers (called with the lock held) -------------------------------------------------------

    def _state_of(self, drone_id: int) -> np.ndarray | None:
        """A drone's (12,) state as PyBullet has it now; None when it has no body."""
        try:
            return self.physics.state_vector(drone_id)
        except KeyError:
            return None

    def _report(self, reports: list[Report]) -> None:
        """Publish what the arbiter decided to tell (at once, or a moment later); drones.json first, so
        that whoever hears of a join finds the drone there."""
        if any(report.kind in ROSTER_KINDS for report in reports):
            self._write_roster()
        for report in reports:
            if report.after_s > 0:
                timer = threading.Timer(report.after_s, self._report_later, args=(report, time.time()))
                timer.daemon = True
                timer.start()
                continue
            if report.fault:
                self._record_fault(report.drone_id, report.kind)
            self._event(report.kind, report.drone_id, report.text)

    def _write_roster(self) -> None:
        """drones.json, from the arbiter (the caller holds the lock); a failure is logged, never fatal."""
        if self._roster_path is None:
            return
        try:
            write_json_atomic(self._roster_path, self.arbiter.roster())
        except OSError as err:
            log.warning("could not write %s: %s", self._roster_path, err)

    def _record_fault(self, drone_id: int, kind: str, noticed_wall_unix_s: float | None = None) -> None:
        """A fault (or the recovery from one) as the world saw it, with the wall time it noticed it."""
        self.stats.faults.append(FaultRecord.noticed(self.tick * self.control_dt_s, drone_id, kind, Role.WORLD,
                                                     noticed_wall_unix_s or time.time()))

    def _event(self, kind: str, drone_id: int, text: str) -> None:
        log.info("event %s drone %s: %s", kind, drone_id, text)
        ev = wire.Event(sim_time_s=self.tick * self.control_dt_s, tick=self.tick, kind=str(kind), drone_id=drone_id,
                        text=text)
        payload = ev.pack()
        self._events_pub.put(payload, attachment=auth.tag(self._own_key, payload))

    # ---- the loop ---------------------------------------------------------------------------------

    def _admit_pending(self) -> None:
        with self.lock:
            admission = self.arbiter.admit(self.tick, time.monotonic())
            for slot in admission.spawned:
                self.physics.add_drone(slot.drone_id, slot.start_m, mass_kg=self.masses.get(slot.drone_id))
            for drone_id in admission.removed:
                self.physics.remove_drone(drone_id)
            self._report(admission.reports)

    def _publish_states(self) -> np.ndarray:
        st = self.physics.states()
        trajectories = self._trajectories
        trajectories.fill(0.0)
        with self.lock:
            if trajectories.shape[0] != len(st.ids):
                self._trajectories = trajectories = np.zeros((len(st.ids), self._trajectory_len, 3))
            modes, lags, ticks = self.arbiter.relay(st.ids, trajectories)
            drone_keys = [self.arbiter.key_of(int(drone_id)) for drone_id in st.ids]
            self._positions = (np.array(st.ids), np.array(st.position, float))
        # straight from PyBullet's arrays, unvalidated on the way out (receivers validate)
        payload = wire.DroneStates.pack_fields(
            tick=self.tick, sim_time_s=self.tick * self.control_dt_s, ids=st.ids, position_m=st.position,
            quaternion_xyzw=st.quaternion, euler_rad=st.euler, velocity_mps=st.velocity,
            body_rates_radps=st.body_rates, mode=modes, trajectories_m=trajectories, trajectory_tick=ticks,
            command_lag_ticks=lags, rpm_flown=self.physics.all_rpm(), setpoints_flown=self.physics.all_setpoints(),
            speed=self.governor.wire_speed(self.tick) if self.clock is Clock.REALTIME else 1.0)
        # one tag per drone, in the order of `ids`, with its agent's key: each agent can tell these
        # states are the world's, and none can make states another agent would take
        # (and one more, the last, with the run's service key for its recorder and supervisor)
        drone_keys.append(self._service_key)
        self._states_pub.put(payload, attachment=auth.tags(drone_keys, payload))
        return st.state12

    def _collect_commands(self, tick: int, tick_start_wall: float) -> None:
        """Lockstep and pipelined: wait for every live agent's answer to the states of `tick` (sent at
        tick_start_wall): this tick's, or in pipelined the previous one's.

        A missing agent whose last command is older than the hang timeout (and that has had at least
        the answer grace of this tick to answer) goes to hover-hold at once and is no longer waited
        for; the others are waited for up to command_deadline_s."""
        deadline = tick_start_wall + self.command_deadline_s
        with self.lock:
            while not self.stop.is_set():
                now = time.monotonic()
                awaited = self.arbiter.hold_silent(tick, now, tick_start_wall, self._state_of)
                self._report(awaited.reports)
                if not awaited.drone_ids:
                    return
                remaining = deadline - now
                if remaining <= 0:
                    break
                first_silent_s = 0.05 if awaited.silent_at is None else awaited.silent_at - now
                self.commands_changed.wait(timeout=max(0.001, min(remaining, first_silent_s, 0.05)))
            if not self.stop.is_set():  # a shutdown is no miss of anybody's
                self._report(self.arbiter.miss_deadline(tick, time.monotonic(), self._state_of))

    def _apply_commands(self, state12: np.ndarray, ids: np.ndarray) -> None:
        with self.lock:
            w = self.scenario.world
            self._report(self.arbiter.guard_ground(self.tick, ids, state12, w.bounds[0][2], w.flight_floor_m,
                                                   time.monotonic()))
            for row, flight in enumerate(self.arbiter.decide(self.tick, ids, state12)):
                if isinstance(flight, HoverAt):
                    hold = self.hover_holds[flight.interface]
                    if hold.model.interface is ControlInterface.MOTORS:
                        self.physics.set_rpm(flight.drone_id, hold.rpm(state12[row], flight.position_m, flight.yaw_rad,
                                                                       flight.velocity_mps))
                    else:
                        self.physics.set_setpoint(flight.drone_id, hold.wrench(state12[row], flight.position_m,
                                                                               flight.yaw_rad, flight.velocity_mps))
                elif flight.interface is ControlInterface.MOTORS:
                    self.physics.set_rpm(flight.drone_id, flight.values)
                else:
                    self.physics.set_setpoint(flight.drone_id, flight.values)
            self._report(self.arbiter.watchdog_reports)

    def _check_contacts(self) -> None:
        for kind, a, b in self._contacts.update(self.physics.contacts()):
            self.stats.collisions += 1
            self.stats.contacts.append({"t": self.tick * self.control_dt_s, "kind": str(kind), "a": int(a), "b": int(b)})
            self._event(EventKind.COLLISION, int(a), describe_contact(kind, a, b))

    def _wait_for_agents(self) -> bool:
        """Time does not start until all `wait_for` agents are ready: True then. False when the run was
        stopped first, or join_timeout_s passed (the run failed to start): a partial swarm never flies."""
        deadline = None if self.join_timeout_s is None else time.monotonic() + self.join_timeout_s
        with self.lock:
            while not self.stop.is_set():
                ready = self.arbiter.ready_count()
                if ready >= self.wait_for:
                    return True
                if deadline is not None and time.monotonic() >= deadline:
                    self.stop_reason, self.failed_to_start = StopReason.STARTUP_FAILED, True
                    log.error("only %d of %d agents joined within %.0f s: time does not start without all of "
                              "them", ready, self.wait_for, self.join_timeout_s)
                    return False
                self.commands_changed.wait(timeout=0.05)
        return False

    def _run_tick(self) -> bool:
        """One tick's phases in the clock's order; False when a stop came while it waited (the tick
        then ends there, unstepped). A realtime world measuring its speed (world.pace) ticks as lockstep."""
        measuring = self.clock is Clock.REALTIME and self.governor.measuring(self.tick)
        self._tick_started_s = time.monotonic()
        self._misses_before = self.arbiter.counts.deadline_misses
        if self.clock is Clock.REALTIME and not measuring and self.pace.begin(self.tick, self._tick_started_s):
            self.governor.slipped_ticks += 1
        for phase in tick_phases(Clock.LOCKSTEP if measuring else self.clock, self.tick):
            self._run_phase(phase)
            if phase.waits and self.stop.is_set():
                return False
        if self.clock is Clock.REALTIME:
            self._govern_speed()
        return True

    def _govern_speed(self) -> None:
        """Realtime, after each tick: tell the governor how it went, and follow a change of speed."""
        with self.lock:
            flown = sum(s.state is SlotState.FLOWN and s.agent_alive for s in self.arbiter.slots.values())
            missed = self.arbiter.counts.deadline_misses - self._misses_before
        before = self.governor.speed
        was_measuring = self.governor.measuring(self.tick)
        line = self.governor.tick_done(self.tick, time.monotonic() - self._tick_started_s, flown, missed)
        if (was_measuring and not self.governor.measuring(self.tick + 1)) or self.governor.speed != before:
            now = time.monotonic()
            if was_measuring:
                self.pace.speed = self.governor.speed
                self.pace.start(now, self.tick + 1)
                self._paced_from = (self.tick + 1, now)
            else:
                self.pace.change(self.tick + 1, self.governor.speed, now)
            with self.lock:
                self.arbiter.set_speed(self.governor.speed)
        if line:
            log.warning("%s", line)
            self._event(EventKind.SPEED, -1, line)

    def _run_phase(self, phase: Phase) -> None:
        """Carry out one phase of the tick (world.ticks says which, in which order)."""
        if phase is Phase.ADMIT:
            self._admit_pending()
        elif phase is Phase.COLLECT_PREVIOUS:
            self._collect_commands(self.tick - 1, self._asked_wall_s)
        elif phase is Phase.MARK_ASKED:
            self._asked_wall_s = time.monotonic()
            with self.lock:
                self.arbiter.asked(self.tick, self._asked_wall_s)
        elif phase is Phase.PUBLISH_STATES:
            self._state12 = self._publish_states()
            self._ids = np.array(self.physics.drone_ids, dtype=np.int64)
        elif phase is Phase.COLLECT:
            self._collect_commands(self.tick, self._asked_wall_s)
        elif phase is Phase.WAIT_DUE:
            due_s = self.pace.due_wall_s(self.tick)
            with self.lock:
                self.commands_changed.wait_for(self.stop.is_set, timeout=max(0.0, due_s - time.monotonic()))
                self._report(self.arbiter.judge_realtime(self.tick, time.monotonic(), self._state_of))
        elif phase is Phase.APPLY:
            self._apply_commands(self._state12, self._ids)
        elif phase is Phase.STEP_PHYSICS:
            self.physics.step(self.substeps)
        elif phase is Phase.CHECK_CONTACTS:
            self._check_contacts()

    def run(self) -> None:
        self._event(EventKind.WORLD_STARTED, -1, f"world up: {self.clock} clock, {self.scenario.world.physics_hz} Hz physics")
        started = self._wait_for_agents()
        self._wall_start_s = time.monotonic()
        self.pace.start(self._wall_start_s)
        self._paced_from = (0, 0.0 if self.governor.measuring(0) else self._wall_start_s)  # tick, wall s
        with self.lock:
            self.arbiter.set_speed(self.governor.speed)
        while started and not self.stop.is_set() and self._run_tick():
            self.tick += 1
            self.stats.ticks = self.tick
            if duration_reached(self.tick, self.control_dt_s, self.duration_s):
                self.stop_reason = StopReason.DURATION
                break
        self._end_wall_s = time.monotonic()
        self._event(EventKind.WORLD_STOPPED, -1, f"world stopped at tick {self.tick}: {self.stop_reason or 'stopped'}")
        if not self.stop.is_set():  # it stopped by itself: say so before its token vanishes (no "world lost")
            shutdown = wire.Control(command=ControlCommand.SHUTDOWN, reason=self.stop_reason)
            self._tell_agents(shutdown)
            payload = shutdown.pack()
            # for the run's services
            self.bus.put(keys.control(self.run_id), payload, attachment=auth.tag(self._service_key, payload))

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
        counts = self.arbiter.counts
        return {"ticks": self.tick, "sim_time_s": self.tick * self.control_dt_s,
                "deadline_misses": counts.deadline_misses, "too_late_commands": counts.too_late,
                "watchdog_trips": counts.watchdog,
                "collisions": self.stats.collisions,
                "contacts": self.stats.contacts, "faults": [f.to_json() for f in self.stats.faults], "joins": counts.joins,
                "leaves": counts.leaves, "rejected_messages": dict(self.rejected.counts),
                "losses": self._loss_counts(),
                "speed": self._speed_summary(),
                "stop_reason": str(self.stop_reason)}

    def _speed_summary(self) -> dict | None:
        """Realtime: the speed flown (world.pace); None for the stepped clocks."""
        if self.clock is not Clock.REALTIME:
            return None
        first_tick, first_wall_s = self._paced_from
        if not first_wall_s:
            return self.governor.summary(0.0, 0.0)
        wall_s = (self._end_wall_s or time.monotonic()) - first_wall_s
        return self.governor.summary((self.tick - first_tick) * self.control_dt_s, wall_s)


def build_parser():
    """The world process's command line."""
    parser = service_parser(Role.WORLD, hosts_router=True)
    parser.add_argument("--wait-for", type=int, default=0, help="agents to wait for before time starts")
    parser.add_argument("--join-timeout-s", type=float, default=None,
                        help="fail to start when they have not all joined by then (default: wait until stopped)")
    parser.add_argument("--command-deadline-s", type=float, default=COMMAND_DEADLINE_S,
                        help="lockstep: the longest wait for a tick's answers (s)")
    parser.add_argument("--hang-timeout-s", type=float, default=HANG_TIMEOUT_S,
                        help="an agent silent this long goes to hover-hold")
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    shell = ProcessShell.from_args(Role.WORLD, args)
    scenario = load_scenario(str(shell.run_dir.scenario))
    # the states' queue is sized for the scenario's drones, known here before the router opens
    queue_batches = states_queue_batches(len(scenario.drones), scenario.world.control_hz, scenario.mpc.horizon + 1)
    with Bus(router_config(shell.run_dir, args.run_id, [args.listen], states_batches=queue_batches),
             name=Role.WORLD) as bus:
        node = WorldNode(scenario, args.run_id, bus, wait_for=args.wait_for, command_deadline_s=args.command_deadline_s,
                         hang_timeout_s=args.hang_timeout_s, stop=shell.stop,
                         service_key=shell.run_dir.service_key(), roster_path=shell.run_dir.roster,
                         join_timeout_s=args.join_timeout_s)
        try:
            run_profiled(Role.WORLD, node.run)
        finally:
            write_json_atomic(shell.run_dir.world_stats, node.summary())
            node.wait_agents_gone()
            node.close()
    log.info("world exits after %d ticks (%s)", node.tick, node.stop_reason)
    return ExitCode.FAILURE if node.failed_to_start else ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
