"""Overload is never a collision: realtime flight on a machine that falls behind, with real processes.
A realtime swap8 flown while two busy loops take both cores, a clock at a fixed fraction of real time,
and `--speed auto`, which measures before it flies and reports what it flew."""

from __future__ import annotations

import subprocess
import sys

import pytest

from swarm.core.choices import ExitCode
from tests.helpers import load_summary

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

# one busy loop per core for at most this long (the test stops them sooner): a load that always ends
BUSY_LOOP = "import time\nend = time.monotonic() + {seconds}\nwhile time.monotonic() < end:\n    pass\n"


def busy_loops(count: int, seconds: float) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", BUSY_LOOP.format(seconds=seconds)]) for _ in range(count)]


def test_a_realtime_swap8_on_a_machine_taken_by_two_busy_loops_touches_nobody(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    loops = busy_loops(2, seconds=150.0)
    try:
        proc = swarm_run("--scenario", "swap8", "--clock", "realtime", "--until-done", "--duration", "60",
                         "--run-dir", str(run_dir))
        code = proc.popen.wait(200)  # success or not (a machine this busy may not arrive): safety is the point
        assert code in (ExitCode.OK, ExitCode.FAILURE), proc.output()[-3000:]
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()
    s = load_summary(run_dir)
    assert all(loop.returncode is not None for loop in loops)
    assert s["collisions"] == 0, (s["contacts"], s["min_separation_m"])
    assert s["min_separation_m"] >= 0.15, s["min_separation_m"]
    assert s["speed"]["setting"] == 1.0 and s["speed"]["final"] == 1.0  # strict: it never slows the clock
    assert s["lateness_planned_s"]["max"] is not None


def test_a_clock_at_half_speed_flies_half_as_fast_as_real_time_and_says_so(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", "swap4", "--clock", "realtime", "--speed", "0.5", "--until-done",
                     "--run-dir", str(run_dir))
    proc.wait(120)
    s = load_summary(run_dir)
    assert s["success"] and s["collisions"] == 0 and s["min_separation_m"] >= 0.18
    speed = s["speed"]
    assert speed["setting"] == 0.5 and speed["final"] == 0.5 and speed["changes"] == []
    assert 0.4 <= speed["flown"] <= 0.52, speed  # a world that falls behind flies slower, never faster
    assert "realtime speed 0.5: flew" in proc.output()


def test_speed_auto_measures_the_tick_cost_first_then_flies_at_most_real_time(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", "swap4", "--clock", "realtime", "--speed", "auto", "--until-done",
                     "--run-dir", str(run_dir))
    proc.wait(120)
    s = load_summary(run_dir)
    assert s["success"] and s["collisions"] == 0 and s["min_separation_m"] >= 0.18
    speed = s["speed"]
    assert speed["setting"] == "auto" and speed["tick_cost_ms"] > 0
    first = speed["changes"][0]
    assert first["t_s"] == pytest.approx(2.0) and 0.05 <= first["speed"] <= 1.0
    assert [c["speed"] for c in speed["changes"]] == sorted((c["speed"] for c in speed["changes"]), reverse=True)
    assert speed["final"] == speed["changes"][-1]["speed"]


def test_speed_without_the_realtime_clock_is_a_one_line_error(tmp_path):
    out = subprocess.run([sys.executable, "-m", "swarm.cli", "up", "--scenario", "swap4", "--speed", "0.5"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stderr.strip().count("\n") == 0, out.stderr
    assert "--speed needs --clock realtime" in out.stderr and not (tmp_path / "runs").exists()
    bad = subprocess.run([sys.executable, "-m", "swarm.cli", "up", "--clock", "realtime", "--speed", "2"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--speed" in bad.stderr and "[0.05, 1]" in bad.stderr, bad.stderr
