"""deploy/: the Zenoh configuration files and the multi-host launcher, against a real run on loopback."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from swarm.protocol import keys
from swarm.protocol.bus import Bus, BusConfig, BusError, free_tcp_endpoint, load_config_file
from swarm.shell.process import router_config
from swarm.shell.runtime import RunDir
from tests.helpers import REPO_ROOT, load_summary, wait_until
from tests.system.processes import swarm_cmd

DEPLOY = REPO_ROOT / "deploy"
# the configurations deploy/README.md tells its reader to copy: every one is there, and nothing else
ZENOH_FILES = ("many-hosts-client.json5", "many-hosts-router.json5", "one-host-client.json5")


def test_deploy_holds_the_zenoh_configurations_its_readme_names_and_no_others():
    assert sorted(p.name for p in (DEPLOY / "zenoh").glob("*.json5")) == sorted(ZENOH_FILES)
    readme = (DEPLOY / "README.md").read_text()
    assert all(name in readme for name in ZENOH_FILES), readme


@pytest.mark.parametrize("name", ZENOH_FILES)
def test_every_zenoh_configuration_in_deploy_is_valid(name):
    config = load_config_file(str(DEPLOY / "zenoh" / name))  # BusError if zenoh cannot read it
    assert json.loads(config.get_json("mode")) == name.removesuffix(".json5").rsplit("-", 1)[1]  # as it is named


def test_a_client_from_the_one_host_file_reaches_a_router_and_a_bad_file_is_one_clear_error(tmp_path):
    endpoint = free_tcp_endpoint()
    rd = RunDir(tmp_path / "run")
    router_settings = router_config(rd, "deploytest", [endpoint])  # a run's router: it wants the agent's login
    _user, password = rd.bus_login("agent")
    client_file = tmp_path / "client.json5"
    client_file.write_text((DEPLOY / "zenoh" / "one-host-client.json5").read_text()
                           .replace("tcp/127.0.0.1:7447", endpoint).replace("THE-RUN-S-AGENT-PASSWORD", password))
    with Bus(router_settings, name="router") as router:
        got = []
        key = keys.command("deploytest", 1)
        router.subscribe(key, lambda _key, payload: got.append(bytes(payload)))
        with Bus(BusConfig(mode="client", config_file=str(client_file)), name="client") as client:
            wait_until(lambda: (client.put(key, b"hello"), got)[1], 5, "a message through the file's endpoint")
    assert got[0] == b"hello"
    (tmp_path / "bad.json5").write_text("{ mode: 'client', connect: { endpoints: [ }")
    with pytest.raises(BusError) as err:
        load_config_file(str(tmp_path / "bad.json5"))
    assert "bad.json5" in str(err.value) and "\n" not in str(err.value)


def _realtime_run(swarm_run, tmp_path: Path):
    endpoint = free_tcp_endpoint()
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "1", "--clock", "realtime", "--duration", "12", "--listen", endpoint,
                     "--run-dir", str(run_dir))
    wait_until(lambda: (run_dir / "run.json").exists(), 30, "run.json")
    run_id = json.loads((run_dir / "run.json").read_text())["run_id"]
    world_log = run_dir / "logs" / "world.log"
    wait_until(lambda: world_log.exists() and "event world_started" in world_log.read_text(), 30, "the world ticking")
    return proc, run_dir, run_id, endpoint


def test_launch_agents_starts_each_line_s_agent_and_they_fly(swarm_run, tmp_path):
    proc, run_dir, _run_id, endpoint = _realtime_run(swarm_run, tmp_path)
    agents = tmp_path / "agents.txt"
    # (drone 11 neither starts nor ends 0.2 m under drone 0, which flies 1,0,1 to -1,0,1: 0.28 m apart, in
    # its wake, the two still jostled at the end of a CI run)
    agents.write_text("# two drones from 'other hosts'\nhost-a 10 0,1.2,1.2 0,-1.2,1.2\n\nhost-b 11 1.2,0.8,0.8 -1.2,-0.8,0.8\n")
    env = dict(os.environ, SWARM_SSH="local", SWARM_REMOTE_CMD=f"{sys.executable} -m swarm.cli",
               SWARM_LOG_DIR=str(tmp_path / "agent-logs"))
    launched = subprocess.run([str(DEPLOY / "launch-agents.sh"), endpoint, str(run_dir), str(agents)], env=env,
                              capture_output=True, text=True, timeout=60)
    assert launched.returncode == 0, launched.stdout + launched.stderr
    assert proc.wait(60) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["reached_goal"].get("10") and s["reached_goal"].get("11"), s["reached_goal"]
    assert s["collisions"] == 0
    assert "exits: shutdown" in (tmp_path / "agent-logs" / "agent-10.log").read_text()


def test_an_agent_joins_through_the_run_s_client_file_and_not_without_a_login(swarm_run, tmp_path):
    proc, run_dir, run_id, endpoint = _realtime_run(swarm_run, tmp_path)
    refused = subprocess.run(swarm_cmd("agent", "--connect", endpoint, "--run", run_id, "--id", "8",
                                       "--start=1,1.2,1.2", "--goal=1,-1.2,1.2"),
                             cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "log in" in refused.stderr, refused.stderr[-2000:]
    client_file = tmp_path / "agent-client.json5"  # as if copied to another host
    client_file.write_bytes((run_dir / "agent-client.json5").read_bytes())
    joined = subprocess.run(swarm_cmd("agent", "--zenoh-config", str(client_file), "--run", run_id, "--id", "7",
                                      "--start=0,1.2,1.2", "--goal=0,-1.2,1.2"),
                            cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert joined.returncode == 0, joined.stderr[-2000:]
    assert proc.wait(60) == 0, proc.output()[-3000:]
    assert load_summary(run_dir)["reached_goal"].get("7"), load_summary(run_dir)["reached_goal"]


def test_the_launcher_refuses_a_bad_line_in_one_line(tmp_path):
    agents = tmp_path / "agents.txt"
    agents.write_text("host-a 10 0,1,1\n")
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "run.json").write_text(json.dumps({"run_id": "r"}))
    (run_dir / "agent-client.json5").write_text("{}")
    result = subprocess.run([str(DEPLOY / "launch-agents.sh"), "tcp/127.0.0.1:1", str(run_dir), str(agents)],
                            capture_output=True, text=True, timeout=30, env=dict(os.environ, SWARM_SSH="local"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "expected '<host> <id> <start x,y,z> <goal x,y,z>'" in result.stderr
