"""A swarm whose agents cannot all join in time fails to start, in one line, instead of flying part of it."""

from __future__ import annotations

import json
import re

import pytest

from swarm.services.supervisor import JOIN_TIMEOUT_ENV
from tests.helpers import load_summary

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]


def test_agents_that_cannot_join_in_time_fail_the_start_with_the_counts(swarm_run, tmp_path, monkeypatch):
    # two agents do not both import, build their QPs and join in half a second (on a quick moment one
    # may): the join cannot complete
    monkeypatch.setenv(JOIN_TIMEOUT_ENV, "0.5")
    run_dir = tmp_path / "run"
    proc = swarm_run("--drones", "2", "--until-done", "--run-dir", str(run_dir))
    proc.wait(120, expect=1)
    s = load_summary(run_dir)
    assert s["success"] is False and "\n" not in s["reason"], s["reason"]
    assert re.match(r"only [01] of 2 agents joined within \d+\.\d s \(\d had connected\)", s["reason"]), s["reason"]
    assert f"{JOIN_TIMEOUT_ENV}=SECONDS" in s["reason"]
    assert s["startup_s"] is None and s["sim_time_s"] == 0  # time never started: no drone flew
    assert " ".join(s["reason"].split()) in " ".join(proc.output().split())  # `swarm up` says so
    world = json.loads((run_dir / "world_stats.json").read_text())
    assert world["ticks"] == 0 and world["stop_reason"] == "start-up failed", world
