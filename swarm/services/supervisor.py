"""`swarm up`: spawns the world, recorder, planner and one agent per drone; watches; stops; summarises.

Children run in their own process groups with their output in logs/<name>.log. Readiness comes from
liveliness tokens, never from sleeps. Metrics come from the world's states (ground truth), the
agents' plans and the world's events.
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from swarm.core.choices import ControlCommand, EventKind, ExitCode, HoldReason, Role, StopReason
from swarm.core.records import RUN_WIDE, FaultRecord
from swarm.core.scenario import Scenario, to_toml
from swarm.protocol import access, auth, keys, wire
from swarm.protocol.bus import Bus, BusError, free_tcp_endpoint
from swarm.services.fault_injection import SignalInjector
from swarm.services.metrics import SEPARATION_COLUMNS, RunMetrics
from swarm.services.processes import describe_exit, pid_alive, process_usage, signal_group, spawn  # spawn: `swarm add`
from swarm.services.restarts import HEALTH_PERIOD_S, RESTARTABLE, HealthWatch, Restart, Restarter
from swarm.services.spool import RowSpool
from swarm.services.stopping import LossLedger, StopRule, run_limit_s
from swarm.services.verdict import GoalFigures, KillRecord, Observation, Verdict, WorldReport, judge
from swarm.shell.process import login_config, write_agent_client
from swarm.shell.runtime import RunDir, UsageError, process_name, write_json_atomic

log = logging.getLogger(Role.SUPERVISOR)

GRACE_S = 5.0
WORLD_LOSS_SETTLE_S = 0.05  # an agent's token that vanishes this close to the world's went with the router
WORLD_STATS_WAIT_S = 1.0  # how long shutdown() waits for a world that stopped by itself to write its statistics
WORLD_LOST_FAULT = "world_lost"  # the supervisor's fault kind when the world vanished
# an agent's exit that is no loss: a graceful leave, a refused start, or its world was gone
AGENT_EXITS_NO_LOSS = (ExitCode.OK, ExitCode.USAGE, ExitCode.WORLD_GONE)

# How long the agents may take to join, from their start until the world's first tick (join_timeout_rule_s).
# The agents start at once and share the cores: on this 2-core machine each took 0.66 s of CPU from its
# start to ready (interpreter, imports, QP, session, join, path; 32 joined in 10.8 s), counted as 1 s
# for a slower machine. JOIN_SLACK covers one busy with more than the run. The base is the 60 s the
# world used to wait for any swarm.
JOIN_BASE_S = 60.0
AGENT_START_CPU_S = 1.0
JOIN_SLACK = 3.0
JOIN_TIMEOUT_ENV = "SWARM_JOIN_TIMEOUT_S"  # seconds: overrides the rule (a slower or busier machine)
# the world's own deadline for the join comes this much later than ours (it starts waiting before the
# recorder and planner are up): our failure, which says how many joined, comes first; the world's is
# for a world whose supervisor is gone
WORLD_JOIN_MARGIN_S = 120.0


def join_timeout_rule_s(n_agents: int, cores: int) -> float:
    """How long n_agents started at once on `cores` cores may take to join before the run fails to start."""
    return JOIN_BASE_S + JOIN_SLACK * AGENT_START_CPU_S * n_agents / max(1, cores)


def join_failure(ready: int, connected: int, expected: int, waited_s: float) -> str:
    """The one line of a run whose agents did not all join in time."""
    return (f"only {ready} of {expected} agents joined within {waited_s:.1f} s ({connected} had connected); time "
            f"starts only with all of them: give them longer with {JOIN_TIMEOUT_ENV}=SECONDS, or fly fewer drones")


def _join_timeout_override() -> float | None:
    raw = os.environ.get(JOIN_TIMEOUT_ENV, "").strip()
    if not raw:
        return None
    try:
        seconds = float(raw)
    except ValueError:
        seconds = float("nan")
    if not seconds > 0:
        raise UsageError(f"swarm up: {JOIN_TIMEOUT_ENV}: expected seconds > 0, got {raw!r}")
    return seconds


def new_run_id() -> str:
    return time.strftime("%Y%m%d-%H%M%S") + "-" + secrets.token_hex(2)


@dataclass
class Child:
    """One process the supervisor started: its name, process, log, command line (to restart it) and why it was judged hung."""

    name: str
    popen: subprocess.Popen
    log_path: Path
    required: bool = True
    drone_id: int | None = None  # agents only
    cmd: list[str] = field(default_factory=list)  # to start it again
    hung: str | None = None  # why the health watchdog killed it (swarm.services.restarts.HealthWatch)


@dataclass
class LiveView:
    """What the status table shows; filled from bus callbacks under `lock`."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    tick: int = -1
    sim_time_s: float = 0.0
    positions: dict = field(default_factory=dict)
    modes: dict = field(default_factory=dict)
    solve_ms: dict = field(default_factory=dict)
    status: dict = field(default_factory=dict)
    alive: set = field(default_factory=set)
    events: list = field(default_factory=list)


def agent_command(endpoint: str, run_id: str, drone_id: int, start, goal, run_dir: Path | None) -> list[str]:
    # "--start=X,Y,Z": a negative first coordinate must not look like an option
    cmd = [sys.executable, "-m", "agents", "--connect", endpoint, "--run", run_id, "--id", str(drone_id),
           "--start=" + ",".join(f"{v:.6g}" for v in start), "--goal=" + ",".join(f"{v:.6g}" for v in goal)]
    if run_dir is not None:
        cmd += ["--run-dir", str(run_dir)]
    return cmd


class Supervisor:
    """Starts a run's processes, watches them (liveliness, health, faults, restarts) and writes its summary and states.npz."""

    def __init__(self, scenario: Scenario, run_dir: RunDir, run_id: str, listen: str | None = None,
                 until_done: bool = False, duration_s: float | None = None, viewer_url: str | None = None,
                 status_table=None, join_timeout_s: float | None = None):
        """status_table: None, or a callable taking the supervisor and returning an object with
        refresh() and close() (the command line's live table), driven from watch(). join_timeout_s:
        how long the agents may take to join (None: $SWARM_JOIN_TIMEOUT_S, else the rule for this machine)."""
        self.scenario = scenario
        self.run_dir = run_dir
        self.run_id = run_id
        self.endpoint = listen or free_tcp_endpoint()
        self.until_done = until_done
        self.duration_s = run_limit_s(duration_s if duration_s is not None else scenario.world.duration_s, until_done)
        self._stop_rule = StopRule(until_done, self.duration_s)
        self.viewer_url = viewer_url
        self.status_table = status_table
        if join_timeout_s is None:
            join_timeout_s = _join_timeout_override()
        if join_timeout_s is None:
            join_timeout_s = join_timeout_rule_s(len(scenario.drones), len(os.sched_getaffinity(0)))
        self.join_timeout_s = join_timeout_s
        self._ready: set[int] = set()  # the agents that said they are ready (under view.lock)
        self.children: list[Child] = []
        spool = lambda name, columns: RowSpool(len(columns), run_dir.path / f".{name}.spool")  # noqa: E731
        self.metrics = RunMetrics(safety_radius_m=scenario.mpc.safety_radius_m,
                                  states=spool("states", RunMetrics.STATE_COLUMNS),
                                  plans=spool("plans", RunMetrics.PLAN_COLUMNS),
                                  separation=spool("separation", SEPARATION_COLUMNS))
        for d in scenario.drones:
            self.metrics.set_goal(d.id, d.goal)
        self.view = LiveView()
        self.stop = threading.Event()
        self.stop_reason: StopReason | None = None
        self.failure_reason = ""
        self.interrupted = False  # a Ctrl-C or `swarm down` arrived (set by the command line)
        self.verdict: Verdict | None = None  # summary()'s
        self.faults: list[FaultRecord] = []
        self._losses = LossLedger()  # (under _faults_lock)
        self._faults_lock = threading.Lock()
        self.collisions = 0
        self._service_key = b""  # the run's (RunDir.service_key), once start() made the run directory
        self.forged_states = 0  # states without the world's tag for the run's services: not recorded
        self.forged_events = 0  # world_stopped events not tagged by the world: ignored
        self._metrics_lock = threading.Lock()
        self.bus: Bus | None = None
        self.wall_start = time.monotonic()
        self.world_stopped = threading.Event()
        # the last tick whose states the world published before it stopped by itself: they belong to
        # the run even when they arrive after its world_stopped event (another key, another thread)
        self._world_final_tick = -1
        self._world_lost = False
        self._world_lost_fault: FaultRecord | None = None
        self.restarts: list[dict] = []
        self.injector = SignalInjector(scenario.faults, run_dir)
        self.restarter = Restarter(allowed=lambda: not self.stop.is_set() and not self._world_lost,
                                   spawn=self._respawn, on_restart=self._on_restart, describe_exit=describe_exit,
                                   lock=self._faults_lock)
        self._first_states: tuple[float, float] | None = None  # (wall, sim) of the first and last states seen
        self._last_states: tuple[float, float] | None = None

    # ---- start -------------------------------------------------------------------------------

    def _child(self, name: str, cmd: list[str], required: bool = True) -> Child:
        child = Child(name, spawn(name, cmd, self.run_dir.log_file(name)), self.run_dir.log_file(name), required,
                      cmd=cmd)
        self.children.append(child)
        return child

    def _respawn(self, child: Child, extra_args: list[str]) -> subprocess.Popen:
        return spawn(child.name, child.cmd + extra_args, child.log_path)

    def _on_restart(self, restart: Restart) -> None:
        """A restarted planner or recorder: a fault, a line in `restarts` and an event for everyone."""
        t = round(self.view.sim_time_s, 4)
        with self._faults_lock:
            self.faults.append(FaultRecord.noticed(t, RUN_WIDE, f"{restart.process}_lost", Role.SUPERVISOR,
                                                   restart.detected_wall_unix_s))
            self.restarts.append({"t": t, **asdict(restart)})
        text = f"{restart.process} exited ({restart.exit}); restarted as pid {restart.pid}"
        ev = wire.Event(sim_time_s=max(t, 0.0), tick=max(self.view.tick, 0), kind=EventKind.RESTART, drone_id=-1, text=text)
        try:
            self.bus.put(keys.events(self.run_id), ev.pack())
        except BusError as err:
            log.warning("could not publish the restart event: %s", err)

    def _connect(self, timeout_s: float = 20.0) -> Bus:
        deadline = time.monotonic() + timeout_s
        last_error = None
        while time.monotonic() < deadline:
            world = self.children[0].popen
            if world.poll() is not None:
                raise RuntimeError(f"the world exited at start (status {world.returncode}); see {self.children[0].log_path}")
            try:
                return Bus(login_config(self.run_dir, access.SUPERVISOR, self.endpoint), name=Role.SUPERVISOR)
            except BusError as err:  # the router is not listening yet
                last_error = err
                time.sleep(0.05)
        raise RuntimeError(f"could not connect to the world at {self.endpoint}: {last_error}")

    def _repair_parts(self, first_part: int) -> None:
        """The parts the last recorder left without a footer (it was killed at the end): rewrite each
        so that it verifies. (A restarted recorder repairs its predecessor's parts itself, before it
        writes its own.)"""
        from swarm.recording.reader import repair_parts  # rerun: only when needed

        for path, repaired, text in repair_parts(self.run_dir.recording_part, first_part):
            (log.info if repaired else log.warning)("recording part %s: %s", path.name, text.strip()[-300:])

    def agents_up(self) -> int:
        """How many agents of the run hold their liveliness token now."""
        prefix = keys.alive_role(self.run_id, Role.AGENT)[:-1]
        with self.view.lock:
            return sum(key.startswith(prefix) for key in self.view.alive)

    def _wait_alive(self, role: str, drone_id: int | None = None, timeout_s: float = 30.0) -> None:
        key = keys.alive(self.run_id, role, drone_id)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.view.lock:
                if key in self.view.alive:
                    return
            for child in self.children:
                if child.required and child.popen.poll() is not None:
                    raise RuntimeError(f"{child.name} exited at start (status {child.popen.returncode}); "
                                       f"see {child.log_path}")
            time.sleep(0.02)
        raise RuntimeError(f"{process_name(role, drone_id)} did not come up within {timeout_s:.0f} s")

    def start(self) -> None:
        rd = self.run_dir.create()
        self._service_key = rd.service_key()
        rd.scenario.write_text(to_toml(self.scenario))
        rd.register(Role.SUPERVISOR)
        common = ["--run-dir", str(rd.path), "--run-id", self.run_id]
        self._child(Role.WORLD, [sys.executable, "-m", Role.WORLD, *common, "--listen", self.endpoint,
                              "--wait-for", str(len(self.scenario.drones)),
                              "--join-timeout-s", f"{self.join_timeout_s + WORLD_JOIN_MARGIN_S:g}"])
        self.bus = self._connect()
        self._subscribe()
        self._wait_alive(Role.WORLD)
        # run.json says "this run can be joined": written once the world's router is up
        write_agent_client(rd, self.endpoint)
        rd.write_info(run_id=self.run_id, endpoint=self.endpoint, supervisor_pid=os.getpid(),
                      scenario=self.scenario.name, clock=self.scenario.world.clock, started_unix_s=time.time())
        recorder = [sys.executable, "-m", "swarm.services.recorder", *common, "--connect", self.endpoint]
        if self.viewer_url:
            recorder += ["--viewer-url", self.viewer_url]
        self._child(Role.RECORDER, recorder)
        self._child(Role.PLANNER, [sys.executable, "-m", "swarm.services.planner", *common, "--connect", self.endpoint])
        self._wait_alive(Role.RECORDER)
        self._wait_alive(Role.PLANNER)
        for d in self.scenario.drones:
            child = self._child(process_name(Role.AGENT, d.id),
                                agent_command(self.endpoint, self.run_id, d.id, d.start, d.goal, rd.path))
            child.drone_id = d.id
            self._watch_exit(child)
        for child in self.children:  # from now on: a start-up failure of theirs fails the run instead
            if child.name in RESTARTABLE:
                self.restarter.watch(child)
        watch = HealthWatch([c for c in self.children if c.name in RESTARTABLE], self._answers_health,
                            lambda child: child.popen.kill(), self.stop)
        threading.Thread(target=watch.run, name="health-watch", daemon=True).start()
        self.wall_start = time.monotonic()

    # ---- bus callbacks -------------------------------------------------------------------------

    def _subscribe(self) -> None:
        bus, run = self.bus, self.run_id
        bus.subscribe_attached(keys.states(run), self._on_states)
        bus.subscribe(keys.all_plans(run), self._on_plan)
        bus.subscribe_attached(keys.events(run), self._on_event)
        bus.watch_alive(keys.alive_all(run), self._on_alive)

    def _on_states(self, _key: str, payload: bytes, attachment: bytes | None = None) -> None:
        try:
            msg = wire.DroneStates.unpack(payload)
        except wire.WireError:
            return
        if not auth.verify_row(self._service_key, payload, attachment, len(msg.ids)):
            self.forged_states += 1  # not the world's: not in the run's record
            return
        now = time.monotonic()
        if self._first_states is None:
            self._first_states = (now, msg.sim_time_s)
        self._last_states = (now, msg.sim_time_s)
        if self.stop.is_set() and msg.tick > self._world_final_tick:
            return  # the run is judged as it was when it stopped, not as its drones wind down after
        with self._metrics_lock:
            self.metrics.add_states(msg.tick, msg.sim_time_s, msg.ids, msg.position_m, msg.velocity_mps, msg.mode)
            done = self.until_done and self.metrics.all_at_goal(self._expected_ids(msg.ids))
        if self.injector.pending and not self.stop.is_set():
            self._inject(msg.sim_time_s, msg.tick)
        with self.view.lock:
            self.view.tick, self.view.sim_time_s = msg.tick, msg.sim_time_s
            self.view.positions = {int(i): msg.position_m[r].copy() for r, i in enumerate(msg.ids)}
            self.view.modes = {int(i): int(msg.mode[r]) for r, i in enumerate(msg.ids)}
        reason = self._stop_rule.observe(msg.sim_time_s, done)
        if reason is StopReason.DURATION:
            self.failure_reason = self._stop_rule.failure_at_limit() or self.failure_reason
        if reason is not None:
            self.finish(reason)

    def _inject(self, sim_time_s: float, tick: int) -> None:
        """The scenario's kill / stop / resume faults due by now: signal the agents, tell everybody."""
        for record in self.injector.on_sim_time(sim_time_s):
            text = f"injected {record['kind']}: SIG{record['signal'][3:]} to agent {record['id']}" + \
                ("" if record["sent"] else " (no live agent)")
            ev = wire.Event(sim_time_s=sim_time_s, tick=tick, kind=EventKind.FAULT_INJECTED, drone_id=record["id"], text=text)
            try:
                self.bus.put(keys.events(self.run_id), ev.pack())
            except BusError as err:
                log.warning("could not publish %s: %s", text, err)

    def _expected_ids(self, ids) -> list[int]:
        return sorted(set(int(i) for i in ids) | {d.id for d in self.scenario.drones})

    def _on_plan(self, _key: str, payload: bytes) -> None:
        try:
            plan = wire.Plan.unpack(payload)
        except wire.WireError:
            return
        ok = not plan.fallback
        with self.view.lock:
            self.view.solve_ms[plan.drone_id] = plan.solve_ms
            self.view.status[plan.drone_id] = plan.status if ok else f"{plan.fallback}:{plan.status}"
        # stage 0 of the prediction is the measured position the plan was made from (with a command
        # delay: the position predicted for the tick it is flown): the tracking error of that very
        # tick, whatever order the messages arrive in
        tracking = None
        if len(plan.reference_m):
            tracking = float(np.linalg.norm(plan.positions_m[0] - plan.reference_m[0]))
        with self._metrics_lock:
            # the ticks answered since the agent's previous plan, then this one
            for tick, (solve_ms, row_ok, row_tracking, slack_max, lead, coasted) in zip(plan.earlier_ticks,
                                                                                        plan.earlier_stats):
                self.metrics.add_plan(plan.drone_id, float(solve_ms), bool(row_ok), not row_ok, plan.goal_m,
                                      None if row_tracking < 0 else float(row_tracking), float(slack_max),
                                      tick=int(tick), lead_ticks=int(lead), coasted=bool(coasted))
            self.metrics.add_plan(plan.drone_id, plan.solve_ms, ok, not ok, plan.goal_m, tracking,
                                  float(plan.slack_m.max()) if len(plan.slack_m) else 0.0, tick=plan.tick,
                                  lead_ticks=plan.lead_ticks, coasted=plan.coasted, lateness_s=plan.lateness_s)

    def _on_event(self, _key: str, payload: bytes, attachment: bytes | None = None) -> None:
        try:
            ev = wire.Event.unpack(payload)
        except wire.WireError:
            return
        if ev.kind == EventKind.WORLD_STOPPED and not auth.verify(self._service_key, payload, attachment):
            # anyone may put events (agents put theirs): only the world's, tagged with the run's key, stop the run
            self.forged_events += 1
            if self.forged_events == 1:
                log.warning("ignored a world_stopped event without the run's tag: %s", ev.text[:80])
            return
        with self.view.lock:
            self.view.events.append(f"t={ev.sim_time_s:6.2f}s {ev.kind}: {ev.text}")
            if ev.kind == EventKind.READY and ev.drone_id >= 0:
                self._ready.add(ev.drone_id)
            del self.view.events[:-6]
        if ev.kind == EventKind.COLLISION:
            self.collisions += 1
        if ev.kind in (EventKind.JOIN, EventKind.REJOIN) and ev.drone_id >= 0:
            self._goal_from_roster(ev.drone_id)
        if ev.kind in (EventKind.LEAVE, EventKind.JOIN, EventKind.REJOIN) and ev.drone_id >= 0:
            with self._faults_lock:  # a leave is no loss; after a (re)join a loss counts again
                (self._losses.left if ev.kind == EventKind.LEAVE else self._losses.joined)(ev.drone_id)
        if ev.kind == EventKind.WORLD_STOPPED:
            # why it stopped is in its statistics (world_stats.json): the verdict reads it from there
            if not self.stop.is_set():
                self._world_final_tick = ev.tick - 1  # it stops after stepping: tick `ev.tick` was not published
            self.world_stopped.set()
            self.finish(StopReason.WORLD_STOPPED)

    def _answers_health(self, role: str) -> bool:
        try:
            return bool(self.bus.query(keys.health(self.run_id, role), b"", timeout_s=HEALTH_PERIOD_S))
        except BusError:
            return False

    def _goal_from_roster(self, drone_id: int) -> None:
        """The goal the drone's (re)join named (the world's drones.json): a drone's goal even when it
        sends no plan (an outside program need not); its plans' goals update it."""
        try:
            roster = json.loads(self.run_dir.roster.read_text())
            goal = next(d["goal_m"] for d in roster if d.get("id") == drone_id)
        except (OSError, ValueError, KeyError, TypeError, StopIteration):
            return
        self.metrics.set_goal(drone_id, goal)

    def _on_alive(self, key: str, alive: bool) -> None:
        with self.view.lock:
            (self.view.alive.add if alive else self.view.alive.discard)(key)
        if alive:
            return
        try:
            role, drone_id = keys.parse_alive(key)
        except ValueError:
            return
        if self.stop.is_set():
            return
        # the world hosts the router: when it dies every token vanishes at once, in any order
        if role == Role.WORLD or not self.bus.connected_routers():
            self._on_world_lost()
        elif role == Role.AGENT:
            # judged a moment later: when the world (the router) dies, the agents' tokens may vanish
            # before its own does, and that is no loss of theirs
            lost_unix_s = time.time()
            timer = threading.Timer(WORLD_LOSS_SETTLE_S, self._agent_lost, (drone_id, "liveliness lost", lost_unix_s))
            timer.daemon = True
            timer.start()

    def _on_world_lost(self) -> None:
        """Judged in summary(): a world that stopped by itself at the duration is no failure (its token
        may vanish before its world_stopped event arrives)."""
        with self._faults_lock:
            if self._world_lost:
                return
            self._world_lost = True
            self._world_lost_fault = FaultRecord.noticed(self.view.sim_time_s, RUN_WIDE, WORLD_LOST_FAULT, Role.SUPERVISOR,
                                                         time.time())
        self.finish(StopReason.WORLD_LOST)

    def _watch_exit(self, child: Child) -> None:
        """Notice an agent child's exit the moment it happens (a blocking wait in a thread): sooner
        than its liveliness token's loss, which has to travel through the router first."""

        def wait() -> None:
            code = child.popen.wait()
            if code in AGENT_EXITS_NO_LOSS:
                with self._faults_lock:
                    self._losses.left(child.drone_id)
                return
            self._agent_lost(child.drone_id, f"process exited with status {code}")

        threading.Thread(target=wait, name=f"wait-{child.name}", daemon=True).start()

    def _agent_lost(self, drone_id: int, how: str, detected_unix_s: float | None = None) -> None:
        """Record the loss of a drone's agent once, however it was noticed first."""
        detected_unix_s = time.time() if detected_unix_s is None else detected_unix_s
        with self._faults_lock:
            if not self._losses.lost(drone_id, stopping=self.stop.is_set() or self._world_lost):
                return
            # the latency is worked out in summary(): `swarm kill` writes its record after the signal,
            # which may well be after we noticed
            self.faults.append(FaultRecord.noticed(self.view.sim_time_s, drone_id, HoldReason.AGENT_LOST, Role.SUPERVISOR,
                                                   detected_unix_s))
        log.info("agent of drone %d lost (%s)", drone_id, how)

    def _kills(self) -> list[KillRecord]:
        """When `swarm kill` (or a scenario fault) signalled which agent (kills.jsonl): the starts of the
        detection latencies."""
        try:
            return KillRecord.parse_lines((self.run_dir.path / "kills.jsonl").read_text().splitlines())
        except OSError:
            return []

    def finish(self, reason: StopReason | str) -> None:
        """Stop the run for this reason (the first one given counts)."""
        if not self.stop.is_set():
            self.stop_reason = StopReason(reason)
            self.stop.set()

    # ---- watch / stop ----------------------------------------------------------------------------

    def watch(self) -> None:
        """Until done, duration, Ctrl-C, `swarm down` or the loss of a required process."""
        table = self.status_table(self) if self.status_table is not None else None
        try:
            while not self.stop.wait(0.1):
                for child in self.children:
                    code = child.popen.poll()
                    if code is None:
                        continue
                    if child.name == Role.WORLD:
                        if self._check_world_exit():
                            self._on_world_lost()
                        self.finish(StopReason.WORLD_EXITED)
                    elif child.name.startswith(Role.AGENT) and code == ExitCode.USAGE and child.required:
                        child.required = False  # refused or misconfigured at start: nothing will fly it
                        self.failure_reason = f"{child.name} could not start (status {code}); see {child.log_path}"
                        self.finish(StopReason.AGENT_START_FAILED)
                self._check_join()
                if table:
                    table.refresh()
        finally:
            if table:
                table.close()

    def _check_join(self) -> None:
        """Until time starts (the world's first states): the run fails to start when an agent exited
        before it joined, or the agents have not all joined within join_timeout_s. Never a partial swarm."""
        if self._first_states is not None or self.stop.is_set():
            return
        with self.view.lock:
            ready = set(self._ready)
        for child in self.children:
            code = child.popen.poll()
            if child.drone_id is not None and child.drone_id not in ready and code not in (None, ExitCode.USAGE):
                self.failure_reason = (f"{child.name} exited before time started ({describe_exit(code)}); "
                                       f"see {child.log_path}")
                self.finish(StopReason.STARTUP_FAILED)
                return
        waited_s = time.monotonic() - self.wall_start
        if waited_s >= self.join_timeout_s:
            expected = {d.id for d in self.scenario.drones}
            self.failure_reason = join_failure(len(ready & expected), self.agents_up(), len(expected), waited_s)
            self.finish(StopReason.STARTUP_FAILED)

    def process_usage(self) -> dict[str, dict]:
        """CPU seconds and peak RSS (MB) of each child still running, read from /proc (Linux)."""
        return process_usage((child.name, child.popen.pid) for child in self.children)

    def shutdown(self) -> None:
        world_died = self._check_world_exit()
        if self.stop_reason == StopReason.WORLD_STOPPED:
            self._await_world_stats()
        if self.bus is not None:
            try:
                payload = wire.Control(command=ControlCommand.SHUTDOWN, reason=str(self.stop_reason or "")).pack()
                self.bus.put(keys.control(self.run_id), payload, attachment=auth.tag(self._service_key, payload))
            except BusError as err:  # the bus may already be gone with the world; we still stop children
                log.warning("could not send shutdown: %s", err)
        if world_died:  # its router is gone with it: nobody hears the shutdown message
            for child in self.children:  # (agents notice the world's loss themselves)
                if child.drone_id is None and child.popen.poll() is None:
                    signal_group(child.popen.pid, signal.SIGTERM)
        self._reap(GRACE_S)
        recorder = next((c for c in self.children if c.name == Role.RECORDER), None)
        if recorder is not None and recorder.popen.returncode not in (ExitCode.OK, None):  # it had to be killed
            self._repair_parts(self.restarter.counts.get(Role.RECORDER, 0))
        for proc in self._stray_processes():
            signal_group(proc, signal.SIGTERM)
        if self.bus is not None:
            self.bus.close()

    def _await_world_stats(self, timeout_s: float = WORLD_STATS_WAIT_S) -> None:
        """The world stopped by itself and is writing its statistics, whose stop reason the verdict takes:
        our shutdown message must not reach it first (the world takes that message's reason for its own).
        And for the states it published last, which may come after its world_stopped event."""
        world = next((c for c in self.children if c.name == Role.WORLD), None)
        deadline = time.monotonic() + timeout_s
        while (world is not None and world.popen.poll() is None and not self.run_dir.world_stats.exists()
               and time.monotonic() < deadline):
            time.sleep(0.005)
        while self.metrics.last_tick < self._world_final_tick and time.monotonic() < deadline:
            time.sleep(0.005)  # its last states, still on their way

    def _check_world_exit(self) -> bool:
        """Before we stop anything: did the world process die by itself? Then that is the run's failure."""
        world = next((c for c in self.children if c.name == Role.WORLD), None)
        if world is None:
            return False
        try:  # its socket closes while it exits: lost on the bus a moment before it is gone as a process
            code = world.popen.wait(timeout=1.0) if self._world_lost else world.popen.poll()
        except subprocess.TimeoutExpired:
            code = None
        if code is None or code == ExitCode.OK:  # it stopped and wrote its statistics; summary() judges them
            return False
        self.failure_reason = f"the world process died ({describe_exit(code)}); see {world.log_path}"
        return True

    def _reap(self, grace_s: float) -> None:
        deadline = time.monotonic() + grace_s
        order = [c for c in self.children if c.name.startswith(Role.AGENT)] + \
                [c for c in self.children if c.name in (Role.PLANNER, Role.RECORDER)] + \
                [c for c in self.children if c.name == Role.WORLD]
        for child in order:
            remaining = max(0.1, deadline - time.monotonic())
            try:
                child.popen.wait(timeout=remaining)
            except subprocess.TimeoutExpired:
                signal_group(child.popen.pid, signal.SIGTERM)
        for child in order:
            try:
                child.popen.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                signal_group(child.popen.pid, signal.SIGKILL)
                child.popen.wait(timeout=2.0)

    def _stray_processes(self) -> list[int]:
        """Processes of this run not started by us (e.g. `swarm add`) that are still running."""
        mine = {c.popen.pid for c in self.children} | {os.getpid()}
        return [p["pid"] for p in self.run_dir.processes() if p.get("pid") not in mine and pid_alive(p.get("pid"))]

    # ---- summary ---------------------------------------------------------------------------------

    def _observation(self) -> Observation:
        """What we saw of the run, for the verdict."""
        with self._faults_lock:
            faults, world_lost, world_lost_fault = tuple(self.faults), self._world_lost, self._world_lost_fault
        return Observation(stop_reason=self.stop_reason, failure_reason=self.failure_reason, world_lost=world_lost,
                           world_lost_fault=world_lost_fault,
                           open_ended=not (self.until_done or self.duration_s is not None),
                           interrupted=self.interrupted, faults=faults, kills=tuple(self._kills()))

    def summary(self) -> dict:
        """The run's summary.json (its verdict in `self.verdict`)."""
        wall = time.monotonic() - self.wall_start
        world, report = {}, None
        try:
            world = json.loads(self.run_dir.world_stats.read_text())
            report = WorldReport.from_stats(world)
        except (OSError, ValueError):
            pass  # the verdict says so
        with self._metrics_lock:
            m = self.metrics.summary()
        self.verdict = verdict = judge(report, GoalFigures.from_summary(m), self._observation())
        sim_time = world.get("sim_time_s", self.metrics.sim_time_s)
        collisions = world.get("contacts", [])
        rtf = None
        if self._first_states and self._last_states and self._last_states[0] > self._first_states[0]:
            # over the ticking only: start-up (imports, joins) and shutdown are not simulation speed
            rtf = (self._last_states[1] - self._first_states[1]) / (self._last_states[0] - self._first_states[0])
        return {
            "run_id": self.run_id,
            "scenario": self.scenario.name,
            "drones": len(m["reached_goal"]),
            "clock": self.scenario.world.clock,
            "sim_time_s": round(sim_time, 4),
            "wall_time_s": round(wall, 3),
            "real_time_factor": None if rtf is None else round(rtf, 3),
            "startup_s": None if self._first_states is None else round(self._first_states[0] - self.wall_start, 3),
            "success": verdict.success,
            "reason": verdict.reason,
            "collisions": len(collisions),
            "contacts": collisions,
            **{k: m[k] for k in ("min_separation_m", "min_separation_pair", "separation_breaches", "reached_goal",
                                 "time_to_goal_s", "path_length_m", "final_position_m", "tracking_error_m", "slack_max_m",
                                 "planned_ahead_ticks", "solve_ms", "qp_failures",
                                 "fallbacks", "plans", "coasted_ticks", "lateness_planned_s")},
            "deadline_misses": world.get("deadline_misses"),
            "too_late_commands": world.get("too_late_commands"),
            "watchdog_trips": world.get("watchdog_trips", 0),
            "speed": world.get("speed"),  # realtime: the speed flown (world.pace); None for the stepped clocks
            "faults": verdict.faults,
            "rejected_messages": world.get("rejected_messages", {}),
            "losses": world.get("losses", {}),
            "injected_faults": self.injector.sent,
            "recording": [str(p) for p in self.run_dir.recording_parts()] or [str(self.run_dir.recording)],
            "restarts": self.restarts,
        }

    def write_summary(self) -> dict:
        summary = self.summary()
        write_json_atomic(self.run_dir.summary, summary)
        with self._metrics_lock:
            table = self.metrics.state_table()
            plans = self.metrics.plan_table()
            separation = self.metrics.separation_table()
        np.savez_compressed(self.run_dir.path / "states.npz", states=table, columns=np.array(RunMetrics.STATE_COLUMNS),
                            separation=separation, plans=plans, plan_columns=np.array(RunMetrics.PLAN_COLUMNS))
        for spool in (self.metrics.states, self.metrics.plans, self.metrics.separation):
            spool.discard_file()
        return summary

