"""The fixture scenarios in tests/scenarios/: each is a complete scenario file, as valid for
`swarm up --scenario FILE` as a built-in."""

from __future__ import annotations

import pytest

from swarm.core.scenario import load_scenario, scenario_from_toml_text, to_toml
from tests.helpers import SCENARIOS_DIR, scenario_file, scenario_files

# the files the tests name; a file may be added, none may silently go missing
EXPECTED = {"hover-nominal", "live-join-cross", "long-haul", "overlap", "planner-pillar", "slow-link",
            "swap4-faults", "synthetic-crossing", "validation-base"}


def test_the_folder_holds_every_fixture_scenario_the_tests_name():
    assert {p.stem for p in scenario_files()} >= EXPECTED, SCENARIOS_DIR


@pytest.mark.parametrize("path", scenario_files(), ids=lambda p: p.stem)
def test_every_fixture_scenario_loads_as_swarm_up_would_load_it(path):
    scenario = load_scenario(path)  # allow_no_drones=False, as for `swarm up --scenario FILE`
    assert scenario.drones
    assert scenario_from_toml_text(to_toml(scenario)) == scenario  # and its variants can be written back


@pytest.mark.parametrize("path", scenario_files(), ids=lambda p: p.stem)
def test_every_fixture_scenario_says_what_it_is_for_in_a_commented_header(path):
    text = path.read_text(encoding="utf-8")
    assert text.startswith(f"# {path.stem} — "), text.splitlines()[0]


def test_an_unknown_fixture_scenario_is_named_with_the_ones_there_are():
    with pytest.raises(FileNotFoundError, match="no-such-file.*overlap"):
        scenario_file("no-such-file")
