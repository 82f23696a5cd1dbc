"""Failure behaviour with real processes: agent crash and hang, world crash, garbage on every key,
Ctrl-C, infeasible QPs. Each test starts `swarm up`, injects the fault from outside (signals, a Bus
client of its own) and checks detection times, hover-hold, recovery and the run directory."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from swarm.core.attitude import setpoint_limits
from swarm.core.choices import ExitCode
from swarm.core.scenario import DroneSpec, load_scenario
from swarm.protocol import access, auth, keys, wire
from swarm.protocol.bus import Bus, BusConfig
from swarm.recording.reader import read_component, verify
from swarm.services.recorder import RECORDER_NICENESS
from swarm.shell.runtime import RunDir
from tests.helpers import Table, load_states, load_summary, run_login, scenario_file, wait_until
from tests.system.processes import swarm_cmd

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

HOLD = int(wire.DroneMode.HOVER_HOLD)
FLOWN = int(wire.DroneMode.FLOWN)


class RunWatch:
    """A Bus client on a running swarm: the states and events it saw, and helpers to wait on them."""

    def __init__(self, run_dir: Path, timeout_s: float = 30.0):
        self.run_dir = run_dir
        self.info = wait_until(lambda: _read_json(run_dir / "run.json"), timeout_s, "run.json")
        self.run_id = self.info["run_id"]
        self.bus = Bus(run_login(run_dir), name="test-watch")  # the owner's: it sends garbage on every key
        self.lock = threading.Lock()
        self.states: list[wire.DroneStates] = []
        self.events: list[tuple[float, wire.Event]] = []
        self.bus.subscribe(keys.states(self.run_id), self._on_states)
        self.bus.subscribe(keys.events(self.run_id), self._on_event)

    def _on_states(self, _key, payload):
        try:
            msg = wire.DroneStates.unpack(payload)
        except wire.WireError:
            return  # the garbage test publishes its own junk on this key
        with self.lock:
            self.states.append(msg)

    def _on_event(self, _key, payload):
        try:
            ev = wire.Event.unpack(payload)
        except wire.WireError:
            return  # the garbage test publishes its own junk on this key
        with self.lock:
            self.events.append((time.time(), ev))

    def tick(self) -> int:
        with self.lock:
            return self.states[-1].tick if self.states else -1

    def wait_tick(self, tick: int, timeout_s: float = 60.0) -> None:
        wait_until(lambda: self.tick() >= tick, timeout_s, f"tick {tick}")

    def event(self, kind: str, drone_id: int | None = None, after_unix_s: float = 0.0):
        with self.lock:
            return next((ev for t, ev in self.events if ev.kind == kind and t >= after_unix_s
                         and (drone_id is None or ev.drone_id == drone_id)), None)

    def wait_event(self, kind: str, drone_id: int | None = None, after_unix_s: float = 0.0,
                   timeout_s: float = 10.0) -> wire.Event:
        return wait_until(lambda: self.event(kind, drone_id, after_unix_s), timeout_s, f"event {kind} of {drone_id}")

    def close(self) -> None:
        self.bus.close()


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def swarm(tmp_path: Path, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(swarm_cmd(*args), cwd=tmp_path, capture_output=True, text=True, timeout=timeout_s)


def faults_of(summary: dict, kind: str, drone_id: int) -> list[dict]:
    return [f for f in summary["faults"] if f["kind"] == kind and f["id"] == drone_id]


def after(rows: Table, t_s: float) -> Table:
    """The rows (of one drone, from states.npz) later than sim time t_s."""
    return rows.where(rows.column("sim_time_s") > t_s)


def _long_swap(scenario_variant, duration_s: float, max_speed_mps: float = 0.5) -> Path:
    """Four drones swapping across a 1.5 m circle at 0.5 m/s (some 7 s of flight): a run quick enough to end
    before a watcher has seen its first ticks cannot be faulted mid-flight."""
    drones = [DroneSpec(i, (1.5 * c, 1.5 * s, 1.0), (-1.5 * c, -1.5 * s, 1.0))
              for i, (c, s) in enumerate([(1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0)])]
    return scenario_variant("swap4-faults", name="long-swap4", drones=drones, duration_s=duration_s,
                            max_speed_mps=max_speed_mps)


def test_a_crashed_agent_is_held_at_once_and_a_new_agent_takes_the_drone_back(swarm_run, scenario_variant, tmp_path):
    run_dir = tmp_path / "run"
    # until done: the run cannot end before the new agent has flown drone 1 to its goal. At 0.2 m/s the
    # flight lasts some 15 s: at 0.5 m/s a lockstep run at RTF 5 flew it all in the second that
    # `swarm kill` takes to start
    proc = swarm_run("--scenario", str(_long_swap(scenario_variant, 120.0, max_speed_mps=0.2)), "--until-done",
                     "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(15)  # ~0.6 s into the flight: drone 1 is on its way across
        killed = swarm(tmp_path, "kill", "--run", str(run_dir), "1", "--signal", "KILL")
        assert killed.returncode == 0, killed.stderr
        kill_unix = time.time()
        watch.wait_event("agent_lost", 1)
        held = wait_until(lambda: next((s for s in reversed(watch.states) if 1 in s and s.mode[s.index_of(1)] == HOLD),
                                       None), 5, "drone 1 held")
        position = held.position_m[held.index_of(1)]
        goal = _antipode(run_dir, 1)
        added = swarm(tmp_path, "add", "--run", str(run_dir), "--id", "1",
                      "--start=" + ",".join(f"{v:.4f}" for v in position), "--goal=" + goal)
        assert added.returncode == 0, added.stdout + added.stderr
        watch.wait_event("rejoin", 1, after_unix_s=kill_unix)
    finally:
        watch.close()
    assert proc.wait(60) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    for source in ("world", "supervisor"):
        lost = [f for f in faults_of(s, "agent_lost", 1) if f["source"] == source]
        assert len(lost) == 1 and lost[0]["detected_after_s"] is not None, s["faults"]
        assert 0 <= lost[0]["detected_after_s"] < 0.05, lost
    drone_1 = load_states(run_dir).rows_of(1)
    lost_t = faults_of(s, "agent_lost", 1)[0]["t"]
    since_lost = after(drone_1, lost_t + 0.1)
    held = since_lost.column("mode") == HOLD
    assert held.any(), "the world never held drone 1"
    first_hold_t = since_lost.column("sim_time_s")[np.argmax(held)]
    assert (after(since_lost, first_hold_t).column("mode") == FLOWN).any(), "the new agent never flew drone 1"
    assert drone_1.column("mode")[-1] == FLOWN
    assert s["collisions"] == 0 and s["contacts"] == [], s["contacts"]
    assert s["reached_goal"]["1"] is True, s["reached_goal"]


def _antipode(run_dir: Path, drone_id: int) -> str:
    from swarm.core.scenario import load_scenario

    goal = load_scenario(str(run_dir / "scenario.toml")).drone(drone_id).goal
    return ",".join(f"{v:.6f}" for v in goal)


def test_a_hung_agent_is_held_within_half_a_second_and_takes_its_drone_back_when_resumed(swarm_run, scenario_variant,
                                                                                         tmp_path):
    run_dir = tmp_path / "run"
    # at 0.2 m/s, as in the crash test: a lockstep run can be home in the second `swarm kill` takes to start
    proc = swarm_run("--scenario", str(_long_swap(scenario_variant, 120.0, max_speed_mps=0.2)), "--until-done",
                     "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(30)
        _signal_agent(run_dir, 2, signal.SIGSTOP)  # at once: `swarm kill` can take seconds to start on a loaded machine
        watch.wait_event("agent_silent", 2, timeout_s=5)
        tick_held = watch.tick()
        watch.wait_tick(tick_held + 48)  # the others fly on for a second without waiting for it
        _signal_agent(run_dir, 2, signal.SIGCONT)
        watch.wait_event("resume", 2, timeout_s=5)
        with watch.lock:
            held = [s for s in watch.states if 2 in s and s.mode[s.index_of(2)] == HOLD]
        assert len(held) >= 40
        # a held drone is nobody's cooperative neighbour: its trajectory is not relayed
        assert all(s.trajectory_tick[s.index_of(2)] == -1 for s in held)
    finally:
        watch.close()
    assert proc.wait(60) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    silent = faults_of(s, "agent_silent", 2)
    assert silent and silent[0]["source"] == "world", s["faults"]
    assert 0.2 < silent[0]["detected_after_s"] < 0.5, silent
    # (a resumed agent first answers the states that waited for it, stale ones: it may fall silent once
    # more before it is up to date)
    resume = faults_of(s, "resume", 2)
    assert len(resume) == len(silent) <= 2 and 0 <= resume[0]["detected_after_s"] < 0.2, resume
    assert s["success"] is True and s["collisions"] == 0, s["reason"]
    modes = load_states(run_dir).rows_of(2).column("mode")
    assert (modes == HOLD).sum() >= 40 and modes[-1] == FLOWN


def test_an_agent_stopped_for_longer_than_zenoh_s_lease_is_held_as_silent_not_lost_and_resumes(swarm_run, scenario_variant,
                                                                                                  tmp_path):
    """zenoh drops a link silent for 10 s by default, and its liveliness tokens with it: a stopped agent
    would count as lost. The agents' lease is AGENT_LEASE_S, so the world's own rule judges them."""
    run_dir = tmp_path / "run"
    # lockstep and slow: the others fly on while it is stopped, and are not home before it resumes
    proc = swarm_run("--scenario", str(_long_swap(scenario_variant, 300.0, max_speed_mps=0.1)), "--until-done",
                     "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(30)
        _signal_agent(run_dir, 2, signal.SIGSTOP)
        watch.wait_event("agent_silent", 2, timeout_s=5)
        time.sleep(12.0)  # past zenoh's default lease
        _signal_agent(run_dir, 2, signal.SIGCONT)
        watch.wait_event("resume", 2, timeout_s=5)
    finally:
        watch.close()
    assert proc.wait(120) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert faults_of(s, "agent_lost", 2) == [] and 1 <= len(faults_of(s, "agent_silent", 2)) <= 2, s["faults"]
    assert s["success"] is True and s["collisions"] == 0, s["reason"]


def _signal_agent(run_dir: Path, drone_id: int, sig: signal.Signals) -> None:
    """What `swarm kill` does (the signal, and its time in kills.jsonl for the detection latencies), at once."""
    pid = _pid_of(run_dir, f"agent-{drone_id}")
    RunDir(run_dir).record_signal(drone_id, sig.name[3:], pid, time.time(), source="test")
    os.kill(pid, sig)


def load_states_separation(run_dir: Path) -> np.ndarray:
    """states.npz `separation`: (ticks, 2) sim time [s], closest pair's distance [m]."""
    with np.load(run_dir / "states.npz") as npz:
        return np.asarray(npz["separation"])


def _pid_of(run_dir: Path, name: str) -> int:
    return json.loads((run_dir / "procs" / f"{name}.json").read_text())["pid"]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().rsplit(")", 1)[1].split()[0] != "Z"  # a zombie is dead
    except (OSError, IndexError):
        return False


def _log_time_unix(line: str) -> float:
    """The wall time at the start of a log line ("2026-12-14 03:21:41,123 ...")."""
    stamp, millis = line[:23].split(",")
    return time.mktime(time.strptime(stamp, "%Y-%m-%d %H:%M:%S")) + int(millis) / 1000.0


def test_a_world_crash_stops_every_agent_at_once_and_the_run_fails_clearly(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "4", "--until-done", "--duration", "40", "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(30)
        agents = {i: _pid_of(run_dir, f"agent-{i}") for i in range(4)}
        killed_unix = time.time()
        os.kill(_pid_of(run_dir, "world"), signal.SIGKILL)
    finally:
        watch.close()
    proc.wait(30, expect=ExitCode.FAILURE)
    out = proc.output()
    assert "the world process died" in out, out[-2000:]
    for drone_id, pid in agents.items():
        assert not _alive(pid)
        lines = (run_dir / "logs" / f"agent-{drone_id}.log").read_text().splitlines()
        gone = [line for line in lines if "world is gone" in line]
        assert gone, lines[-5:]
        assert _log_time_unix(gone[0]) - killed_unix < 0.5, gone[0]
    s = load_summary(run_dir)
    assert s["success"] is False and "world" in s["reason"], s["reason"]
    assert [f["kind"] for f in s["faults"]] == ["world_lost"], s["faults"]  # the agents were not lost
    ok, text = verify(run_dir / "recording.rrd")
    assert ok, text
    for log_file in (run_dir / "logs").glob("*.log"):
        log_file.read_text(encoding="utf-8")  # complete lines of text, whoever died


# The router passes a session's messages on one kind of key no faster than swarm.protocol.access allows,
# timed at their arrival; these tests send theirs one by one well within it (a loaded machine can
# deliver two at once), so every one of them reaches the processes.
PACE_PUT_S = 10.0 / min(access.INGRESS_RATE_PER_S[k] for k in ("command", "plan", "events"))
PACE_QUERY_S = 1.5 / access.INGRESS_RATE_PER_S["join"]


def _garbage(good: bytes) -> list[bytes]:
    """Bad variants of a well-formed message: random bytes, wrong types, NaN, huge arrays, unknown
    schema versions, a missing field, the wrong type tag."""
    body = wire.raw_unpack(good)
    rng = np.random.default_rng(7)
    variants = [rng.bytes(n) for n in (1, 17, 256)] + [wire.raw_pack(x) for x in ([1, 2, 3], 42, "states", None)]
    variants.append(wire.raw_pack({**body, "v": 99}))
    variants.append(wire.raw_pack({k: v for k, v in body.items() if k != "v"}))
    variants.append(wire.raw_pack({**body, "type": "no_such_type"}))
    for name, value in body.items():
        if name in ("v", "type"):
            continue
        variants.append(wire.raw_pack({**body, name: {"nested": [value]}}))  # wrong type
        variants.append(wire.raw_pack({k: v for k, v in body.items() if k != name}))  # missing
        if isinstance(value, dict) and value.get("dtype") == "<f8" and value["shape"]:
            nan = np.full(value["shape"], np.nan).tobytes()
            variants.append(wire.raw_pack({**body, name: {**value, "data": nan}}))
            huge = [10**7] + value["shape"][1:]
            variants.append(wire.raw_pack({**body, name: {**value, "shape": huge}}))
        elif isinstance(value, float):
            variants.append(wire.raw_pack({**body, name: float("nan")}))
    variants.append(b"\x00" * (wire.MAX_MESSAGE_BYTES + 1))
    return [v for v in variants if not _decodes(v)]  # (a missing optional field is no garbage)


def _decodes(payload: bytes) -> bool:
    try:
        wire.decode(payload)
    except wire.WireError:
        return False
    return True


def _samples(run_id: str) -> dict[str, bytes]:
    """One well-formed message per key the processes listen on (the garbage is made from them)."""
    zeros3 = np.zeros((1, 3))
    states = wire.DroneStates(tick=1, sim_time_s=0.1, ids=np.array([0], np.int32), position_m=zeros3,
                              quaternion_xyzw=np.array([[0.0, 0.0, 0.0, 1.0]]), euler_rad=zeros3,
                              velocity_mps=zeros3, body_rates_radps=zeros3, mode=np.array([0], np.int32))
    command = wire.MotorCommand(drone_id=0, tick=1, rpm=np.full(4, 14000.0), seq=1, trajectory_m=np.zeros((21, 3)))
    plan = wire.Plan(drone_id=0, tick=1, sim_time_s=0.1, dt_s=0.02, positions_m=np.zeros((21, 3)),
                     velocities_mps=np.zeros((21, 3)), plane_normals=np.zeros((0, 3)), plane_offsets=np.zeros(0),
                     plane_stage=np.zeros(0, np.int32), plane_neighbour=np.zeros(0, np.int32), slack_m=np.zeros(0),
                     solve_ms=1.0, qp_iterations=3, status="solved", goal_m=np.ones(3))
    event = wire.Event(sim_time_s=0.1, tick=1, kind="ready", drone_id=0, text="x")
    join = wire.JoinRequest(drone_id=0, start_m=np.ones(3), goal_m=np.ones(3), pid=1, host="h")
    path = wire.PathRequest(drone_id=0, start_m=np.ones(3), goal_m=np.ones(3), algorithm="straight",
                            max_speed_mps=1.0, request_id=1)
    return {keys.states(run_id): states.pack(), keys.command(run_id, 0): command.pack(),
            keys.plan(run_id, 0): plan.pack(), keys.events(run_id): event.pack(),
            keys.control(run_id): wire.raw_pack({"v": 1, "type": "control", "command": "noop", "reason": ""}),
            keys.join(run_id): join.pack(), keys.planner(run_id): path.pack()}


def test_garbage_on_every_key_is_counted_and_harms_nobody(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    # (not --until-done: the paced garbage takes a second or two, and the drones would be home before)
    proc = swarm_run("--drones", "4", "--duration", "30", "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    sent = 0
    try:
        watch.wait_tick(10)
        run_id, bus = watch.run_id, watch.bus
        forged = wire.MotorCommand(drone_id=0, tick=watch.tick(), rpm=np.zeros(4), seq=1).pack()
        bus.put(keys.command(run_id, 1), forged)  # drone 0's command on drone 1's key
        bus.put(keys.control(run_id), wire.raw_pack({"v": 1, "type": "control", "command": "self_destruct", "reason": ""}))
        time.sleep(PACE_PUT_S)
        queried = {keys.join(run_id), keys.planner(run_id)}
        for key, good in _samples(run_id).items():
            for payload in _garbage(good):
                if key in queried:
                    bus.query(key, payload, timeout_s=2.0)  # answered with a refusal, or not at all
                    time.sleep(PACE_QUERY_S)
                else:
                    bus.put(key, payload)
                    time.sleep(PACE_PUT_S)
                sent += 1
    finally:
        watch.close()
    assert sent > 100
    assert proc.wait(60) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0, s["reason"]
    assert s["restarts"] == [] and s["faults"] == [], (s["restarts"], s["faults"])  # nobody died
    rejected = s["rejected_messages"]
    for kind in ("decode", "version", "type", "field", "nonfinite", "too_large", "forged", "range"):
        assert rejected.get(kind, 0) > 0, rejected
    for log_file in (run_dir / "logs").glob("*.log"):
        text = log_file.read_text()
        assert "Traceback" not in text, (log_file.name, text[-3000:])
    for drone_id in range(4):
        assert "exits: shutdown" in (run_dir / "logs" / f"agent-{drone_id}.log").read_text()


class Intruder:
    """A program on the run's bus that is no drone's agent: logged in as an agent, it forges commands and
    leave events for drones flown by others, tags them with a key of its own, and replays what it
    overhears; with the supervisor's bus password (but not the run's service key) it forges states and
    shutdowns (as an agent it tries those too: the router drops them); and from another agent session
    it floods the bus."""

    def __init__(self, watch: RunWatch):
        self.watch, self.stolen_bus, run_id = watch, watch.bus, watch.run_id
        self.bus = Bus(run_login(watch.run_dir, "agent"), name="intruder")
        self.overheard: list[tuple[bytes, bytes | None]] = []
        self.bus.subscribe_attached(keys.command(run_id, 0), lambda _k, p, a: self.overheard.append((p, a)))
        self.sent = 0  # to the world
        self.sent_states = 0  # to the agents

    def strike(self) -> None:
        run_id, tick, own_key = self.watch.run_id, self.watch.tick(), b"not the agent's key!"
        for drone_id in (0, 1):
            for payload in (wire.MotorCommand(drone_id=drone_id, tick=tick, rpm=np.zeros(4), seq=10**6).pack(),
                            wire.AttitudeCommand(drone_id=drone_id, tick=tick, thrust_n=0.0, roll_rad=0.6,
                                                 pitch_rad=0.0, yaw_rate_radps=0.0, seq=10**6).pack()):
                self._put(self.bus, keys.command(run_id, drone_id), payload)  # no tag
                self._put(self.bus, keys.command(run_id, drone_id), payload, attachment=auth.tag(own_key, payload))
                self.sent += 2
            # a command for a tick far ahead (it once froze a drone for good), untagged and wrongly tagged
            future = wire.MotorCommand(drone_id=drone_id, tick=tick + 10**6, rpm=np.full(4, 14000.0), seq=10**6).pack()
            self._put(self.bus, keys.command(run_id, drone_id), future)
            self._put(self.bus, keys.command(run_id, drone_id), future, attachment=auth.tag(own_key, future))
            self.sent += 2
        stop = wire.Control(command="shutdown", reason="forged").pack()
        for key in (keys.control(run_id), keys.agent_control(run_id, 0)):  # the run's, and one agent's
            for bus in (self.bus, self.stolen_bus):
                self._put(bus, key, stop)
                self._put(bus, key, stop, attachment=auth.tag(own_key, stop))
        stopped = wire.Event(sim_time_s=0.0, tick=tick, kind="world_stopped", drone_id=-1, text="forged").pack()
        self._put(self.bus, keys.events(run_id), stopped)  # the supervisor stops the run on the world's only
        leave = wire.Event(sim_time_s=0.0, tick=tick, kind="leave", drone_id=1, text="forged").pack()
        self._put(self.bus, keys.events(run_id), leave)
        self._put(self.bus, keys.events(run_id), leave, attachment=auth.tag(own_key, leave))
        self.sent += 2
        for payload, attachment in self.overheard[:3]:  # the agent's own, for ticks long answered
            self._put(self.bus, keys.command(run_id, 0), payload, attachment=attachment)
        with self.watch.lock:
            real = self.watch.states[-1]
        # the next tick's states with drone 0 shown 0.8 m low (it climbed to 2.45 m on such once)
        low = real.position_m.copy()
        low[real.ids == 0, 2] -= 0.8
        fake = wire.DroneStates(tick=real.tick + 1, sim_time_s=real.sim_time_s + 1 / 24, ids=real.ids, position_m=low,
                                quaternion_xyzw=real.quaternion_xyzw, euler_rad=real.euler_rad,
                                velocity_mps=real.velocity_mps, body_rates_radps=real.body_rates_radps,
                                mode=real.mode).pack()
        for bus in (self.bus, self.stolen_bus):
            self._put(bus, keys.states(run_id), fake)
            self._put(bus, keys.states(run_id), fake, attachment=auth.tags([own_key] * len(real.ids), fake))
        self.sent_states += 2

    def flood(self) -> None:
        """Start the flooder (tests/system/flooder.py): another program, logged in as an agent. It stands
        in for one on another host, so it floods the bus, not the cores: at nice 19 (at 0 it took one of
        the 2 cores, and an agent starved of CPU for 0.78 s was held as silent in a CI run)."""
        self._flooder = subprocess.Popen([sys.executable, str(Path(__file__).with_name("flooder.py")),
                                          str(self.watch.run_dir / "agent-client.json5"), self.watch.run_id],
                                         stdout=subprocess.PIPE, text=True)
        # (set from here, not in a preexec_fn: this process runs zenoh's threads, and a fork that runs
        # Python before exec is not safe with threads; the flood starts only once its session is up)
        os.setpriority(os.PRIO_PROCESS, self._flooder.pid, 19)
        assert self._flooder.stdout is not None and self._flooder.stdout.readline().strip() == "flooding"

    @staticmethod
    def _put(bus: Bus, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        # waiting when the link is congested, as the agents' own publishers do: under the flood the
        # world is slow to take what arrives, and a message that may be dropped would not be counted
        bus.publisher(key, block_when_congested=True).put(payload, attachment=attachment)
        time.sleep(PACE_PUT_S)

    def stop_flood(self) -> None:
        flooder, self._flooder = getattr(self, "_flooder", None), None
        if flooder is not None:
            flooder.terminate()
            self.flooded = int(flooder.communicate(timeout=30)[0].strip())

    def close(self) -> None:
        self.stop_flood()
        self.bus.close()


def test_forged_commands_leaves_states_and_shutdowns_are_rejected_and_the_drones_fly_as_if_nobody_had_sent_them(
        swarm_run, tmp_path):
    """Lockstep is deterministic: the run with an intruder flies exactly like the one without."""
    def fly(run_dir, intrude: bool):
        # a fixed length (not --until-done: the drones are home at ~tick 85, before the last strikes land)
        proc = swarm_run("--scenario", "swap4", "--duration", "6", "--run-dir", str(run_dir))
        watch = RunWatch(run_dir)
        intruder = Intruder(watch) if intrude else None
        try:
            if intruder is not None:
                # first a flood, then forgeries one by one: the router times its rate limit at arrival,
                # and while the world is busy with a flood, messages a session sent apart arrive together
                intruder.flood()
                watch.wait_tick(20)
                intruder.stop_flood()
                for tick in range(30, 80, 10):
                    watch.wait_tick(tick)
                    intruder.strike()
        finally:
            watch.close()
            if intruder is not None:
                intruder.close()
        assert proc.wait(90) == 0, proc.output()[-3000:]
        return load_summary(run_dir), load_states(run_dir), intruder

    clean, clean_states, _ = fly(tmp_path / "clean", False)
    attacked, attacked_states, intruder = fly(tmp_path / "attacked", True)
    assert attacked["success"] is True and attacked["collisions"] == 0, attacked["reason"]
    assert attacked["sim_time_s"] == clean["sim_time_s"], (attacked["sim_time_s"], clean["sim_time_s"])  # not cut short
    assert attacked["rejected_messages"].get("forged", 0) >= intruder.sent, attacked["rejected_messages"]
    # the flood was cut at the router: the world and the services decoded a small share of it
    assert intruder.flooded > 3000 and attacked["rejected_messages"].get("decode", 0) < intruder.flooded / 4, (
        intruder.flooded, attacked["rejected_messages"])
    assert not clean["rejected_messages"], clean["rejected_messages"]
    for drone_id in range(4):  # each agent took none of the forged states (its log names the first)
        text = (tmp_path / "attacked" / "logs" / f"agent-{drone_id}.log").read_text()
        # (the first forgery it rejected is logged, a states or, for drone 0, a shutdown one; the
        # forged shutdowns stopped nobody early: every trajectory is the clean run's)
        assert "without the world's tag" in text and "exits: shutdown" in text, text[-2000:]
    assert attacked["reached_goal"] == clean["reached_goal"] and all(clean["reached_goal"].values()), clean["reached_goal"]
    for drone_id in (0, 1, 2, 3):
        a = attacked_states.rows_of(drone_id).select("x", "y", "z")
        c = clean_states.rows_of(drone_id).select("x", "y", "z")
        n = min(len(a), len(c))
        assert n > 48 and np.array_equal(a[:n], c[:n]), f"drone {drone_id} flew differently"


def test_ctrl_c_stops_the_run_cleanly_and_leaves_nothing_behind(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "4", "--run-dir", str(run_dir))  # no duration: until Ctrl-C
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(60)
    finally:
        watch.close()
    os.kill(proc.popen.pid, signal.SIGINT)  # what Ctrl-C sends to `swarm up` (its children have their own sessions)
    assert proc.wait(30) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["reason"] == "interrupted" and s["sim_time_s"] > 1.0, s["reason"]
    ok, text = verify(run_dir / "recording.rrd")
    assert ok, text
    pids = [json.loads(p.read_text())["pid"] for p in (run_dir / "procs").glob("*.json")]
    assert len(pids) >= 7  # supervisor, world, planner, recorder, 4 agents
    wait_until(lambda: not any(_alive(pid) for pid in pids), 5, "every process of the run to be gone")
    # a process still holding a token would connect to whoever listens on the run's endpoint again
    with Bus(BusConfig.router(watch.info["endpoint"]), name="test-router") as bus:
        assert bus.alive_keys(keys.alive_all(watch.run_id), timeout_s=1.0) == []


@pytest.mark.parametrize("scenario, overlapping", [("crossing-hard", False), ("overlap", True)])
def test_every_tick_gets_a_bounded_command_and_hard_constrained_drones_spawned_overlapping_are_pushed_apart(
        swarm_run, tmp_path, scenario, overlapping):
    """Lockstep, so each run is the same run: head-on with hard planes, the two give way and are home well
    within the 15 s without one failed solve; spawned 0.14 m apart, they are pushed out of each other's
    margin and still home (at 2.2 s) within the 3 s."""
    if scenario == "overlap":  # tests/scenarios/overlap.toml: spawned inside each other's margin
        scenario = str(scenario_file("overlap"))
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", scenario, "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    outside: list[np.ndarray] = []  # command rows beyond what the drone can fly
    kinds = set()
    lower, upper = setpoint_limits()

    def on_command(_key, payload):
        cmd = wire.decode(payload)
        kinds.add(cmd.TYPE)
        rows = cmd.rows()
        if isinstance(cmd, wire.MotorCommand):
            bad = (rows < 0.0) | (rows > 21703.0)
        else:
            bad = (rows < lower - 1e-9) | (rows > upper + 1e-9)
        if bad.any() or not np.isfinite(rows).all():
            outside.append(rows)

    watch.bus.subscribe(keys.all_commands(watch.run_id), on_command)
    try:
        proc.wait(90)
    finally:
        watch.close()
    s = load_summary(run_dir)
    assert s["success"] is True and s["reason"] == "duration reached", s["reason"]
    assert s["reached_goal"] == {"0": True, "1": True} and s["collisions"] == 0, (s["reached_goal"], s["contacts"])
    ticks = round(s["sim_time_s"] * load_scenario(str(run_dir / "scenario.toml")).world.control_hz)
    # every tick answered (lockstep: the world counts a miss for any tick it had to stop waiting on);
    # plans reach the supervisor best-effort, each with the figures of the ticks since the last one: a few
    # may drop under load (a CI run on a loaded machine lost 5 of 138), and the last one (sent as an agent
    # leaves) may not reach it
    last_batch = wire.PLANES_EVERY_TICKS - 1
    assert s["deadline_misses"] == 0 and s["plans"] >= 0.95 * 2 * (ticks - last_batch), (s["plans"], ticks)
    assert kinds and not outside, (kinds, outside[:3])
    if overlapping:  # no plan keeps hard planes from inside the margin: those solves soften them, and out they go
        separation = load_states_separation(run_dir)
        inside = separation[:, 1] < 0.9 * 0.2
        assert separation[0, 1] < 0.15 and inside.any() and not inside[separation[:, 0] > 1.0].any(), separation[::12]
        assert s["qp_failures"] < 0.1 * s["plans"], s
        assert any("planes soft" in (run_dir / "logs" / f"agent-{i}.log").read_text() for i in (0, 1))
    else:  # hard planes that can be kept: every solve keeps them, no command is a fallback
        assert s["qp_failures"] == 0 and s["fallbacks"] == 0 and s["min_separation_m"] >= 0.18, s
    for drone_id in (0, 1):
        text = (run_dir / "logs" / f"agent-{drone_id}.log").read_text()
        assert "Traceback" not in text and "exits: shutdown" in text, text[-2000:]


def test_a_hung_planner_and_a_dead_recorder_are_restarted_and_the_recording_goes_on(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", str(scenario_file("long-haul")), "--until-done", "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(24)
        old = {name: _pid_of(run_dir, name) for name in ("recorder", "planner")}
        # the recorder yields the cores to the control loop, the world and the planner do not
        world_nice = os.getpriority(os.PRIO_PROCESS, _pid_of(run_dir, "world"))
        assert os.getpriority(os.PRIO_PROCESS, old["recorder"]) == world_nice + RECORDER_NICENESS
        assert os.getpriority(os.PRIO_PROCESS, old["planner"]) == world_nice
        os.kill(old["recorder"], signal.SIGKILL)
        os.kill(old["planner"], signal.SIGSTOP)  # hung: its token and its link stay up, it answers nothing
        for name in old:
            wait_until(lambda: (p := _read_json(run_dir / "procs" / f"{name}.json")) and p["pid"] != old[name],
                       20, f"a new {name}")
        assert watch.wait_event("restart", timeout_s=15)
        wait_until(lambda: watch.bus.alive_keys(keys.alive(watch.run_id, "recorder"), timeout_s=0.5), 15,
                   "the new recorder on the bus")
        tick_restarted = watch.tick()
        assert os.getpriority(os.PRIO_PROCESS, _pid_of(run_dir, "recorder")) == world_nice + RECORDER_NICENESS
        added = swarm(tmp_path, "add", "--run", str(run_dir), "--id", "5", "--start=0,1.8,1", "--goal=0,1.2,1")
        assert added.returncode == 0, added.stdout + added.stderr  # its path comes from the new planner
    finally:
        watch.close()
    assert proc.wait(60) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0, s["reason"]
    assert sorted(r["process"] for r in s["restarts"]) == ["planner", "recorder"], s["restarts"]
    exits = {r["process"]: r["exit"] for r in s["restarts"]}
    assert exits["recorder"] == "killed by SIGKILL" and exits["planner"].startswith("hung: no health answer for"), exits
    # (a realtime run on a loaded machine may also have a setpoint come late: that is not this test's)
    assert {f["kind"] for f in s["faults"]} - {"watchdog", "agent_late"} == {"planner_lost", "recorder_lost"}, s["faults"]
    assert s["recording"] == [str(run_dir / "recording.rrd"), str(run_dir / "recording-1.rrd")], s["recording"]
    for part in s["recording"]:  # the dead recorder's part was rewritten from its readable chunks
        ok, text = verify(part)
        assert ok, text
    ticks = [t for t, _ in read_component(run_dir / "recording-1.rrd", "world/drones", "Boxes3D:centers")]
    assert min(t for t in ticks if t is not None) <= tick_restarted + 48 and max(ticks) > tick_restarted + 48
    assert "path 0 from the planner" in (run_dir / "logs" / "agent-5.log").read_text()


# faults each test adds to tests/scenarios/swap4-faults.toml (with_overrides, through scenario_variant)
LOSSY = [  # a tenth of the states and of the plans dropped, the rest 20 ms late, from the start
    {"at_s": 0.0, "kind": "drop", "key": "states", "fraction": 0.1, "delay_ms": 20.0},
    {"at_s": 0.0, "kind": "drop", "key": "plans", "fraction": 0.1, "delay_ms": 20.0},
]
SIGNALLED = [  # drone 1's agent stopped for a second, drone 2's killed
    {"at_s": 0.8, "kind": "stop", "drone_id": 1, "duration_s": 1.0},
    {"at_s": 1.5, "kind": "kill", "drone_id": 2},
]


def test_a_swap_over_a_lossy_slow_bus_ends_without_collision_and_counts_the_losses(swarm_run, scenario_variant,
                                                                                   tmp_path):
    path = scenario_variant("swap4-faults", faults=LOSSY)
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", str(path), "--until-done", "--run-dir", str(run_dir))
    assert proc.wait(90) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0 and s["min_separation_m"] >= 0.18, s["reason"]
    for link in ("states", "plans"):
        counts = s["losses"][link]
        assert 0.05 < counts["dropped"] / counts["messages"] < 0.15, s["losses"]
        assert counts["delayed"] == counts["messages"] - counts["dropped"], s["losses"]
    assert s["losses"]["commands"]["messages"] == 0


@pytest.mark.parametrize(("clock", "interface", "control_hz"),
                         [("realtime", "attitude", 24), ("pipelined", "motors", 48)])
def test_a_swap_over_a_lossy_slow_bus_flown_late_plans_ahead_for_the_delay_and_ends_without_collision(
        swarm_run, scenario_variant, tmp_path, clock, interface, control_hz):
    """A one-tick delay alone unsettles an MPC that plans from the state it measured: the agents plan
    for when their commands are flown. Attitude setpoints at 24 Hz fly in realtime, where 20 ms is
    under half a tick. Motor commands at 48 Hz fly the pipelined clock, where every command flies a
    tick after its state, whatever the machine's load. (In realtime the 20 ms make every answer miss
    its own tick. On a loaded machine its late and failed solves flew a drone into the ground in 2 of
    35 runs: once caught too late by the guard before it judged stopping distances, once tumbling.
    Closing the attitude through a lossy bus is what the attitude interface avoids.)"""
    path = scenario_variant("swap4-faults", clock=clock, faults=LOSSY, interface=interface, control_hz=control_hz)
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", str(path), "--until-done", "--run-dir", str(run_dir))
    assert proc.wait(90) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["clock"] == clock
    assert s["success"] is True and s["collisions"] == 0 and s["min_separation_m"] >= 0.18, (
        s["reason"], s["contacts"], s["min_separation_m"])
    ahead = s["planned_ahead_ticks"]
    if clock == "pipelined":  # every command a tick late, and each agent knew it
        assert all(ahead[str(i)] == {"mean": 1.0, "max": 1} for i in range(4)), ahead
    else:  # 20 ms is under half of a 24 Hz tick: late now and then, under load
        assert all(ahead[str(i)]["max"] <= 3 for i in range(4)), ahead
    for link in ("states", "plans"):
        counts = s["losses"][link]
        assert 0.05 < counts["dropped"] / counts["messages"] < 0.15, s["losses"]
    for drone_id in range(4):
        assert "Traceback" not in (run_dir / "logs" / f"agent-{drone_id}.log").read_text()


def test_scenario_faults_kill_and_stop_agents_at_their_sim_times(swarm_run, scenario_variant, tmp_path):
    path = scenario_variant("swap4-faults", duration_s=6.0, faults=SIGNALLED)
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", str(path), "--run-dir", str(run_dir))
    proc.wait(90, expect=ExitCode.FAILURE)  # drone 2's agent is gone: its drone is held short of its goal
    s = load_summary(run_dir)
    assert s["success"] is False and s["reason"] == "drone(s) 2 did not reach their goal", s["reason"]
    sent = [(f["kind"], f["id"], f["sent"]) for f in s["injected_faults"]]
    assert sent == [("stop", 1, True), ("kill", 2, True), ("resume", 1, True)], s["injected_faults"]
    assert [f["t"] >= f["at_s"] for f in s["injected_faults"]] == [True] * 3
    silent, resume = faults_of(s, "agent_silent", 1), faults_of(s, "resume", 1)
    assert len(silent) == 1 and silent[0]["detected_after_s"] < 0.5, s["faults"]
    assert len(resume) == 1 and resume[0]["detected_after_s"] < 0.2, s["faults"]
    lost = faults_of(s, "agent_lost", 2)
    assert len(lost) == 2 and all(f["detected_after_s"] < 0.05 for f in lost), lost
    assert (after(load_states(run_dir).rows_of(2), lost[0]["t"] + 0.1).column("mode") == HOLD).all()  # held to the end
    assert s["reached_goal"]["0"] and s["reached_goal"]["1"] and s["reached_goal"]["3"], s["reached_goal"]
    assert s["collisions"] == 0, s["contacts"]


def test_an_agent_whose_commands_come_too_late_to_fly_has_its_drone_held_until_they_are_in_time(swarm_run, tmp_path):
    run_dir = tmp_path / "run"  # tests/scenarios/slow-link.toml: drone 0's commands 120 ms late from 1 s to 3 s
    proc = swarm_run("--scenario", str(scenario_file("slow-link")), "--until-done", "--run-dir", str(run_dir))
    assert proc.wait(90) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0, (s["reason"], s["contacts"])
    late, resume = faults_of(s, "agent_late", 0), faults_of(s, "resume", 0)
    assert len(late) == 1 and 1.0 < late[0]["t"] <= 2.2, s["faults"]  # within a window of the fault
    assert len(resume) == 1 and 3.0 < resume[0]["t"] <= 4.2, s["faults"]  # once it is in time again
    assert not faults_of(s, "agent_late", 1)
    assert s["too_late_commands"] >= 48, s["too_late_commands"]  # 2 s of commands 6 ticks late
    drone_0 = load_states(run_dir).rows_of(0)
    t_s = drone_0.column("sim_time_s")
    held = drone_0.column("mode")[(t_s > late[0]["t"] + 0.05) & (t_s < resume[0]["t"] - 0.05)]
    assert len(held) > 20 and (held == HOLD).all()
    assert "could not keep up" in proc.output()
