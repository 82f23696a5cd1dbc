"""The product: `swarm up` with real processes, zenoh on loopback, PyBullet physics and a rerun recording."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.recording.reader import entity_paths, verify

from .conftest import load_states, load_summary

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]


def test_four_drones_swap_until_done_and_the_recording_holds_everything(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "4", "--until-done", "--run-dir", str(run_dir))
    code = proc.wait(180)
    out = proc.output()
    assert code == 0, out[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0, s
    assert s["drones"] == 4 and all(s["reached_goal"].values()), s["reached_goal"]
    assert s["min_separation_m"] >= 0.18, s["min_separation_m"]
    assert s["qp_failures"] == 0 and s["solve_ms"]["p50"] is not None
    for key in ("run_id", "scenario", "clock", "sim_time_s", "wall_time_s", "real_time_factor", "time_to_goal_s",
                "fallbacks", "deadline_misses", "faults", "recording"):
        assert key in s
    # the drones really crossed: every one travelled at least the 2 m diameter
    assert min(s["path_length_m"].values()) > 1.9
    ok, text = verify(run_dir / "recording.rrd")
    assert ok, text
    paths = entity_paths(run_dir / "recording.rrd")
    for i in range(4):
        for suffix in ("", "/trail", "/plan", "/planes"):
            assert f"world/drones/{i}{suffix}" in paths, sorted(paths)
        assert f"plots/solve_ms/{i}" in paths
    assert {"world/goals", "plots/min_separation", "events"} <= paths
    assert (run_dir / "scenario.toml").exists() and (run_dir / "logs" / "world.log").exists()


def test_lockstep_runs_of_the_same_scenario_fly_the_same_trajectories(swarm_run, tmp_path):
    runs = []
    for name in ("a", "b"):
        run_dir = tmp_path / name
        proc = swarm_run("--scenario", "crossing-soft", "--duration", "4", "--run-dir", str(run_dir))
        assert proc.wait(120) == 0 or load_summary(run_dir)["collisions"] == 0, proc.output()[-2000:]
        runs.append(load_states(run_dir))
    a, b = runs
    assert a.keys() == b.keys() and len(a) == 2
    for drone_id in a:
        assert a[drone_id].shape == b[drone_id].shape and len(a[drone_id]) >= 190
        np.testing.assert_allclose(a[drone_id][:, 3:6], b[drone_id][:, 3:6], atol=1e-9)
    # and they did move (the comparison is not of two idle drones)
    assert np.ptp(a[0][:, 3]) > 0.5


def test_the_loop_goes_through_pybullet_physics_a_heavier_drone_sags_first(swarm_run, tmp_path):
    """The world flies a drone 20 % heavier than the MPC's model: it sinks until the disturbance
    observer has learnt the missing thrust, then climbs back, while a nominal drone in the same spot
    stays put. With nominal thrust it would fall g/6: 7 m in 3 s."""
    common = "[world]\nduration_s = 3.0\n[planner]\nalgorithm = \"straight\"\n"
    z = {}
    for name, mass in (("nominal", 0.027), ("heavy", 0.0324)):
        path = tmp_path / f"{name}.toml"
        path.write_text(f'name = "{name}"\n{common}[[drones]]\nid = 0\nstart = [0.0, 0.0, 1.0]\n'
                        f'goal = [0.0, 0.0, 1.0]\nmass_kg = {mass}\n')
        run_dir = tmp_path / name
        proc = swarm_run("--scenario", str(path), "--run-dir", str(run_dir))
        proc.wait(120)
        z[name] = load_states(run_dir)[0][:, [5, 8]]  # z, vz
    sag_heavy = 1.0 - z["heavy"][:, 0].min()
    sag_nominal = 1.0 - z["nominal"][:, 0].min()
    assert sag_nominal < 0.005, sag_nominal
    assert 0.005 < sag_heavy < 0.06, sag_heavy  # the model does not know the mass: physics does
    assert abs(z["heavy"][-48:, 1]).max() < 0.01  # caught: it hovers again
    assert abs(z["heavy"][-1, 0] - 1.0) < 0.3 * sag_heavy  # and, offset-free, back where it should be
