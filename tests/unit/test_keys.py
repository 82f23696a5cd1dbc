"""Key layout and validation (swarm.protocol.keys)."""

import pytest

from swarm.protocol import keys
from swarm.protocol.keys import KeyFormatError


def test_layout():
    run = "r-1_A"
    assert keys.states(run) == "swarm/r-1_A/world/states"
    assert keys.command(run, 7) == "swarm/r-1_A/agents/7/command"
    assert keys.plan(run, 0) == "swarm/r-1_A/agents/0/plan"
    assert keys.all_plans(run) == "swarm/r-1_A/agents/*/plan"
    assert keys.all_commands(run) == "swarm/r-1_A/agents/*/command"
    assert keys.join(run) == "swarm/r-1_A/world/join"
    assert keys.planner(run) == "swarm/r-1_A/planner/path"
    assert keys.events(run) == "swarm/r-1_A/events"
    assert keys.control(run) == "swarm/r-1_A/control"
    assert keys.agent_control(run, 4) == "swarm/r-1_A/agents/4/control"
    assert keys.alive(run, "world") == "swarm/r-1_A/alive/world"
    assert keys.alive(run, "agent", 3) == "swarm/r-1_A/alive/agent/3"
    assert keys.alive_all(run) == "swarm/r-1_A/alive/**"
    assert keys.alive_role(run, "agent") == "swarm/r-1_A/alive/agent/*"
    assert keys.everything(run) == "swarm/r-1_A/**"
    assert keys.run_prefix(run) == "swarm/r-1_A"


@pytest.mark.parametrize(
    "bad", ["", "a/b", "a*", "**", "a b", "é", "a$", "a?b", "x#", "a" * 65, None, 3, b"run"]
)
def test_bad_run_ids(bad):
    with pytest.raises(KeyFormatError):
        keys.states(bad)
    with pytest.raises(ValueError):  # KeyFormatError is a ValueError
        keys.everything(bad)


@pytest.mark.parametrize("bad", ["", "agent/1", "*", "a.b", None, 5])
def test_bad_roles(bad):
    with pytest.raises(KeyFormatError):
        keys.alive("run", bad)


@pytest.mark.parametrize("bad", [-1, True, 1.0, "3", None])
def test_bad_drone_ids(bad):
    with pytest.raises(KeyFormatError):
        keys.command("run", bad)
    if bad is not None:  # None means "no id" for liveliness keys
        with pytest.raises(KeyFormatError):
            keys.alive("run", "agent", bad)


def test_parse_alive_round_trip():
    assert keys.parse_alive(keys.alive("run", "agent", 12)) == ("agent", 12)
    assert keys.parse_alive(keys.alive("run", "world")) == ("world", None)
    assert keys.parse_run_id(keys.alive("run9", "planner")) == "run9"


@pytest.mark.parametrize(
    "bad",
    [
        "swarm/run/alive",
        "swarm/run/alive/agent/1/x",
        "swarm/run/alive/agent/-1",
        "swarm/run/alive/agent/01",
        "swarm/run/alive/agent/x",
        "swarm/run/alive/a*/1",
        "swarm/run/world/states",
        "other/run/alive/agent/1",
        "swarm/r*n/alive/agent/1",
        "",
        None,
    ],
)
def test_parse_alive_rejects(bad):
    with pytest.raises(KeyFormatError):
        keys.parse_alive(bad)


def test_parse_agent_key():
    assert keys.parse_agent_key(keys.command("run", 5)) == 5
    assert keys.parse_agent_key(keys.plan("run", 1023)) == 1023
    for bad in [
        "swarm/run/agents/x/plan",
        "swarm/run/agents/5",
        "swarm/run/agents/5/",
        "swarm/run/agents/5/plan/extra",
        "swarm/run/world/states",
        keys.all_plans("run"),
    ]:
        with pytest.raises(KeyFormatError):
            keys.parse_agent_key(bad)
