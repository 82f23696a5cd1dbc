"""Crowds: 64 drones through one point, flown by 64 agent processes in lockstep (about two minutes on a
2-core machine, the suite's longest test)."""

from __future__ import annotations

import pytest

from tests.helpers import load_summary

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

HOLDS = ("ground_guard", "agent_late", "agent_silent", "agent_lost")


def test_sixty_four_drones_cross_one_point_without_contact_and_without_a_hold(swarm_run, tmp_path):
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "64", "--until-done", "--duration", "90", "--run-dir", str(run_dir))
    assert proc.wait(540) == 0, proc.output()[-3000:]
    s = load_summary(run_dir)
    assert s["success"] is True and s["collisions"] == 0 and s["contacts"] == [], s["contacts"]
    assert all(s["reached_goal"].values()) and len(s["reached_goal"]) == 64
    assert s["min_separation_m"] >= 0.18, s["min_separation_m"]
    # the firmware never had to take a drone from its pilot (a dive it would catch, a late or silent agent)
    assert [f for f in s["faults"] if f["kind"] in HOLDS] == [], s["faults"]
    assert min(s["path_length_m"].values()) > 9.5  # they really crossed the circle (radius 5.1 m)
