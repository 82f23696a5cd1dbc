"""Two hosts for real: two network namespaces joined by a veth pair. The world, its router and the
services run in one and listen on TLS; two agents in the other join over that link with the run's
agent-client.json5 and fly a swap to their goals; a session there without the login (or without the
run's certificate authority) is refused. Needs root and `ip netns`; skipped with the reason otherwise.
Traffic goes only to addresses inside the namespaces this test made."""

from __future__ import annotations

import datetime
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers import load_summary, wait_until
from tests.system.processes import SwarmProcess, kill_run_processes, swarm_cmd

PROBE = Path(__file__).with_name("netns_probe.py")
PORT = 7447  # a namespace of our own: nothing else listens there


def _logged_unix_s(output: str, text: str) -> float:
    """When the first log line containing `text` was written (the logs' asctime, local time)."""
    line = next(line for line in output.splitlines() if text in line)
    stamp = datetime.datetime.strptime(" ".join(line.split()[:2]), "%Y-%m-%d %H:%M:%S,%f")
    return stamp.timestamp()


def _run(*cmd: str) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=30)


def _netns_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    name = f"swprobe{os.getpid()}"
    made = _run("ip", "netns", "add", name)
    if made.returncode != 0:
        return f"`ip netns add` failed: {made.stderr.strip()}"
    _run("ip", "netns", "del", name)
    return None


pytestmark = [pytest.mark.timeout(300)]


@pytest.fixture
def two_hosts():
    """(world namespace, its address, agents' namespace, its address), torn down with every process in them.
    Skips, saying why, where namespaces cannot be made (decided when the test runs, not when it is collected:
    collecting, even of other tests, makes no namespace)."""
    why_not = _netns_unavailable()
    if why_not is not None:
        pytest.skip(f"two hosts need network namespaces: {why_not}")
    tag = f"{os.getpid() % 100000}{random.randrange(100)}"
    world_ns, agents_ns = f"swW{tag}", f"swA{tag}"
    world_if, agents_if = f"vw{tag}", f"va{tag}"
    subnet = f"10.{random.randrange(200, 250)}.{random.randrange(250)}"
    world_ip, agents_ip = f"{subnet}.1", f"{subnet}.2"
    steps = [("ip", "netns", "add", world_ns), ("ip", "netns", "add", agents_ns),
             ("ip", "link", "add", world_if, "type", "veth", "peer", "name", agents_if),
             ("ip", "link", "set", world_if, "netns", world_ns), ("ip", "link", "set", agents_if, "netns", agents_ns),
             ("ip", "-n", world_ns, "addr", "add", f"{world_ip}/24", "dev", world_if),
             ("ip", "-n", agents_ns, "addr", "add", f"{agents_ip}/24", "dev", agents_if)]
    for ns, interface in ((world_ns, world_if), (agents_ns, agents_if)):
        steps += [("ip", "-n", ns, "link", "set", interface, "up"), ("ip", "-n", ns, "link", "set", "lo", "up")]
    try:
        for step in steps:
            done = _run(*step)
            assert done.returncode == 0, f"{' '.join(step)}: {done.stderr}"
        yield world_ns, world_ip, agents_ns, agents_ip
    finally:
        for ns in (world_ns, agents_ns):
            pids = _run("ip", "netns", "pids", ns).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (OSError, ValueError):
                    pass
            _run("ip", "netns", "del", ns)


def test_agents_on_another_host_fly_over_tls_and_a_session_without_the_login_is_refused(two_hosts, tmp_path):
    world_ns, world_ip, agents_ns, _agents_ip = two_hosts
    endpoint = f"tls/{world_ip}:{PORT}"
    run_dir = tmp_path / "run"
    world_host = ("ip", "netns", "exec", world_ns)
    other_host = ("ip", "netns", "exec", agents_ns)
    proc = SwarmProcess(["up", "--quiet", "--drones", "1", "--clock", "realtime", "--duration", "16",
                         "--listen", endpoint, "--run-dir", str(run_dir)], tmp_path, prefix=world_host)
    try:
        info = wait_until(lambda: (run_dir / "run.json").exists() and json.loads((run_dir / "run.json").read_text()),
                          60, "run.json")
        world_log = run_dir / "logs" / "world.log"
        wait_until(lambda: world_log.exists() and "event join drone 0" in world_log.read_text(), 60, "drone 0 joined")
        # what is copied to the other host: the run's agent login, with its certificate authority inside
        login = tmp_path / "other-host" / "agent-client.json5"
        login.parent.mkdir()
        login.write_bytes((run_dir / "agent-client.json5").read_bytes())

        probe = subprocess.run([*other_host, sys.executable, str(PROBE), str(login), endpoint, info["run_id"], "0"],
                               capture_output=True, text=True, timeout=90)
        assert probe.returncode == 0, probe.stderr[-3000:]
        figures = json.loads(probe.stdout.strip().splitlines()[-1])
        assert figures["refused_without_login"] and figures["refused_without_ca"], figures
        assert "no liveliness token" in figures["refused_without_token"], figures

        swap = {10: ("0,1.2,1.2", "0,-1.2,1.2"), 11: ("0,-1.2,1.2", "0,1.2,1.2")}
        launched_unix_s = time.time()
        agents = {drone_id: subprocess.Popen(
            [*other_host, *swarm_cmd("agent", "--zenoh-config", str(login), "--connect", endpoint, "--run", info["run_id"],
                                     "--id", str(drone_id), f"--start={start}", f"--goal={goal}")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for drone_id, (start, goal) in swap.items()}
        outputs = {drone_id: agent.communicate(timeout=120)[0] for drone_id, agent in agents.items()}
        for drone_id, agent in agents.items():
            assert agent.returncode == 0 and "exits: shutdown" in outputs[drone_id], outputs[drone_id][-3000:]
        join_s = {drone_id: round(_logged_unix_s(outputs[drone_id], "joined run") - launched_unix_s, 2)
                  for drone_id in agents}
        assert all(0.0 < t < 10.0 for t in join_s.values()), join_s  # launched to joined across the link
        assert proc.wait(60) == 0, proc.output()[-3000:]
        s = load_summary(run_dir)
        assert s["reached_goal"].get("10") and s["reached_goal"].get("11"), s["reached_goal"]
        assert s["collisions"] == 0
    finally:
        proc.kill()
        kill_run_processes(tmp_path)
