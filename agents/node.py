"""The agent process of one drone: states in, output MPC, commands (motor speeds or attitude setpoints,
the scenario's [mpc] interface) and plan out.

`python -m agents --connect ENDPOINT --run RUN --id ID --start X,Y,Z --goal X,Y,Z`. It joins through
the world's join queryable (which also hands it the run's scenario), asks the planner for a path,
then answers every state tick with a command for that tick and its plan.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import os
import socket
import sys
import threading
import time
from pathlib import Path

import numpy as np

from agents.control.config import PLANES_SHOWN_WITHIN_M, pilot_config
from agents.control.delay import LatencyEstimator, SolveBudget
from agents.control.pilot import Pilot
from agents.control.planes import Neighbours, as_upper_bounds
from agents.flags import add_agent_arguments
from agents.planning import spacetime_reference
from agents.planning.following import ReplanRule, holds_start_without_path, path_to_follow
from agents.planning.reference import Reference
from agents.terminal_cache import cached_terminal_set
from swarm.core.choices import Clock, ControlCommand, ControlInterface, DroneMode, EventKind, ExitCode, Role, StopReason
from swarm.core.scenario import Scenario, scenario_from_toml_text
from swarm.core.vehicle import POS
from swarm.protocol import access, auth, keys, wire
from swarm.protocol.bus import Bus, BusConfig, BusError
from swarm.shell.process import control_handler, login_config, run_profiled
from swarm.shell.runtime import OncePerKind, RunDir, UsageError, process_name, setup_logging, stop_on_signals

log = logging.getLogger(Role.AGENT)

# a plan goes out at least every this many answered ticks + 1 (an agent that skips ticks may miss
# every multiple of PLANES_EVERY_TICKS for a while)
MAX_UNPUBLISHED_TICKS = 2 * wire.PLANES_EVERY_TICKS - 1
WORLD_SILENT_S = 3.0  # no states for this long (a hung world): stop commanding
WAIT_SLICE_S = 0.1  # the loop looks at `stop` and counts the world's silence this often
JOIN_QUERY_TIMEOUT_S = 3.0  # per attempt of the join query
JOIN_RETRY_S = 0.02  # between attempts that got no answer
# a crashed world is noticed sooner, by its liveliness token (milliseconds after the process dies)


class AgentNode:
    """The agent process's bus shell: joins the run, answers every states tick with its pilot's command and publishes
    its plans."""

    def __init__(self, bus: Bus, run_id: str, drone_id: int, start_m, goal_m):
        self.bus = bus
        self.run_id = run_id
        self.drone_id = drone_id
        self.start_m = np.asarray(start_m, float)
        self.goal_m = np.asarray(goal_m, float)
        self.stop = threading.Event()
        self.exit_reason = ""
        self._earlier_ticks: list[int] = []  # the ticks answered since the last published plan
        self._earlier_stats: list[tuple[float, ...]] = []
        self._unpublished = None  # (states, step) of the last tick answered without a plan
        self.world_lost = False
        self.rejected = OncePerKind(log, "message")
        self._lock = threading.Lock()
        self._new_states = threading.Condition(self._lock)
        self._latest: wire.DroneStates | None = None
        self._seq = 0
        self._key = b""  # from the join reply (swarm.protocol.auth)
        self._replan: ReplanRule | None = None  # with the first path request (_init_path_following)
        # wall s: neighbour tracks, pilot step, publishing; CPU s (this thread): pilot step, publishing; ticks
        self.timing_s = [0.0, 0.0, 0.0, 0.0, 0.0, 0]
        self.token = bus.token(keys.alive(run_id, Role.AGENT, drone_id))
        self._cmd_pub = bus.publisher(keys.command(run_id, drone_id), express=True, priority="real_time",
                                      block_when_congested=True)
        # a plan carries the solver figures of up to 8 ticks (the summary counts them): one every 4th
        # tick is rare enough to wait for the queue rather than drop it
        self._plan_pub = bus.publisher(keys.plan(run_id, drone_id), block_when_congested=True)
        self._events_pub = bus.publisher(keys.events(run_id), block_when_congested=True)
        bus.subscribe_attached(keys.states(run_id), self._on_states)
        # the run's shutdown comes relayed by the world, tagged for this agent alone
        bus.subscribe_attached(keys.agent_control(run_id, drone_id),
                               control_handler(lambda: self._key, f"the world's tag for drone {drone_id}", self.rejected,
                                               self._shut_down))
        bus.watch_alive(keys.alive(run_id, Role.WORLD), self._on_world_alive)
        self.scenario: Scenario | None = None
        self.pilot: Pilot | None = None
        self.clock = Clock.LOCKSTEP
        # realtime: how late the commands reach the world, so the pilot plans for when they are flown
        self.latency = LatencyEstimator()
        self._budget: SolveBudget | None = None  # realtime: the wall-clock budget of a solve (from the join)

    # ---- bus callbacks -------------------------------------------------------------------------

    def _on_states(self, _key: str, payload: bytes, attachment: bytes | None = None) -> None:
        msg = self.rejected.unpack(wire.DroneStates, payload)
        if msg is None or not self._key:
            return  # (before the join there is nothing to answer, nor a key to check them with)
        rows = np.flatnonzero(msg.ids == self.drone_id)
        if len(rows) == 0:
            return  # not spawned yet: nothing in them for this agent
        if not auth.verify_row(self._key, payload, attachment, int(rows[0])):
            self.rejected("forged", f"states of tick {msg.tick} without the world's tag for drone {self.drone_id}")
            return
        with self._lock:
            if self._latest is None or msg.tick > self._latest.tick:
                self._latest = msg
                self._new_states.notify_all()

    def _on_world_alive(self, _key: str, alive: bool) -> None:
        # after a shutdown the world goes too: that is no loss
        if not alive and self.pilot is not None and not self.stop.is_set():
            self.exit_reason = StopReason.WORLD_LOST
            self.world_lost = True
            # said here, not by the loop: one busy solving sees `stop` at its next turn and just ends
            log.error("the world is gone (liveliness lost): stopping")
            self.stop.set()
            with self._lock:
                self._new_states.notify_all()

    def _shut_down(self, _msg: wire.Control) -> None:
        self.exit_reason = ControlCommand.SHUTDOWN
        self.stop.set()
        with self._lock:
            self._new_states.notify_all()

    # ---- start-up ------------------------------------------------------------------------------

    def join(self, timeout_s: float = 30.0) -> None:
        """Ask the world to spawn this drone; raises RuntimeError with the world's reason if refused."""
        req = wire.JoinRequest(drone_id=self.drone_id, start_m=self.start_m, goal_m=self.goal_m, pid=os.getpid(),
                               host=socket.gethostname())
        deadline = time.monotonic() + timeout_s
        while not self.stop.is_set():
            try:
                # a world busy starting many agents may answer late: asking again is safe (the same
                # agent gets its slot again), but each retry is more work for it
                reply = wire.JoinReply.unpack(self.bus.query_one(keys.join(self.run_id), req.pack(),
                                                                 timeout_s=JOIN_QUERY_TIMEOUT_S))
                break
            except TimeoutError:
                if time.monotonic() > deadline:
                    raise RuntimeError(f"no world answered on {keys.join(self.run_id)} within {timeout_s:.0f} s") from None
                # no answer at once (no world yet, or the router passes a session's joins no faster
                # than swarm.protocol.access allows): ask again a moment later, not in a busy loop
                self.stop.wait(JOIN_RETRY_S)
        else:
            raise RuntimeError("stopped before joining")
        if not reply.ok:
            raise RuntimeError(f"the world refused drone {self.drone_id}: {reply.reason}")
        try:
            self._key = bytes.fromhex(reply.drone_key_hex)
        except ValueError:
            raise RuntimeError(f"the world's join reply has no usable drone key ({reply.drone_key_hex[:8]!r}...)") from None
        self.scenario = scenario_from_toml_text(reply.scenario_toml, source=f"run {self.run_id}")
        self.clock = Clock(reply.clock)
        config = pilot_config(self.scenario, self.clock)
        if self.scenario.mpc.terminal_set:
            config = dataclasses.replace(config, terminal_set=cached_terminal_set(config))
        self.pilot = Pilot(self.drone_id, self.start_m, self.goal_m, config)
        if self.clock == Clock.REALTIME:
            self._budget = SolveBudget(config.mpc.time_limit_s)
        self.mixer = self.pilot.model.mixer
        self.flies_attitude = self.pilot.model.interface is ControlInterface.ATTITUDE
        self.request_path()
        # only now can it answer every tick: the world holds the drone and does not wait for it until then
        self._put_tagged(self._events_pub, wire.Event(sim_time_s=0.0, tick=reply.tick, kind=EventKind.READY,
                                                      drone_id=self.drone_id,
                                                      text=f"agent of drone {self.drone_id} is ready").pack())

    def request_path(self) -> None:
        """Ask the planner for a path from the start and follow it; keep the straight line when it cannot
        help (no answer, or a refusal such as no_path). Blocking: called while joining, before the clock
        runs. A space-time reply is flown on the planner's own times (`Pilot.set_reference`), any other
        path gets the pilot's trapezoidal speed profile. Every path followed is published on
        `keys.path` for the recorder."""
        self._init_path_following()
        reply = self._query_path(self.start_m, self.PATH_QUERY_TIMEOUT_S)
        if reply is not None and self._follow_path(reply, self.start_m):
            return
        if holds_start_without_path(reply is not None, bool(self.scenario.world.obstacles)):
            # (the summary shows it did not get there)
            log.error("no usable path to %s: holding the start position", np.round(self.goal_m, 3).tolist())
            self.pilot.set_path(self.start_m[None, :])

    PATH_QUERY_TIMEOUT_S = 20.0  # join: requests queue at the planner (each search has a 4 s budget)
    REPLAN_QUERY_TIMEOUT_S = 1.5  # in flight: under the world's 2 s lockstep command deadline

    def _init_path_following(self) -> None:
        """State of path following and replanning: set up by the first path request (an agent that never
        asks for a path never replans)."""
        if self._replan is not None:
            return
        self._path_lock = threading.Lock()
        self._path_request_id = 0
        self._replan = ReplanRule(self.pilot.config.dt_s)
        self._replan_thread: threading.Thread | None = None
        self._replan_reply: tuple[wire.PathReply, np.ndarray] | None = None
        self._path_pub = self.bus.publisher(keys.path(self.run_id, self.drone_id))

    def _query_path(self, start_m: np.ndarray, timeout_s: float) -> wire.PathReply | None:
        """One PathRequest from start_m to the goal; the reply, or None (logged) if none came."""
        with self._path_lock:
            request_id = self._path_request_id
            self._path_request_id += 1
        req = wire.PathRequest(drone_id=self.drone_id, start_m=np.asarray(start_m, float), goal_m=self.goal_m,
                               algorithm=self.scenario.planner.algorithm,
                               max_speed_mps=self.scenario.planner.max_speed_mps, request_id=request_id)
        try:
            payload = self.bus.query_one(keys.planner(self.run_id), req.pack(), timeout_s=timeout_s)
            return wire.PathReply.unpack(payload)
        except (TimeoutError, BusError, wire.WireError) as err:
            log.warning("no path from the planner for request %d (%s)", request_id, err)
            return None

    def _follow_path(self, reply: wire.PathReply, start_m: np.ndarray) -> bool:
        """Hand an "ok" reply to the pilot (timed or not) and publish it; False (logged) otherwise."""
        path = path_to_follow(reply.status, reply.algorithm, reply.waypoints_m, reply.times_s, start_m,
                              self.scenario.planner.max_speed_mps)
        if path is None:
            log.warning("planner answered %s (%s) to request %d; keeping the current path", reply.status,
                        reply.algorithm or "-", reply.request_id)
            return False
        waypoints, times, timed = path.waypoints_m, path.times_s, path.timed
        if timed:
            dt_s = self.pilot.config.dt_s
            self.pilot.set_reference(Reference(*spacetime_reference(waypoints, times, dt_s), dt_s))
        else:
            self.pilot.set_path(waypoints)
        self._replan.path_set()
        self._path_pub.put(reply.pack())
        log.info("path %d from the planner: %d waypoints, %.1f s%s, planned in %.1f ms (%s)", reply.request_id,
                 len(waypoints), float(times[-1]) if len(times) else 0.0, " (timed)" if timed else "",
                 reply.planning_ms, reply.algorithm)
        return True

    def maybe_replan(self, state: np.ndarray) -> None:
        """Once per flown tick, after the pilot step: re-request a path from the drone's position when
        agents.planning.following.ReplanRule says it is due (far off its reference's schedule). Lockstep
        and pipelined: the query blocks (sim time stands still, the run stays deterministic); realtime:
        it runs in a thread and the path is taken up at a later tick."""
        if self._replan is None:
            return  # no path was ever requested (not joined through request_path)
        self._take_replan_reply()
        off_m = self._replan.observe(state[POS], self.pilot.tracker.reference.positions_m)
        if off_m is None:
            return
        if self._replan_thread is not None and self._replan_thread.is_alive():
            return
        self._replan.replanning()
        start = np.array(state[POS], float)
        log.info("drone %d is %.2f m off its reference schedule for %.1f s: replanning from %s", self.drone_id,
                 off_m, self._replan.after_s, np.round(start, 2).tolist())
        if self.clock.stepped:
            reply = self._query_path(start, self.REPLAN_QUERY_TIMEOUT_S)
            if reply is not None:
                self._follow_path(reply, start)
            return
        self._replan_thread = threading.Thread(target=self._replan_in_background, args=(start,),
                                               name=f"replan-{self.drone_id}", daemon=True)
        self._replan_thread.start()

    def _replan_in_background(self, start_m: np.ndarray) -> None:
        reply = self._query_path(start_m, self.REPLAN_QUERY_TIMEOUT_S)
        if reply is not None:
            with self._path_lock:
                self._replan_reply = (reply, start_m)

    def _take_replan_reply(self) -> None:
        """Realtime: follow a path a background replan brought (in the control loop's thread)."""
        with self._path_lock:
            pending, self._replan_reply = self._replan_reply, None
        if pending is not None:
            self._follow_path(*pending)

    # ---- the loop --------------------------------------------------------------------------------

    def _next_states(self, after_tick: int) -> wire.DroneStates | None:
        """The next states after after_tick, or None once the world was silent for WORLD_SILENT_S of this
        agent's own waiting: time it spent stopped (SIGSTOP, a starved machine) is not the world's silence."""
        waited_s = 0.0
        with self._lock:
            while not self.stop.is_set():
                if self._latest is not None and self._latest.tick > after_tick:
                    return self._latest
                if waited_s >= WORLD_SILENT_S:
                    return None
                started = time.monotonic()
                self._new_states.wait(timeout=WAIT_SLICE_S)  # a signal only sets `stop`: look again soon
                # a wait far longer than asked for: this process was not running meanwhile
                waited_s += min(time.monotonic() - started, 2 * WAIT_SLICE_S)
        return None

    def _neighbours(self, states: wire.DroneStates) -> Neighbours:
        """The other drones as arrays, with the predictions the world relays (made at the previous tick)."""
        others = states.ids != self.drone_id
        relayed = len(states.trajectories_m) == len(states.ids)
        return Neighbours.at_tick(
            states.tick, states.ids[others], states.position_m[others], states.velocity_mps[others],
            plans_m=states.trajectories_m[others] if relayed else None,
            plan_ticks=states.trajectory_tick[others] if relayed else None,
            flown=states.mode[others] == int(DroneMode.FLOWN) if relayed else None)

    def run(self) -> int:
        last_tick = -1
        had_states = False
        flown = int(DroneMode.FLOWN)
        while not self.stop.is_set():
            states = self._next_states(last_tick)
            if states is None:
                if self.world_lost:
                    return ExitCode.WORLD_GONE
                if self.stop.is_set():
                    break
                if had_states:
                    self.exit_reason = StopReason.WORLD_LOST
                    log.error("no states from the world for %.1f s: stopping", WORLD_SILENT_S)
                    return ExitCode.WORLD_GONE
                continue
            had_states = True
            skipped_ticks = states.tick - last_tick - 1 if last_tick >= 0 else 0
            last_tick = states.tick
            rows = np.flatnonzero(states.ids == self.drone_id)
            # not spawned yet, or waiting to take off: nothing to answer. Held by the world (this agent
            # was silent, e.g. stopped): answer anyway, the first command back takes the drone back.
            if len(rows) == 0 or states.mode[rows[0]] not in (flown, int(DroneMode.HOVER_HOLD)):
                continue
            x0 = states.state_vector(self.drone_id)
            t0 = time.perf_counter()
            neighbours = self._neighbours(states)
            delay_ticks = self.clock.answer_lead_ticks
            late_ticks = 0
            budget = self._budget
            if budget is not None:
                budget.set_speed(states.speed)
                self.pilot.controller.mpc.time_limit_s = budget.limit_s
                if len(states.command_lag_ticks):
                    self.latency.observe(int(states.command_lag_ticks[rows[0]]), skipped_ticks=skipped_ticks)
                    delay_ticks, late_ticks = self.latency.ticks, self.latency.late_ticks
            flown_wrench = self._flown(states, rows[0])
            t1 = time.perf_counter()
            c1 = time.thread_time()
            step = self.pilot.step(states.tick, x0, neighbours, delay_ticks, flown_wrench, late_ticks)
            self.maybe_replan(x0)
            t2 = time.perf_counter()
            c2 = time.thread_time()
            self._publish(states, step)
            timing = self.timing_s
            timing[0] += t1 - t0
            timing[1] += t2 - t1
            timing[2] += time.perf_counter() - t2
            timing[3] += c2 - c1
            timing[4] += time.thread_time() - c2
            timing[5] += 1
        return ExitCode.WORLD_GONE if self.world_lost else ExitCode.OK

    def _flown(self, states: wire.DroneStates, row: int) -> np.ndarray | None:
        """What the world flew in the step before these states, as this agent's model input (None
        when the world does not say)."""
        if self.flies_attitude:
            return states.setpoints_flown[row] if len(states.setpoints_flown) else None
        return self.mixer.wrench_from_rpm(states.rpm_flown[row]) if len(states.rpm_flown) else None

    def _publish(self, states: wire.DroneStates, step) -> None:
        """The command (with the predicted trajectory the world relays to the neighbours) every tick:
        the world waits for it. The full plan for the recorder and the supervisor only every
        PLANES_EVERY_TICKS ticks, carrying the solver figures of the ticks in between."""
        tick = int(states.tick)
        self._seq += 1
        if self.flies_attitude:
            thrust, roll, pitch, yaw_rate = (float(v) for v in step.command)
            payload = wire.AttitudeCommand.pack_fields(
                drone_id=self.drone_id, tick=tick, thrust_n=thrust, roll_rad=roll, pitch_rad=pitch,
                yaw_rate_radps=yaw_rate, seq=self._seq, trajectory_m=step.trajectory_m, aim_tick=step.aim_tick,
                setpoints_ahead=step.command_ahead)
        else:
            payload = wire.MotorCommand.pack_fields(
                drone_id=self.drone_id, tick=tick, rpm=step.command, seq=self._seq, trajectory_m=step.trajectory_m,
                aim_tick=step.aim_tick, rpm_ahead=step.command_ahead)
        self._put_tagged(self._cmd_pub, payload)
        if tick % wire.PLANES_EVERY_TICKS and len(self._earlier_ticks) < MAX_UNPUBLISHED_TICKS:
            self._remember(tick, step)
            self._unpublished = (states, step)
            return
        self._publish_plan(states, step)

    def _remember(self, tick: int, step) -> None:
        """This tick's solver figures, for the next plan's `earlier_*` rows."""
        result = step.result
        positions = result.states[:, POS]
        tracking = float(np.linalg.norm(positions[0] - step.reference_m[0])) if len(step.reference_m) else -1.0
        active_slack = result.slack[step.planes.active]
        self._earlier_ticks.append(tick)
        self._earlier_stats.append((float(result.solve_ms), float(result.ok), tracking,
                                    float(active_slack.max()) if active_slack.size else 0.0, float(step.lead_ticks),
                                    float(result.coasted)))

    def _publish_plan(self, states: wire.DroneStates, step) -> None:
        result = step.result
        tick, dt_s = int(states.tick), self.pilot.config.dt_s
        positions = result.states[:, POS]  # from the aimed tick on
        stage, slot, coef, offsets = self.pilot.controller.mpc.plane_rows(step.planes, result.states, PLANES_SHOWN_WITHIN_M)
        normals, plane_offsets = as_upper_bounds(coef, offsets)
        earlier_ticks = np.array(self._earlier_ticks, dtype=np.int32)
        earlier_stats = np.array(self._earlier_stats, dtype=float).reshape(-1, len(wire.EARLIER_STATS_COLUMNS))
        self._earlier_ticks.clear()
        self._earlier_stats.clear()
        self._unpublished = None
        self._plan_pub.put(wire.Plan.pack_fields(
            drone_id=self.drone_id, tick=tick, sim_time_s=float(states.sim_time_s), dt_s=dt_s,
            positions_m=positions, velocities_mps=result.states[:, 3:6],
            plane_normals=normals, plane_offsets=plane_offsets,
            plane_stage=stage, plane_neighbour=step.planes.neighbour_ids[slot],
            slack_m=result.slack[stage - 1, slot] if len(stage) else np.zeros(0),
            solve_ms=float(result.solve_ms), qp_iterations=int(result.iterations), status=result.status[:64],
            fallback="" if result.ok else str(result.fallback or ""), coasted=result.coasted,
            lateness_s=step.lateness_s,
            goal_m=self.pilot.goal_m, reference_m=step.reference_m, lead_ticks=step.lead_ticks,
            earlier_ticks=earlier_ticks, earlier_stats=earlier_stats))

    def flush_plan(self) -> None:
        """On leaving: the figures of the last ticks, with the last plan (best effort)."""
        if self._unpublished is not None and self._earlier_ticks:
            states, step = self._unpublished
            self._earlier_ticks.pop()  # the last one is the plan itself
            self._earlier_stats.pop()
            self._publish_plan(states, step)

    def leave(self) -> None:
        ev = wire.Event(sim_time_s=0.0, tick=0, kind=EventKind.LEAVE, drone_id=self.drone_id,
                        text=f"agent of drone {self.drone_id} leaves ({self.exit_reason or 'stopped'})")
        self._put_tagged(self._events_pub, ev.pack())

    def _put_tagged(self, publisher, payload: bytes) -> None:
        """What the world takes only from this drone's agent carries the tag of its key."""
        publisher.put(payload, attachment=auth.tag(self._key, payload))


def build_parser() -> argparse.ArgumentParser:
    return add_agent_arguments(argparse.ArgumentParser(prog="swarm agent", description="run one drone's agent"))


def main(argv: list[str] | None = None) -> int:
    return run(build_parser().parse_args(argv))


def run(args: argparse.Namespace) -> int:
    """Run one agent from parsed flags; a start-up failure (no endpoint, no run there, refused join)
    raises UsageError with one line for the caller to report (`swarm agent` prints it, `python -m
    agents` logs it)."""
    name = process_name(Role.AGENT, args.id)
    setup_logging(name)
    # zenoh callback threads and the control loop share the GIL: hand it over quickly, so that a
    # callback decoding a neighbour's message never holds up the loop for a whole 5 ms default slice
    sys.setswitchinterval(float(os.environ.get("SWARM_SWITCH_INTERVAL_S", "0.0002")))
    run_dir = RunDir(Path(args.run_dir)) if args.run_dir else None
    if run_dir is not None:
        run_dir.register(Role.AGENT, args.id)
    if not args.connect and not args.zenoh_config:
        raise UsageError("swarm agent: give --connect ENDPOINT or --zenoh-config FILE")
    try:
        if args.zenoh_config or run_dir is None:  # the file logs in (see the run's agent-client.json5)
            config = BusConfig(mode="client", connect=(args.connect,) if args.connect else (),
                               config_file=args.zenoh_config)
        else:  # on the run's host: the run directory holds the agents' login
            config = login_config(run_dir, access.AGENT, args.connect)
        bus = Bus(config, name=name)
    except BusError as err:
        raise UsageError(f"swarm agent: cannot reach the run: {err} (a run accepts only sessions that log in: "
                         "give --run-dir on its host, or --zenoh-config with its agent-client.json5)") from None
    with bus:
        node = AgentNode(bus, args.run, args.id, args.start, args.goal)
        stop_on_signals(node.stop)
        try:
            node.join()
        except RuntimeError as err:
            raise UsageError(f"swarm agent: {err}") from None
        log.info("drone %d joined run %s (%s clock)", args.id, args.run, node.clock)
        code = run_profiled(name, node.run)
        node.flush_plan()
        if code == ExitCode.OK and node.exit_reason != ControlCommand.SHUTDOWN:
            node.leave()  # a graceful leave (TERM/INT): the world removes the body
        wait_s, step_s, pub_s, step_cpu_s, pub_cpu_s, ticks = node.timing_s
        if ticks:
            log.info("per tick: %.3f ms neighbour tracks, %.3f ms pilot step (%.3f ms CPU), %.3f ms publishing "
                     "(%.3f ms CPU) (%d ticks)", 1e3 * wait_s / ticks, 1e3 * step_s / ticks, 1e3 * step_cpu_s / ticks,
                     1e3 * pub_s / ticks, 1e3 * pub_cpu_s / ticks, ticks)
        if node.pilot is not None:
            counters = node.pilot.controller.mpc.counters
            log.info("solver statuses: %s; %d solves went past max_iter, for %d iterations more; %d with the "
                     "planes soft (inside a neighbour's margin, hard constraints); %d fallbacks braked (the last "
                     "plan crossed the planes); %d stage planes kept a near neighbour's side (planning ahead or "
                     "late)", dict(counters.by_status), counters.extended, counters.extended_iterations,
                     counters.planes_relaxed, counters.brakes, node.pilot.planes.sides_kept)
            if counters.terminal_checked:
                log.info("terminal set: %d solves, %d with the last stage outside it", counters.terminal_checked,
                         counters.terminal_outside)
        log.info("agent %d exits: %s", args.id, node.exit_reason or "stopped")
        return code


if __name__ == "__main__":
    sys.exit(main())
