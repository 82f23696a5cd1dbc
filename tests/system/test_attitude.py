"""The attitude interface with real processes: agents sending setpoints to each drone's attitude loop
in the world, at a control rate below the motor interface's, in lockstep and in realtime over a lossy
slow link, and an outside program flying its own drone with attitude_command."""

from __future__ import annotations

import hashlib
import hmac
import os
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from swarm.core.vehicle import CF2X
from swarm.protocol import keys, wire
from swarm.protocol.bus import Bus, BusConfig
from tests.helpers import load_states, load_summary, wait_until
from tests.system.processes import swarm_cmd
from tests.system.test_faults import LOSSY, RunWatch, _long_swap

pytestmark = [pytest.mark.slow, pytest.mark.timeout(150)]

SLOW_LOSSY = [dict(fault, delay_ms=50.0) for fault in LOSSY]  # more than three ticks of the motors' 48 Hz


def test_a_lockstep_swap_flown_by_attitude_setpoints_at_24_hz(swarm_run, scenario_variant, tmp_path):
    path = scenario_variant("swap4-faults", interface="attitude", control_hz=24)
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", str(path), "--until-done", "--run-dir", str(run_dir))
    assert proc.wait(120) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0 and s["min_separation_m"] >= 0.18, s["reason"]
    assert s["watchdog_trips"] == 0 and not s["faults"]
    states = load_states(run_dir)
    assert abs(np.median(np.diff(np.unique(states.column("sim_time_s")))) - 1 / 24) < 1e-9  # ticks at 24 Hz


def test_a_realtime_swap_by_setpoints_at_24_hz_over_a_lossy_link_50_ms_late(swarm_run, scenario_variant, tmp_path):
    path = scenario_variant("swap4-faults", interface="attitude", control_hz=24, clock="realtime", faults=SLOW_LOSSY)
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", str(path), "--until-done", "--run-dir", str(run_dir))
    assert proc.wait(120) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["clock"] == "realtime"
    assert s["success"] is True and s["collisions"] == 0 and s["min_separation_m"] >= 0.18, (s["reason"], s["contacts"])
    for link in ("states", "plans"):
        counts = s["losses"][link]
        assert 0.05 < counts["dropped"] / counts["messages"] < 0.15, s["losses"]


class OutsideAgent:
    """A program that is not this project's agent: it joins, says ready and flies its drone to a point
    with its own cascaded PD, sending attitude_command every tick and nothing else (no plan: the
    summary takes its goal from its join)."""

    def __init__(self, client_file: Path, run_id: str, drone_id: int, start, goal):
        # it logs in as an agent with the file the run wrote for agents elsewhere (docs/protocol.md)
        self.bus = Bus(BusConfig(mode="client", config_file=str(client_file)), name="outside")
        self.run_id, self.drone_id = run_id, drone_id
        self.goal = np.asarray(goal, float)
        self.answered = 0
        self.modes: list[int] = []
        self.last_position = np.asarray(start, float)
        req = wire.JoinRequest(drone_id=drone_id, start_m=np.asarray(start, float), goal_m=self.goal, pid=os.getpid(),
                               host=socket.gethostname())
        self._token = self.bus.token(keys.alive(run_id, "agent", drone_id))
        reply = wire.JoinReply.unpack(self.bus.query_one(keys.join(run_id), req.pack(), timeout_s=10.0))
        assert reply.ok, reply.reason
        # docs/protocol.md's rule (per-drone authority), in the program's own words: what the world takes only from this drone's
        # agent carries HMAC-SHA256(key, payload)[:16] as its attachment
        key = bytes.fromhex(reply.drone_key_hex)
        self.tag = lambda payload: hmac.new(key, payload, hashlib.sha256).digest()[:16]
        self._pub = self.bus.publisher(keys.command(run_id, drone_id))
        self._plan_pub = self.bus.publisher(keys.plan(run_id, drone_id))
        self.bus.subscribe(keys.states(run_id), self._on_states)
        ready = wire.Event(sim_time_s=0.0, tick=reply.tick, kind="ready", drone_id=drone_id, text="outside agent ready")
        self.bus.put(keys.events(run_id), ready.pack(), attachment=self.tag(ready.pack()))
        self.lock = threading.Lock()

    def _on_states(self, _key, payload):
        states = wire.DroneStates.unpack(payload)
        if self.drone_id not in states:
            return
        row = states.index_of(self.drone_id)
        self.modes.append(int(states.mode[row]))
        error = self.goal - states.position_m[row]
        velocity = states.velocity_mps[row]
        accel = 4.0 * np.clip(error, -0.5, 0.5) - 3.0 * velocity  # m/s², world frame; the heading stays 0
        thrust = CF2X.mass_kg * (CF2X.gravity_mps2 + accel[2])
        pitch = np.clip(accel[0] / CF2X.gravity_mps2, -0.3, 0.3)
        roll = np.clip(-accel[1] / CF2X.gravity_mps2, -0.3, 0.3)
        yaw_rate = -2.0 * states.euler_rad[row, 2]
        command = wire.AttitudeCommand(drone_id=self.drone_id, tick=states.tick, thrust_n=float(max(thrust, 0.0)),
                                       roll_rad=float(roll), pitch_rad=float(pitch), yaw_rate_radps=float(yaw_rate),
                                       seq=states.tick).pack()
        self._pub.put(command, attachment=self.tag(command))
        with self.lock:
            self.answered += 1
            self.last_position = states.position_m[row].copy()

    def close(self):
        self.bus.close()


def test_an_outside_program_flies_its_drone_with_attitude_commands(swarm_run, scenario_variant, tmp_path):
    path = _long_swap(scenario_variant, duration_s=8.0)
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", str(path), "--run-dir", str(run_dir))
    watch = RunWatch(run_dir)
    try:
        watch.wait_tick(1)
        outside = OutsideAgent(run_dir / "agent-client.json5", watch.run_id, 9, start=[0.0, 0.0, 2.0], goal=[0.3, 0.2, 2.0])
        try:
            wait_until(lambda: outside.answered > 150, 60.0, "the outside agent's answers")
            with outside.lock:
                position = outside.last_position.copy()
            assert np.linalg.norm(position - outside.goal) < 0.05, position
            assert int(wire.DroneMode.FLOWN) in outside.modes
            listed = subprocess.run(swarm_cmd("ls", "--run", str(run_dir)), capture_output=True, text=True, timeout=60)
            row = next((line for line in listed.stdout.splitlines() if "agent (outside)" in line), "")
            assert listed.returncode == 0 and " 9 " in row and "joined at tick" in row, listed.stdout
            time.sleep(0.2)
        finally:
            outside.close()
    finally:
        watch.close()
    assert proc.wait(120) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["collisions"] == 0
    assert s["reached_goal"].get("9") is True, s["reached_goal"]  # its goal, from its join
    assert not s["rejected_messages"], s["rejected_messages"]
