"""Failure behaviour with real processes: agent crash and hang, world crash, garbage on every key,
Ctrl-C, infeasible QPs. Each test starts `swarm up`, injects the fault from outside (signals, a Bus
client of its own) and checks detection times, hover-hold, recovery and the run directory."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from swarm import keys, wire
from swarm.bus import Bus, BusConfig
from swarm.recording_read import verify

from .conftest import load_states, load_summary, swarm_cmd, wait_for

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

HOLD = int(wire.DroneMode.HOVER_HOLD)
FLOWN = int(wire.DroneMode.FLOWN)


class RunWatch:
    """A Bus client on a running swarm: the states and events it saw, and helpers to wait on them."""

    def __init__(self, run_dir: Path, timeout_s: float = 30.0):
        self.run_dir = run_dir
        self.info = wait_for(lambda: _read_json(run_dir / "run.json"), timeout_s, "run.json")
        self.run_id = self.info["run_id"]
        self.bus = Bus(BusConfig.client(self.info["endpoint"]), name="test-watch")
        self.lock = threading.Lock()
        self.states: list[wire.DroneStates] = []
        self.events: list[tuple[float, wire.Event]] = []
        self.bus.subscribe(keys.states(self.run_id), self._on_states)
        self.bus.subscribe(keys.events(self.run_id), self._on_event)

    def _on_states(self, _key, payload):
        msg = wire.DroneStates.unpack(payload)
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
        wait_for(lambda: self.tick() >= tick, timeout_s, f"tick {tick}")

    def event(self, kind: str, drone_id: int | None = None, after_unix_s: float = 0.0):
        with self.lock:
            return next((ev for t, ev in self.events if ev.kind == kind and t >= after_unix_s
                         and (drone_id is None or ev.drone_id == drone_id)), None)

    def wait_event(self, kind: str, drone_id: int | None = None, after_unix_s: float = 0.0,
                   timeout_s: float = 10.0) -> wire.Event:
        return wait_for(lambda: self.event(kind, drone_id, after_unix_s), timeout_s, f"event {kind} of {drone_id}")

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


def modes_of(run_dir: Path, drone_id: int) -> np.ndarray:
    """(T, 2) rows of (sim_time_s, mode) of one drone from states.npz."""
    return load_states(run_dir)[drone_id][:, [1, 9]]


def test_a_crashed_agent_is_held_at_once_and_a_new_agent_takes_the_drone_back(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    # until done: the run cannot end before the new agent has flown drone 1 to its goal
    proc = swarm_run("--drones", "4", "--until-done", "--duration", "40", "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(30)  # ~0.6 s into the flight: drone 1 is on its way across
        killed = swarm(tmp_path, "kill", "--run", str(run_dir), "1", "--signal", "KILL")
        assert killed.returncode == 0, killed.stderr
        kill_unix = time.time()
        watch.wait_event("agent_lost", 1)
        held = wait_for(lambda: next((s for s in reversed(watch.states) if 1 in s and s.mode[s.index_of(1)] == HOLD),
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
    modes = modes_of(run_dir, 1)
    lost_t = faults_of(s, "agent_lost", 1)[0]["t"]
    after = modes[modes[:, 0] > lost_t + 0.1]
    assert (after[:, 1] == HOLD).any(), "the world never held drone 1"
    first_hold = after[np.argmax(after[:, 1] == HOLD), 0]
    assert (after[after[:, 0] > first_hold, 1] == FLOWN).any(), "the new agent never flew drone 1"
    assert modes[-1, 1] == FLOWN
    assert s["collisions"] == 0 and s["contacts"] == [], s["contacts"]
    assert s["reached_goal"]["1"] is True, s["reached_goal"]


def _antipode(run_dir: Path, drone_id: int) -> str:
    from swarm.scenario import load_scenario

    goal = load_scenario(str(run_dir / "scenario.toml")).drone(drone_id).goal
    return ",".join(f"{v:.6f}" for v in goal)


def test_a_hung_agent_is_held_within_half_a_second_and_takes_its_drone_back_when_resumed(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "4", "--until-done", "--duration", "20", "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(30)
        stopped = swarm(tmp_path, "kill", "--run", str(run_dir), "2", "--signal", "STOP")
        assert stopped.returncode == 0, stopped.stderr
        watch.wait_event("agent_silent", 2, timeout_s=5)
        tick_held = watch.tick()
        watch.wait_tick(tick_held + 48)  # the others fly on for a second without waiting for it
        resumed = swarm(tmp_path, "kill", "--run", str(run_dir), "2", "--signal", "CONT")
        assert resumed.returncode == 0, resumed.stderr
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
    assert len(silent) == 1 and silent[0]["source"] == "world", s["faults"]
    assert 0.2 < silent[0]["detected_after_s"] < 0.5, silent
    resume = faults_of(s, "resume", 2)
    assert len(resume) == 1 and 0 <= resume[0]["detected_after_s"] < 0.2, resume
    assert s["success"] is True and s["collisions"] == 0, s["reason"]
    modes = modes_of(run_dir, 2)
    assert (modes[:, 1] == HOLD).sum() >= 40 and modes[-1, 1] == FLOWN
