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


def test_version_names_the_installed_package(tmp_path):
    from importlib.metadata import version

    result = run(tmp_path, "--version")
    assert result.returncode == 0 and result.stdout.strip() == f"swarm {version('swarm')}"


def test_ls_lists_the_services_then_the_agents_by_id_as_numbers(tmp_path):
    run_dir = tmp_path / "run"
    (run_dir / "procs").mkdir(parents=True)
    (run_dir / "run.json").write_text(json.dumps({"run_id": "r-ls"}))
    for name, role, drone_id in (("agent-10", "agent", 10), ("agent-2", "agent", 2), ("world", "world", None),
                                 ("agent-1", "agent", 1), ("recorder", "recorder", None)):
        (run_dir / "procs" / f"{name}.json").write_text(json.dumps({"role": role, "id": drone_id, "pid": 999999999}))
    result = run(tmp_path, "ls", "--run", str(run_dir))
    assert result.returncode == 0, result.stderr
    rows = [[cell.strip() for cell in line.split("│")[1:-1]] for line in result.stdout.splitlines() if "│" in line]
    rows = [r for r in rows if r and r[0] in ("agent", "world", "recorder")]
    assert [r[0] for r in rows[:2]] in (["world", "recorder"], ["recorder", "world"]), result.stdout
    assert [r[1] for r in rows if r[0] == "agent"] == ["1", "2", "10"], result.stdout


def test_view_without_a_display_says_so_in_one_line_instead_of_the_viewer_s_crash(tmp_path):
    recording = tmp_path / "some.rrd"
    recording.write_bytes(b"")  # not opened: the display is checked first
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    result = subprocess.run(swarm_cmd("view", str(recording)), cwd=tmp_path, capture_output=True, text=True,
                            timeout=60, env=env)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "no display" in result.stderr and "swarm view --web" in result.stderr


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
def test_bench_swarm_prints_one_row_per_drone_count_and_interface(tmp_path):
    result = run(tmp_path, "bench", "swarm", "--drones", "1,2", "--duration", "2", "--json")
    assert result.returncode == 0, result.stderr
    rows = json.loads(result.stdout)["results"]
    assert [(r["drones"], r["interface"], r["control_hz"]) for r in rows] == [
        (1, "motors", 48), (2, "motors", 48), (1, "attitude", 24), (2, "attitude", 24)]
    for r in rows:
        assert r["real_time_factor"] > 0 and r["collisions"] == 0
        assert {"world", "agents_mean"} <= r["cpu_s"].keys() and {"world", "agents_max"} <= r["rss_mb"].keys()
        assert r["solve_ms"]["p50"] is not None


@pytest.mark.slow
def test_bench_swarm_reports_cpu_per_tick_per_process_with_aero_off_and_on_and_writes_the_plot(tmp_path):
    png = tmp_path / "b.png"
    result = run(tmp_path, "bench", "swarm", "--drones", "1", "--duration", "1", "--interface", "motors@48", "--json",
                 "--plot", str(png), "--aero", "off,on")
    assert result.returncode == 0, result.stderr
    row, with_aero = json.loads(result.stdout)["results"]
    assert (row["aero"], with_aero["aero"]) == (False, True)
    cpu = row["cpu_ms_per_tick"]
    assert set(cpu) == {"world", "agent_p50", "agent_p99", "supervisor", "recorder", "planner"}, cpu
    assert cpu["world"] > 0 and cpu["agent_p50"] > 0 and cpu["agent_p99"] >= cpu["agent_p50"], cpu
    assert all(v is not None and v >= 0 for v in cpu.values()), cpu
    assert 0 < row["cpu_ticks"] <= 48 + 1  # 1 s at 48 Hz, counted from the first tick the supervisor saw
    assert {"world", "recorder", "agents_mean"} <= row["cpu_s"].keys()  # the totals are still there
    data = png.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_bench_swarm_takes_up_to_its_cap_of_drones_and_checks_the_plot_path_before_running(tmp_path, monkeypatch, capsys):
    from swarm.analysis import bench_swarm
    from swarm.cli import parser

    asked = []
    monkeypatch.setattr(bench_swarm, "run", lambda counts, *a, **k: asked.append(counts) or {"results": []})
    monkeypatch.setattr(bench_swarm, "plot", lambda results, path: asked.append(path))
    cap = parser.MAX_BENCH_DRONES
    assert cap == 128  # 128 agents join on 2 cores
    assert parser.main(["bench", "swarm", "--drones", f"1,{cap}", "--json", "--plot", str(tmp_path / "p.png")]) == 0
    assert asked == [[1, cap], tmp_path / "p.png"]
    for bad in (["--drones", str(cap + 1)], ["--drones", "0"], ["--plot", str(tmp_path / "p.svg")],
                ["--plot", str(tmp_path / "missing" / "p.png")], ["--interface", "motors@24"],
                ["--interface", "attitude@7"], ["--interface", "rotors@48"], ["--aero", "on,maybe"]):
        assert parser.main(["bench", "swarm", *bad]) == 2, bad
        assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert asked == [[1, cap], tmp_path / "p.png"]  # nothing ran for a bad flag


def test_terminal_set_prints_the_library_s_report_draws_its_slices_and_caches_the_set(tmp_path):
    from agents.control.config import pilot_config, pilot_terminal_set, terminal_set_report
    from swarm.core.scenario import load_scenario

    env = dict(os.environ, SWARM_CACHE_DIR=str(tmp_path / "cache"))
    done = subprocess.run(swarm_cmd("terminal-set", "--json", "--out", str(tmp_path / "pictures")), cwd=tmp_path,
                          capture_output=True, text=True, timeout=120, env=env)
    assert done.returncode == 0, done.stderr
    report = json.loads(done.stdout)
    config = pilot_config(load_scenario("regular"))
    tset = pilot_terminal_set(config)
    expected = terminal_set_report(config, tset)
    assert report["rows"] == tset.h.shape[0] and report["iterations"] == tset.steps
    assert report["stability"]["ok"] is True and report["stability"]["invariant"] == expected.invariant
    assert abs(report["stability"]["closed_loop_spectral_radius"] - expected.closed_loop_spectral_radius) < 1e-12
    assert 0.3 < report["extent"]["z"] < 0.6 and report["extent"]["x"] > 1.0  # a flat slab at the goal's height
    assert len(list((tmp_path / "cache" / "terminal-sets").glob("*.npz"))) == 1
    for name in ("x-y", "x-z", "y-z"):
        picture = tmp_path / "pictures" / f"slice-{name}.png"
        assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and picture.stat().st_size > 5000
    bad = subprocess.run(swarm_cmd("terminal-set", "--scenario", "nowhere"), cwd=tmp_path, capture_output=True,
                         text=True, timeout=60, env=env)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "nowhere" in bad.stderr, bad.stderr
