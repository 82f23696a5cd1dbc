"""The smaller commands: scenarios, view, the benchmarks' JSON shape (not their speed)."""

from __future__ import annotations

import json
import os
import subprocess

import pytest

from tests.system.processes import swarm_cmd

pytestmark = [pytest.mark.timeout(300)]


def run(tmp_path, *args, timeout=240):
    return subprocess.run(swarm_cmd(*args), cwd=tmp_path, capture_output=True, text=True, timeout=timeout)


def test_scenarios_lists_the_built_ins(tmp_path):
    result = run(tmp_path, "scenarios")
    assert result.returncode == 0
    names = {line.split()[0] for line in result.stdout.splitlines() if line.strip()}
    assert {"hover", "crossing-soft", "crossing-hard", "swap4", "swap16"} <= names


def test_view_without_a_recording_is_a_one_line_error(tmp_path):
    result = run(tmp_path, "view", str(tmp_path / "nothing.rrd"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "nothing.rrd" in result.stderr


def test_view_without_a_display_says_so_in_one_line_instead_of_the_viewer_s_crash(tmp_path):
    recording = tmp_path / "some.rrd"
    recording.write_bytes(b"")  # not opened: the display is checked first
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run(swarm_cmd("view", str(recording)), cwd=tmp_path, capture_output=True, text=True,
                            timeout=60, env=env)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "no display" in result.stderr and "some.rrd" in result.stderr


def test_commands_that_need_a_run_say_so_when_there_is_none(tmp_path):
    for args in (["ls"], ["down"], ["kill", "3"], ["add", "--start=0,0,1", "--goal=1,0,1"]):
        result = run(tmp_path, *args)
        assert result.returncode == 2, (args, result.stderr)
        assert "no run" in result.stderr and len(result.stderr.strip().splitlines()) == 1


def test_bench_mpc_prints_one_json_object_with_the_agreed_fields(tmp_path):
    result = run(tmp_path, "bench", "mpc", "--horizon", "10", "--neighbours", "3", "--steps", "30", "--json")
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    assert out["horizon"] == 10 and out["neighbours"] == 3 and out["steps"] == 30
    assert {"p50_ms", "p99_ms", "max_ms", "iterations_p50"} <= out["ours"].keys()
    assert 0 < out["ours"]["p50_ms"] <= out["ours"]["p99_ms"] <= out["ours"]["max_ms"]
    assert out["ours"]["failures"] == 0


@pytest.mark.slow
def test_bench_swarm_prints_one_row_per_drone_count(tmp_path):
    result = run(tmp_path, "bench", "swarm", "--drones", "1,2", "--duration", "2", "--json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)["results"]
    assert [r["drones"] for r in rows] == [1, 2]
    for r in rows:
        assert r["real_time_factor"] > 0 and r["collisions"] == 0
        assert {"world", "agents_mean"} <= r["cpu_s"].keys() and {"world", "agents_max"} <= r["rss_mb"].keys()
        assert r["solve_ms"]["p50"] is not None
