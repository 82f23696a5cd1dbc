"""The product: `swarm up` with real processes, zenoh on loopback, PyBullet physics and a rerun recording."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from swarm.core.scenario import load_scenario
from swarm.recording.reader import entity_paths, read_component, verify
from tests.helpers import load_states, load_summary, scenario_file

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
    assert {"world/drones", "world/trails", "world/plans", "world/paths"} <= paths, sorted(paths)
    assert {f"world/planes/{i}" for i in range(4)} <= paths, sorted(paths)  # one mesh per drone colour
    assert {f"plots/solve_ms/{i}" for i in range(4)} <= paths
    assert {"world/goals", "plots/min_separation", "events"} <= paths
    rows = read_component(run_dir / "recording.rrd", "world/plans", "LineStrips3D:strips")
    assert max(len(strips) for _, strips in rows) == 4  # every drone's plan, one entity
    assert (run_dir / "scenario.toml").exists() and (run_dir / "logs" / "world.log").exists()


@pytest.mark.parametrize("clock", ["lockstep", "pipelined"])
def test_runs_of_the_same_scenario_on_a_stepped_clock_fly_the_same_trajectories(swarm_run, tmp_path, clock):
    """Either stepped clock: lockstep, and pipelined, where the world steps while the agents solve
    and every command flies one tick after the states it answers."""
    runs = []
    for name in ("a", "b"):
        run_dir = tmp_path / name
        proc = swarm_run("--scenario", "crossing-soft", "--duration", "4", "--clock", clock, "--run-dir", str(run_dir))
        # crossing-soft for 4 s: both drones give way, pass and are at their goals after about 3.3 s (in
        # lockstep every run is this run), so the run succeeds: exit 0 (success = every goal reached, no
        # contact) and no collision. Trajectories of a failed run would prove nothing about determinism.
        assert proc.wait(120) == 0, proc.output()[-2000:]
        s = load_summary(run_dir)
        assert s["success"] is True and s["reason"] == "duration reached", s["reason"]
        assert s["collisions"] == 0 and s["contacts"] == [], s["contacts"]
        assert all(s["reached_goal"].values()) and len(s["reached_goal"]) == 2, s["reached_goal"]
        lead = 1 if clock == "pipelined" else 0  # how far past its state every plan started
        assert s["planned_ahead_ticks"] == {"0": {"mean": lead, "max": lead}, "1": {"mean": lead, "max": lead}}
        assert s["deadline_misses"] == 0 and s["watchdog_trips"] == 0 and s["faults"] == [], s["faults"]
        runs.append(load_states(run_dir))
    a, b = runs
    assert a.ids == b.ids == [0, 1]
    for drone_id in a.ids:
        drone_a, drone_b = a.rows_of(drone_id), b.rows_of(drone_id)
        assert drone_a.shape == drone_b.shape and len(drone_a) >= 95  # 4 s at 24 Hz
        np.testing.assert_allclose(drone_a.select("x", "y", "z"), drone_b.select("x", "y", "z"), atol=1e-9)
    # and they did move (the comparison is not of two idle drones)
    assert np.ptp(a.rows_of(0).column("x")) > 0.5


def test_the_loop_goes_through_pybullet_physics_a_heavier_drone_sags_first(swarm_run, scenario_variant, tmp_path):
    """The world flies a drone 20 % heavier than the MPC's model: it sinks until the disturbance
    observer has learnt the missing thrust, then climbs back, while a nominal drone in the same spot
    stays put. With nominal thrust it would fall g/6: 7 m in 3 s."""
    nominal = scenario_file("hover-nominal")  # one drone of the model's mass, 27 g, holding (0, 0, 1)
    (drone,) = load_scenario(nominal).drones
    heavy = scenario_variant("hover-nominal", name="heavy", drones=[dataclasses.replace(drone, mass_kg=0.0324)])
    z, vz = {}, {}
    for name, path in (("nominal", nominal), ("heavy", heavy)):
        run_dir = tmp_path / name
        proc = swarm_run("--scenario", str(path), "--run-dir", str(run_dir))
        proc.wait(120)
        rows = load_states(run_dir).rows_of(0)
        z[name], vz[name] = rows.column("z"), rows.column("vz")
    sag_heavy = 1.0 - z["heavy"].min()
    sag_nominal = 1.0 - z["nominal"].min()
    assert sag_nominal < 0.005, sag_nominal
    assert 0.005 < sag_heavy < 0.06, sag_heavy  # the model does not know the mass: physics does
    assert abs(vz["heavy"][-48:]).max() < 0.01  # caught: it hovers again
    assert abs(z["heavy"][-1] - 1.0) < 0.3 * sag_heavy  # and, offset-free, back where it should be


def test_thirty_two_drones_cross_one_point_apart_and_none_is_taken_for_hung(swarm_run, tmp_path):
    """The dense case: 32 drones on a circle swap through its centre, 32 agents on this machine's cores.
    Lockstep is deterministic, so the separation is the control's, not the machine's luck."""
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "32", "--until-done", "--quiet", "--run-dir", str(run_dir))
    code = proc.wait(220)
    assert code == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0 and all(s["reached_goal"].values()), s["reason"]
    assert s["min_separation_m"] >= 0.18, s["separation_breaches"]  # 0.9 of the 0.2 m safety radius
    breaches = s["separation_breaches"]
    if breaches["pair_ticks"]:  # reported, worst pair and all
        assert breaches["worst_m"] == s["min_separation_m"] and len(breaches["worst_pair"]) == 2
    # a slow agent is not a hung one: nothing was faulted, so nothing may be held
    assert not [f for f in s["faults"] if f["kind"] in ("agent_silent", "agent_late")], s["faults"]
    assert s["deadline_misses"] == 0


def test_the_paper_s_regular_mpc_with_its_terminal_set_flies_to_its_goal_in_pybullet(swarm_run, tmp_path):
    """scenario `regular`: the fixed-target MPC, no path, the terminal set hard on the last stage."""
    run_dir = tmp_path / "run"
    proc = swarm_run("--scenario", "regular", "--until-done", "--run-dir", str(run_dir))
    assert proc.wait(120) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["reached_goal"] == {"0": True} and s["qp_failures"] == 0, s["reason"]
    log = (run_dir / "logs" / "agent-0.log").read_text()
    line = next(line for line in log.splitlines() if "terminal set:" in line)
    solves = int(line.split("terminal set: ")[1].split()[0])
    assert solves >= 48 and line.endswith(f"{solves} solves, 0 with the last stage outside it"), line
    # the recording draws the set at the drone's goal: three slices through it (x-y, x-z, y-z)
    strips = read_component(run_dir / "recording.rrd", "world/terminal_sets", "LineStrips3D:strips", timeline="tick")
    assert strips and len(strips[-1][1]) == 3, strips[:1]
