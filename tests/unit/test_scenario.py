"""Scenario loading, validation, round-tripping and the circle-swap builder."""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path

import pytest

from swarm.core.scenario import (
    DroneSpec,
    MpcConfig,
    Obstacle,
    Scenario,
    ScenarioError,
    builtin_scenarios,
    circle_swap,
    load_scenario,
    scenario_from_dict,
    to_toml,
    with_overrides,
)
from tests.helpers import scenario_file, scenario_text

EXPECTED_BUILTINS = {
    "hover", "track", "crossing-soft", "crossing-hard", "swap4", "swap8", "swap16",
    "mass-mismatch", "pillar", "wall-gap", "forest",
}

# the good file each bad input below is made from by one edit (tests/scenarios/validation-base.toml)
GOOD = scenario_text("validation-base")


def _edit(old: str, new: str) -> str:
    """GOOD with one snippet replaced (the snippet must be present)."""
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


def _line_of(snippet: str) -> int:
    """The 1-based line of GOOD that holds the snippet (the one _edit would change)."""
    return GOOD[: GOOD.index(snippet)].count("\n") + 1


def _second_drone(start: str = "[1.0, 1.0, 1.0]", drone_id: int = 0) -> str:
    return GOOD + f"\n[[drones]]\nid = {drone_id}\nstart = {start}\ngoal = [1.0, 1.0, 1.0]\n"


# (test id, TOML text, substrings the one-line message must contain)
BAD_INPUTS = [
    ("unknown-top", "mcp = 1\n" + GOOD, ['unknown key "mcp"']),
    ("unknown-world", _edit("physics_hz = 240", "physics_hz = 240\nphys_hz = 1"), ["world:", '"phys_hz"']),
    ("unknown-obstacle", _edit('kind = "box"', 'kind = "box"\ncolour = "red"'), ["world.obstacles[0]:", '"colour"']),
    ("unknown-mpc", _edit("horizon = 20", "horizon = 20\nhorizn = 3"), ["mpc:", '"horizn"']),
    ("unknown-planner", _edit('algorithm = "straight"', 'algorithm = "straight"\nspeed = 1.0'), ["planner:", '"speed"']),
    ("unknown-drone", _edit("id = 0", "id = 0\nmass = 0.03"), ["drones[0]:", '"mass"']),
    ("horizon-zero", _edit("horizon = 20", "horizon = 0"), ["mpc.horizon:", "[1, 400]", "got 0"]),
    ("horizon-float", _edit("horizon = 20", "horizon = 20.0"), ["mpc.horizon:", "integer"]),
    ("horizon-too-big", _edit("horizon = 20", "horizon = 401"), ["mpc.horizon:"]),
    ("physics-string", _edit("physics_hz = 240", 'physics_hz = "240"'), ["world.physics_hz:", '"240"']),
    ("physics-too-low", _edit("physics_hz = 240", "physics_hz = 24"), ["world.physics_hz:", "[48, 2000]"]),
    ("physics-not-multiple", _edit("physics_hz = 240", "physics_hz = 250"), ["world.physics_hz:", "multiple"]),
    ("control-zero", _edit("control_hz = 48", "control_hz = 0"), ["world.control_hz:"]),
    ("bool-for-number", _edit("horizon = 20", "safety_radius_m = true"), ["mpc.safety_radius_m:", "got true"]),
    ("bool-for-int", _edit("id = 0", "id = true"), ["drones[0].id:", "got true"]),
    ("nan", _edit("horizon = 20", "slack_weight = nan"), ["mpc.slack_weight:", "nan"]),
    ("inf-in-vector", _edit("start = [-1.0, 0.0, 1.0]", "start = [-1.0, inf, 1.0]"), ["drones[0].start[1]:"]),
    ("radius-zero", _edit("horizon = 20", "safety_radius_m = 0.0"), ["mpc.safety_radius_m:", "(0, 5]"]),
    ("slack-negative", _edit("horizon = 20", "slack_weight = -1"), ["mpc.slack_weight:"]),
    ("resolution-too-small", _edit('algorithm = "straight"', "resolution_m = 0.001"), ["planner.resolution_m:"]),
    ("bad-clock", _edit("control_hz = 48", 'control_hz = 48\nclock = "wallclock"'), ["world.clock:", '"wallclock"']),
    ("bad-constraints", _edit("horizon = 20", 'constraints = "maybe"'), ["mpc.constraints:", '"maybe"']),
    ("bad-interface", _edit("horizon = 20", 'interface = "thrust"'), ["mpc.interface:", '"thrust"', "attitude"]),
    ("motors-too-slow", _edit("control_hz = 48", "control_hz = 24").replace("horizon = 20", 'interface = "motors"'),
     ["world.control_hz:", "the motors interface needs at least 48 Hz, got 24"]),
    ("attitude-too-slow", _edit("control_hz = 48", "control_hz = 8").replace("horizon = 20", 'interface = "attitude"'),
     ["world.control_hz:", "the attitude interface needs at least 10 Hz, got 8"]),
    ("bad-controller", _edit("horizon = 20", 'controller = "pid"'), ["mpc.controller:", '"pid"', "regular"]),
    ("terminal-set-not-bool", _edit("horizon = 20", 'terminal_set = "yes"'), ["mpc.terminal_set:", "true or false"]),
    ("observer-not-bool", _edit("horizon = 20", "observer = 0"), ["mpc.observer:", "true or false"]),
    ("predict-wakes-not-bool", _edit("horizon = 20", 'predict_wakes = "on"'), ["mpc.predict_wakes:", "true or false"]),
    ("bad-algorithm", _edit('algorithm = "straight"', 'algorithm = "dijkstra"'), ["planner.algorithm:"]),
    ("aero-not-bool", _edit("control_hz = 48", "control_hz = 48\naero = 1"), ["world.aero:"]),
    ("wake-strength-negative", _edit("control_hz = 48", "control_hz = 48\nwake_strength = -0.5"),
     ["world.wake_strength:", "-0.5"]),
    ("bad-kind", _edit('kind = "box"', 'kind = "cone"'), ["world.obstacles[0].kind:", 'unknown kind "cone"']),
    ("box-size-length", _edit("size = [0.4, 0.4, 2.0]", "size = [0.4, 0.4]"), ["world.obstacles[0].size:", "3 numbers"]),
    ("sphere-size-length", _edit('kind = "box"', 'kind = "sphere"'), ["world.obstacles[0].size:", "[radius]"]),
    ("size-negative", _edit("size = [0.4, 0.4, 2.0]", "size = [0.4, -0.4, 2.0]"), ["world.obstacles[0].size[1]:"]),
    ("obstacle-missing-center", _edit("center = [0.0, 0.0, 1.0]\n", ""), ["world.obstacles[0].center:", "missing"]),
    ("vector-length", _edit("goal = [1.0, 0.0, 1.0]", "goal = [1.0, 0.0]"), ["drones[0].goal:", "3-vector"]),
    ("bounds-inverted", _edit("control_hz = 48", "control_hz = 48\nbounds = [[2, -2, 0], [-2, 2, 2.5]]"),
     ["world.bounds:", "x: 2.0 >= -2.0"]),
    ("duplicate-id", _second_drone(), ["drones[1].id:", "duplicate id 0"]),
    ("id-out-of-range", _edit("id = 0", "id = 1000"), ["drones[0].id:", "[0, 999]"]),
    ("start-outside-bounds", _edit("start = [-1.0, 0.0, 1.0]", "start = [-3.0, 0.0, 1.0]"),
     ["drones[0].start:", "outside world.bounds"]),
    ("start-inside-obstacle", _edit("start = [-1.0, 0.0, 1.0]", "start = [0.1, 0.1, 1.0]"),
     ["drones[0].start:", "inside world.obstacles[0] (box)"]),
    ("goal-below-flight-floor", _edit("goal = [1.0, 0.0, 1.0]", "goal = [1.0, 0.0, 0.1]"),
     ["drones[0].goal:", "below the lowest height drones fly to, 0.25 m"]),
    ("goal-inside-obstacle", _edit("goal = [1.0, 0.0, 1.0]", "goal = [0.0, 0.0, 0.5]"), ["drones[0].goal:"]),
    ("mass-zero", _edit("id = 0", "id = 0\nmass_kg = 0"), ["drones[0].mass_kg:"]),
    ("duration-negative", _edit("control_hz = 48", "control_hz = 48\nduration_s = -1.0"), ["world.duration_s:"]),
    ("no-drones", GOOD.split("[[drones]]")[0], ["drones:", "at least one"]),
    ("world-not-table", 'world = 3\n[[drones]]\nid = 0\nstart = [0, 0, 1]\ngoal = [0, 0, 1]\n', ["world:", "table"]),
    ("drones-not-array", 'drones = 3\n', ["drones:", "array of tables"]),
    ("name-not-string", _edit('name = "t"', "name = 3"), ["name:", "string"]),
    ("malformed-toml", _edit("horizon = 20", "horizon = = 20"), ["invalid TOML", f"line {_line_of('horizon = 20')}"]),
]


@pytest.mark.parametrize("text, expected", [c[1:] for c in BAD_INPUTS], ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_is_one_line_error_naming_the_key(tmp_path: Path, text: str, expected: list[str]) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load_scenario(str(path))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"scenario {path}: ")
    for fragment in expected:
        assert fragment in message


def test_good_base_loads() -> None:
    scenario = load_scenario(str(scenario_file("validation-base")))
    assert scenario.world.obstacles == (Obstacle("box", (0.0, 0.0, 1.0), (0.4, 0.4, 2.0)),)
    assert scenario.drones == (DroneSpec(0, (-1.0, 0.0, 1.0), (1.0, 0.0, 1.0)),)
    assert scenario.mpc == MpcConfig()


def test_the_attitude_interface_flies_at_a_lower_control_rate_and_survives_a_round_trip(tmp_path: Path) -> None:
    text = _edit("control_hz = 48", "control_hz = 12").replace("horizon = 20", 'horizon = 20\ninterface = "attitude"')
    path = tmp_path / "slow.toml"
    path.write_text(text)
    scenario = load_scenario(str(path))
    assert scenario.mpc.interface == "attitude" and scenario.world.control_hz == 12
    again = tmp_path / "again.toml"
    again.write_text(to_toml(scenario))
    assert load_scenario(str(again)) == scenario


def test_missing_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "nowhere.toml"
    with pytest.raises(ScenarioError, match="nowhere.toml: file not found") as info:
        load_scenario(str(missing))
    assert "\n" not in str(info.value)


def test_unknown_name_lists_builtins() -> None:
    with pytest.raises(ScenarioError, match="no built-in of that name.*swap4"):
        load_scenario("no-such-scenario")


def test_unknown_key_suggests_close_match() -> None:
    with pytest.raises(ScenarioError, match='unknown key "mcp" \\(did you mean "mpc"\\?\\)'):
        scenario_from_dict({"mcp": {}})


def test_zero_drones_allowed_on_request() -> None:
    scenario = scenario_from_dict({"name": "empty"}, allow_no_drones=True)
    assert scenario.drones == ()
    assert scenario.world.bounds == ((-2.0, -2.0, 0.0), (2.0, 2.0, 2.5))


def test_ints_accepted_for_floats_and_converted() -> None:
    drone = {"id": 3, "start": [0, 0, 1], "goal": [1, 1, 1]}
    scenario = scenario_from_dict({"mpc": {"slack_weight": 50000}, "drones": [drone]})
    assert isinstance(scenario.mpc.slack_weight, float)
    assert scenario.drones[0].start == (0.0, 0.0, 1.0)
    assert all(isinstance(v, float) for v in scenario.drones[0].goal)


def test_builtins_listed_with_descriptions() -> None:
    builtins = builtin_scenarios()
    assert set(builtins) >= EXPECTED_BUILTINS
    assert all(description and "\n" not in description for description in builtins.values())


@pytest.mark.parametrize("name", sorted(EXPECTED_BUILTINS))
def test_builtin_loads_and_round_trips(name: str, tmp_path: Path) -> None:
    scenario = load_scenario(name)
    assert scenario.name == name
    text = to_toml(scenario)
    assert scenario_from_dict(tomllib.loads(text), "roundtrip") == scenario
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    assert load_scenario(str(path)) == scenario


@pytest.mark.parametrize("name", sorted(EXPECTED_BUILTINS))
def test_builtin_has_commented_header_and_fitting_planner(name: str) -> None:
    text = (Path(__file__).parents[2] / "swarm" / "core" / "scenarios" / f"{name}.toml").read_text()
    assert text.startswith("#")
    scenario = load_scenario(name)
    if not scenario.world.obstacles:
        assert scenario.planner.algorithm == "straight"


def test_builtin_specifics() -> None:
    hover = load_scenario("hover")
    assert hover.drones == (DroneSpec(0, (0.5, 0.5, 0.5), (1.2, 0.7, 1.4)),)
    assert load_scenario("crossing-hard").mpc.constraints == "hard"
    assert load_scenario("crossing-soft").mpc.constraints == "soft"
    assert load_scenario("mass-mismatch").drones[0].mass_kg == pytest.approx(1.2 * 0.027)
    assert len(load_scenario("forest").world.obstacles) == 20
    assert load_scenario("wall-gap").planner.algorithm == "spacetime-astar"
    assert load_scenario("pillar").planner.algorithm == "astar"
    for n in (4, 8, 16):
        assert len(load_scenario(f"swap{n}").drones) == n


def _min_start_spacing_m(scenario: Scenario) -> float:
    pairs = itertools.combinations(scenario.drones, 2)
    return min((math.dist(a.start, b.start) for a, b in pairs), default=math.inf)


@pytest.mark.parametrize("n_drones", range(1, 17))
def test_circle_swap_spacing_and_antipodes(n_drones: int) -> None:
    scenario = circle_swap(n_drones)
    assert len(scenario.drones) == n_drones
    assert _min_start_spacing_m(scenario) >= 2.5 * scenario.mpc.safety_radius_m
    for spec in scenario.drones:
        assert spec.goal == pytest.approx((-spec.start[0], -spec.start[1], spec.start[2]), abs=1e-12)
        assert math.hypot(*spec.start[:2]) >= 1.0 - 1e-12
    assert scenario_from_dict(tomllib.loads(to_toml(scenario))) == scenario


def test_circle_swap_grows_radius_and_bounds() -> None:
    scenario = circle_swap(40, safety_radius_m=0.3, clock="realtime", horizon=30)
    assert _min_start_spacing_m(scenario) >= 0.75
    assert scenario.world.clock == "realtime" and scenario.mpc.horizon == 30
    assert all(scenario.world.contains(s.start) for s in scenario.drones)


def test_circle_swap_rejects_bad_arguments() -> None:
    with pytest.raises(ScenarioError, match="circle_swap: n_drones:"):
        circle_swap(0)
    with pytest.raises(ScenarioError, match="circle_swap: height_m:"):
        circle_swap(4, height_m=-1.0)


def test_with_overrides_changes_and_revalidates() -> None:
    base = load_scenario("swap4")
    changed = with_overrides(base, clock="realtime", duration=5, horizon=None, constraints="hard")
    assert changed.world.clock == "realtime" and changed.world.duration_s == 5.0
    assert changed.mpc.horizon == base.mpc.horizon and changed.mpc.constraints == "hard"
    assert base.world.clock == "lockstep"
    with pytest.raises(ScenarioError, match="mpc.horizon: must be an integer"):
        with_overrides(base, horizon=0)
    with pytest.raises(ScenarioError, match='overrides: unknown key "bogus"'):
        with_overrides(base, bogus=1)


def test_with_overrides_drone_count() -> None:
    base = load_scenario("swap8")
    assert with_overrides(base, n_drones=3).drones == base.drones[:3]
    grown = with_overrides(base, n_drones=12)
    assert len(grown.drones) == 12 and _min_start_spacing_m(grown) >= 0.5
    with pytest.raises(ScenarioError, match="n_drones: cannot add drones to a world with obstacles"):
        with_overrides(load_scenario("forest"), n_drones=10)
    with pytest.raises(ScenarioError, match="drones\\[0\\].start: .* inside world.obstacles"):
        with_overrides(load_scenario("pillar"), drones=[DroneSpec(0, (0.0, 0.0, 1.0), (1.0, 1.0, 1.0))])


def test_to_toml_writes_optional_fields_and_escapes_strings() -> None:
    scenario = with_overrides(
        load_scenario("mass-mismatch"), description='quote " backslash \\ tab \t', aero=True, wake_strength=1.5,
        obstacles=[
            Obstacle("sphere", (1.0, 1.0, 1.0), (0.3,)),
            Obstacle("cylinder", (-1.0, 1.0, 1.0), (0.2, 2.0)),
        ],
    )
    text = to_toml(scenario)
    assert "mass_kg = 0.0324" in text and "aero = true" in text and "wake_strength = 1.5" in text
    assert scenario_from_dict(tomllib.loads(text), "x") == scenario
    assert "duration_s" not in to_toml(circle_swap(2))
