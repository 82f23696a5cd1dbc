"""`[[faults]]` in scenarios: parsing, one-line errors naming the key, round trip through to_toml."""

from __future__ import annotations

import pytest

from swarm.core.scenario import FaultSpec, ScenarioError, scenario_from_dict, scenario_from_toml_text, to_toml, with_overrides

DRONES = [{"id": 0, "start": [-1.0, 0, 1], "goal": [1.0, 0, 1]}, {"id": 3, "start": [1.0, 0, 1], "goal": [-1.0, 0, 1]}]


def _with(*faults: dict):
    return scenario_from_dict({"name": "f", "drones": DRONES, "faults": list(faults)}, "f.toml")


def test_every_kind_parses_and_survives_a_round_trip_through_toml():
    scenario = _with(
        {"at_s": 1.0, "kind": "kill", "drone_id": 0},
        {"at_s": 0.5, "kind": "stop", "drone_id": 3, "duration_s": 1.5},
        {"at_s": 3, "kind": "resume", "drone_id": 3},
        {"at_s": 0.0, "kind": "drop", "key": "states", "fraction": 0.1, "delay_ms": 20},
        {"at_s": 2.0, "kind": "delay", "key": "plans", "drone_id": 0, "delay_ms": 40.0, "duration_s": 1.0},
    )
    assert scenario.faults[1] == FaultSpec(0.5, "stop", 3, duration_s=1.5)
    assert scenario.faults[3] == FaultSpec(0.0, "drop", None, "states", 0.1, 20.0)
    assert "[[faults]]" in to_toml(scenario)
    assert scenario_from_toml_text(to_toml(scenario)) == scenario


def test_a_fault_is_active_in_its_window_for_its_drones():
    fault = FaultSpec(2.0, "delay", 0, "plans", delay_ms=40.0, duration_s=1.0)
    assert [fault.active(t) for t in (1.99, 2.0, 2.99, 3.0)] == [False, True, True, False]
    assert fault.applies_to(0) and not fault.applies_to(3)
    forever = FaultSpec(0.0, "drop", None, "states", 0.1)
    assert forever.active(1e6) and forever.applies_to(3)


@pytest.mark.parametrize("fault, needle", [
    ({"at_s": 1.0, "kind": "explode", "drone_id": 0}, "faults[0].kind: unknown fault kind"),
    ({"at_s": -1.0, "kind": "kill", "drone_id": 0}, "faults[0].at_s"),
    ({"kind": "kill", "drone_id": 0}, "faults[0].at_s: missing required key"),
    ({"at_s": 1.0, "kind": "kill"}, "faults[0].drone_id: required for a kill fault"),
    ({"at_s": 1.0, "kind": "kill", "drone_id": 7}, "faults[0].drone_id: no drone 7 in [[drones]]"),
    ({"at_s": 1.0, "kind": "kill", "drone_id": 0, "duration_s": 1.0}, "faults[0].duration_s: only for stop"),
    ({"at_s": 1.0, "kind": "stop", "drone_id": 0, "key": "states"}, "faults[0].key: only for drop and delay"),
    ({"at_s": 1.0, "kind": "drop", "fraction": 0.1}, "faults[0].key: required for a drop fault"),
    ({"at_s": 1.0, "kind": "drop", "key": "radio", "fraction": 0.1}, "faults[0].key: unknown link \"radio\""),
    ({"at_s": 1.0, "kind": "drop", "key": "states"}, "faults[0].fraction: required for a drop fault"),
    ({"at_s": 1.0, "kind": "drop", "key": "states", "fraction": 1.5}, "faults[0].fraction: must be a finite number in (0, 1]"),
    ({"at_s": 1.0, "kind": "delay", "key": "states"}, "faults[0].delay_ms: required for a delay fault"),
    ({"at_s": 1.0, "kind": "delay", "key": "states", "delay_ms": 0}, "faults[0].delay_ms: must be a finite number in (0, 10000]"),
    ({"at_s": 1.0, "kind": "delay", "key": "states", "delay_ms": 5, "fraction": 0.5}, "faults[0].fraction: only for drop"),
    ({"at_s": 1.0, "kind": "kill", "drone_id": 0, "when": 2}, "faults[0]: unknown key \"when\""),
])
def test_a_bad_fault_is_one_line_naming_the_key(fault, needle):
    with pytest.raises(ScenarioError) as err:
        _with(fault)
    message = str(err.value)
    assert needle in message and "\n" not in message, message


def test_faults_are_an_override_like_any_other_key():
    scenario = with_overrides(_with(), faults=[FaultSpec(1.0, "kill", 3)])
    assert scenario.faults == (FaultSpec(1.0, "kill", 3),)
    with pytest.raises(ScenarioError, match=r"faults\[0\].drone_id: no drone 3"):
        with_overrides(scenario, n_drones=1)  # drone 3 is gone with the resize
