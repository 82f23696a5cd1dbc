"""Join/leave churn: what a drone's agent costs the long-lived processes is given back when it leaves."""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path

import pytest

from tests.helpers import wait_until
from tests.system.processes import swarm_cmd

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

CYCLES = 12


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise AssertionError(f"no VmRSS for pid {pid}")


def _pids(run_dir: Path) -> dict[str, int]:
    procs = {name: json.loads((run_dir / "procs" / f"{name}.json").read_text())["pid"] for name in ("world", "recorder")}
    procs["supervisor"] = json.loads((run_dir / "run.json").read_text())["supervisor_pid"]
    return procs


def test_memory_stays_flat_while_an_agent_joins_and_leaves_again_and_again(swarm_run, tmp_path):
    """Each join and leave cost the world, the recorder and the supervisor ~17 MB that never came back
    (zenoh's shared-memory pool of the agent, mapped by every receiver). A few MB of growth after the
    first cycles (allocator warm-up) is allowed; 17 MB per cycle is not."""
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "2", "--clock", "realtime", "--duration", "600", "--run-dir", str(run_dir))
    wait_until(lambda: (run_dir / "run.json").exists() and (run_dir / "procs" / "recorder.json").exists(), 60,
               "the run's processes")
    pids = _pids(run_dir)
    rss: list[dict[str, float]] = []
    for cycle in range(CYCLES):
        added = subprocess.run(swarm_cmd("add", "--run", str(run_dir), "--id", "7", "--start=0,1.5,1", "--goal=0,-1.5,1"),
                               cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert added.returncode == 0, added.stdout + added.stderr
        time.sleep(1.0)  # it flies: plans, path, commands
        left = subprocess.run(swarm_cmd("kill", "--run", str(run_dir), "7"), cwd=tmp_path, capture_output=True,
                              text=True, timeout=60)
        assert left.returncode == 0, left.stderr
        wait_until(lambda: "leave" in _events_of_7(run_dir, cycle), 30, f"drone 7 leaving (cycle {cycle})")
        rss.append({name: _rss_mb(pid) for name, pid in pids.items()})
    assert proc.popen.poll() is None, "the run ended during the churn"
    for name in pids:
        growth = rss[-1][name] - rss[2][name]
        assert growth < 8.0, f"{name}: {rss[2][name]:.0f} MB after cycle 3, {rss[-1][name]:.0f} MB after {CYCLES}: {rss}"


def _events_of_7(run_dir: Path, cycle: int) -> list[str]:
    """The kinds of drone 7's join/leave events in the world log, from the cycle's join on."""
    kinds = [line.split("event ", 1)[1].split()[0] for line in (run_dir / "logs" / "world.log").read_text().splitlines()
             if "event " in line and " drone 7:" in line and ("event join" in line or "event leave" in line
                                                              or "event rejoin" in line)]
    return kinds[2 * cycle:]


def test_bench_soak_churns_a_run_and_reports_memory_per_process(tmp_path):
    out = subprocess.run(swarm_cmd("bench", "soak", "--drones", "1", "--duration", "24", "--join-every", "4",
                                   "--json", "--plot", str(tmp_path / "soak.png")),
                         cwd=tmp_path, capture_output=True, text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-3000:]
    result = json.loads(out.stdout)
    churn = result["churn"]
    assert churn["joins"] >= 4 and churn["leaves"] >= 2 and churn["kills"] >= 1 and churn["rejoins"] >= 1, churn
    assert churn["failed_starts"] == 0, churn
    for name in ("world", "recorder", "supervisor"):
        rss = result["rss"][name]
        assert 20 < rss["start_mb"] < 2000 and rss["mb_per_join"] is not None, (name, rss)
    assert result["summary"]["collisions"] == 0 and result["recording_bytes"] > 0
    assert len(result["samples"]) >= 15 and result["sample_columns"][0] == "t_s"
    assert (tmp_path / "soak.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bench_soak_refuses_bad_flags_in_one_line(tmp_path):
    for flags, words in ((["--join-every", "1"], "--join-every"), (["--drones", "99"], "--drones"),
                         (["--plot", "x.txt"], "--plot")):
        out = subprocess.run(swarm_cmd("bench", "soak", *flags), cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and words in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
