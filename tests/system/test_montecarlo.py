"""`swarm study montecarlo`: random transitions flown by the real system through a real dask LocalCluster
(and through local runner processes), judged, compared, replayed; timeouts and Ctrl-C leave nothing behind."""

from __future__ import annotations

import csv
import io
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from swarm.analysis.executor import runner_pids
from swarm.services.processes import pid_alive
from swarm.shell.runtime import RunDir
from tests.system.processes import kill_run_processes, swarm_cmd

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _montecarlo(tmp_path, name: str, *flags: str, timeout_s: float = 240) -> tuple:
    out = tmp_path / name
    try:
        done = subprocess.run(swarm_cmd("study", "montecarlo", "--out", str(out), *flags), cwd=tmp_path,
                              capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)
    finally:
        kill_run_processes(tmp_path)
    return out, done


def _rows(out) -> list[dict]:
    lines = [line for line in (out / "montecarlo.csv").read_text().splitlines() if not line.startswith("#")]
    return list(csv.DictReader(io.StringIO("\n".join(lines))))


def _nothing_left(out) -> None:
    """No runner and no process of any run of the study is still alive."""
    alive = [pid for pid in runner_pids(out) if pid_alive(pid)]
    for run_dir in (out / "runs").iterdir():
        alive += [p["pid"] for p in RunDir(run_dir).processes() if pid_alive(p.get("pid"))]
    assert not alive, alive


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_two_settings_fly_the_same_transitions_on_a_local_cluster_and_again_the_same_in_runner_processes(tmp_path):
    # one transition per setting: what is compared is the same transition flown under both settings and
    # then again by the other executor (a second one doubled the test's minute and showed nothing more)
    flags = ("--drones", "2", "--count", "1", "--seed", "3", "--set", "mpc.constraints=soft",
             "--set", "mpc.constraints=hard mpc.horizon=15")
    out, done = _montecarlo(tmp_path, "dask", *flags)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "local dask cluster" in done.stdout
    rows = _rows(out)
    assert sorted((r["setting"], r["run"]) for r in rows) == [
        ("mpc.constraints=hard mpc.horizon=15", "0"), ("mpc.constraints=soft", "0")]
    # the same run is the same transition in both settings, flown with each setting's keys
    soft, hard = (json.loads((out / "runs" / f"s{k}-run0000" / "case.json").read_text()) for k in (0, 1))
    soft_toml, hard_toml = ((out / "scenarios" / f"s{k}-run0000.toml").read_text() for k in (0, 1))
    assert soft["scenario"] != hard["scenario"]
    assert soft_toml.split("[[drones]]", 1)[1] == hard_toml.split("[[drones]]", 1)[1]
    assert 'constraints = "hard"' in hard_toml and "horizon = 15" in hard_toml
    for row in rows:
        assert row["success"] == "True", row
        assert float(row["min_separation_m"]) > 0.15  # the planes kept them apart (safety radius 0.2 m)
    study_md = (out / "study.md").read_text()
    assert "| 95 % low |" in study_md and "| success difference |" in study_md
    for name in ("montecarlo_min_separation.png", "montecarlo_time_to_goal.png"):
        data = (out / name).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 5_000, name
    _nothing_left(out)

    # lockstep: the same seeds give the same runs, whoever flies them
    again, done = _montecarlo(tmp_path, "processes", *flags, "--cluster", "processes", "--jobs", "1")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert "local runner process" in done.stdout
    key = lambda r: (r["setting"], r["run"])  # noqa: E731
    figures = ("success", "min_separation_m", "time_to_goal_s", "collisions", "breaches")
    assert {key(r): [r[f] for f in figures] for r in _rows(again)} == {key(r): [r[f] for f in figures] for r in rows}


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_failed_run_keeps_its_scenario_and_replays_to_the_same_failure(tmp_path):
    out, done = _montecarlo(tmp_path, "short", "--drones", "2", "--count", "1", "--set", "world.duration_s=1.0",
                            "--cluster", "processes")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (row,) = _rows(out)
    assert row["success"] == "False" and "did not reach their goal" in row["reason"], row
    failure = out / "failures" / "s0-run0000.toml"
    assert failure.is_file() and "# replay: swarm up --scenario" in failure.read_text()
    replay_dir = tmp_path / "replay"
    try:
        replay = subprocess.run(swarm_cmd("up", "--scenario", str(failure), "--until-done", "--quiet", "--run-dir",
                                          str(replay_dir)), cwd=tmp_path, capture_output=True, text=True, timeout=120,
                                stdin=subprocess.DEVNULL)
    finally:
        kill_run_processes(tmp_path)
    assert replay.returncode == 1, replay.stdout[-2000:] + replay.stderr[-2000:]
    summary = json.loads((replay_dir / "summary.json").read_text())
    assert summary["reason"] == row["reason"]
    assert f"{summary['min_separation_m']:.6g}" == row["min_separation_m"]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_run_over_its_timeout_is_a_failed_row_and_leaves_no_process(tmp_path):
    out, done = _montecarlo(tmp_path, "hung", "--drones", "2", "--count", "1", "--run-timeout", "1")
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    (row,) = _rows(out)
    assert row["success"] == "False" and row["reason"] == "timed out after 1 s", row
    assert (out / "failures" / "s0-run0000.toml").is_file()
    assert "| timed out / crashed |" in (out / "study.md").read_text()
    _nothing_left(out)


def _start_until_flying(tmp_path, out, *flags: str) -> subprocess.Popen:
    """`swarm study montecarlo` started in the background, returned once its first run's world is up."""
    proc = subprocess.Popen(swarm_cmd("study", "montecarlo", "--drones", "2", "--out", str(out), *flags), cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True)
    deadline = time.monotonic() + 120
    while not any((out / "runs").glob("*/procs/world.json")):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise AssertionError(f"no run started: {proc.communicate()[0][-2000:]}")
        time.sleep(0.1)
    return proc


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_ctrl_c_cancels_the_study_and_leaves_no_process_behind(tmp_path):
    out = tmp_path / "cancelled"
    proc = _start_until_flying(tmp_path, out, "--count", "6", "--jobs", "1")
    try:
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
        assert proc.returncode == 130, output[-2000:]
        _nothing_left(out)
        assert len(list((out / "runs").iterdir())) < 6  # the queued runs never started
    finally:
        if proc.poll() is None:
            proc.kill()
        kill_run_processes(tmp_path)


def test_montecarlo_flags_on_another_study_and_a_bad_setting_are_usage_errors(tmp_path):
    for args, words in ((("study", "horizon", "--drones", "3"), "--drones is for swarm study montecarlo"),
                        (("study", "montecarlo", "--set", "mpc.horizon"), "expected SECTION.KEY=VALUE"),
                        (("study", "montecarlo", "--set", "mpc.horizon=0"), "mpc.horizon"),
                        (("study", "montecarlo", "--cluster", "somewhere"), "expected local, processes")):
        done = subprocess.run(swarm_cmd(*args, "--out", str(tmp_path / "x")), cwd=tmp_path, capture_output=True,
                              text=True, timeout=60, stdin=subprocess.DEVNULL)
        assert done.returncode == 2, (args, done.stderr)
        assert words in done.stderr and len(done.stderr.strip().splitlines()) == 1, (args, done.stderr)
    assert not (tmp_path / "x" / "runs").exists() or not any((tmp_path / "x" / "runs").iterdir())


def _parent_pid(pid: int) -> int:
    return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_a_run_whose_worker_is_lost_is_retried_once_on_another(tmp_path):
    out = tmp_path / "lost"
    proc = _start_until_flying(tmp_path, out, "--count", "1", "--jobs", "2")
    try:
        runner = int((out / "runs" / "s0-run0000" / "runner.pid").read_text())
        os.kill(_parent_pid(runner), signal.SIGKILL)  # its dask worker dies mid-run
        output, _ = proc.communicate(timeout=200)
        assert proc.returncode == 0, output[-3000:]
        (row,) = _rows(out)
        assert row["success"] == "True" and row["run_dir"].endswith("s0-run0000.retry1"), row
        assert not pid_alive(runner)  # the orphaned run stopped by itself
        _nothing_left(out)
    finally:
        if proc.poll() is None:
            proc.kill()
        kill_run_processes(tmp_path)


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_an_existing_dask_scheduler_with_two_workers_flies_the_study(tmp_path):
    scheduler_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    started = [subprocess.Popen([*dask, "--host", "127.0.0.1", "--port", "0", "--no-dashboard", "--scheduler-file",
                                 str(scheduler_file)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        deadline = time.monotonic() + 60
        while not scheduler_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(scheduler_file.read_text())["address"]
        started.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--host",
                                         "127.0.0.1", "--nworkers", "2", "--nthreads", "1", "--no-dashboard"],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out, done = _montecarlo(tmp_path, "remote", "--drones", "2", "--count", "2", "--cluster", address)
        assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
        assert f"the dask scheduler at {address}" in done.stdout
        rows = _rows(out)
        assert [r["run"] for r in sorted(rows, key=lambda r: r["run"])] == ["0", "1"]
        assert all(r["success"] == "True" for r in rows), rows
        _nothing_left(out)
    finally:
        for p in reversed(started):
            p.terminate()
        for p in started:
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        kill_run_processes(tmp_path)
