"""The crowd layouts of `swarm up --layout`: the sphere and the two facing grids (swarm.core.scenario.builders),
and the command line's refusals (in-process: nothing is started)."""

from __future__ import annotations

import itertools
import math
import tomllib

import pytest

from swarm.cli import parser
from swarm.cli.commands import _resolve_scenario
from swarm.core.choices import Layout
from swarm.core.scenario import (
    FLOOR_CLEARANCE_M,
    START_SPACING_FACTOR,
    Scenario,
    ScenarioError,
    circle_swap,
    grid_swap,
    scenario_from_dict,
    sphere_swap,
    to_toml,
    with_overrides,
)
from swarm.core.scenario.builders import LAYOUT_FLOOR_MARGIN_M
from swarm.shell.runtime import UsageError

COUNTS = (2, 8, 64, 128)


def _min_distance_m(points) -> float:
    return min((math.dist(a, b) for a, b in itertools.combinations(points, 2)), default=math.inf)


def _check_crowd(scenario: Scenario, n_drones: int) -> None:
    """Starts pairwise and goals pairwise >= 2.5 safety radii apart, all inside the bounds, the lowest
    LAYOUT_FLOOR_MARGIN_M above the flight floor, and a scenario that survives a round trip."""
    spacing_m = START_SPACING_FACTOR * scenario.mpc.safety_radius_m
    assert len(scenario.drones) == n_drones
    assert sorted(d.id for d in scenario.drones) == list(range(n_drones))
    assert _min_distance_m([d.start for d in scenario.drones]) >= spacing_m
    assert _min_distance_m([d.goal for d in scenario.drones]) >= spacing_m
    assert scenario.world.bounds[0][2] == 0.0
    for d in scenario.drones:
        for point in (d.start, d.goal):
            assert scenario.world.contains(point)
            assert point[2] >= scenario.world.flight_floor_m + LAYOUT_FLOOR_MARGIN_M - 1e-9
    assert scenario_from_dict(tomllib.loads(to_toml(scenario))) == scenario


@pytest.mark.parametrize("n_drones", COUNTS)
def test_a_sphere_swap_spaces_its_drones_and_sends_each_through_the_centre_to_its_antipode(n_drones):
    scenario = sphere_swap(n_drones)
    _check_crowd(scenario, n_drones)
    centre = [(a + b) / 2.0 for a, b in zip(scenario.drones[0].start, scenario.drones[0].goal)]
    radius_m = math.dist(scenario.drones[0].start, centre)
    assert centre[:2] == pytest.approx([0.0, 0.0], abs=1e-12)
    assert centre[2] == pytest.approx(FLOOR_CLEARANCE_M + LAYOUT_FLOOR_MARGIN_M + radius_m)
    for d in scenario.drones:
        assert [(s + g) / 2.0 for s, g in zip(d.start, d.goal)] == pytest.approx(centre, abs=1e-9)  # antipodes
        assert math.dist(d.start, centre) == pytest.approx(radius_m)
    lower, upper = scenario.world.bounds
    assert min(upper[i] - centre[i] for i in range(3)) >= radius_m + 1.0  # >= 1 m of room above and around
    assert min(centre[i] - lower[i] for i in range(2)) >= radius_m + 1.0


def test_a_sphere_grows_with_its_crowd_and_with_the_safety_radius():
    radii_m = [math.dist(sphere_swap(n).drones[0].start, sphere_swap(n).drones[0].goal) / 2.0 for n in COUNTS]
    assert radii_m[0] == pytest.approx(1.0) and radii_m == sorted(radii_m) and radii_m[-1] > 1.5
    wide = sphere_swap(16, safety_radius_m=0.4, center_xy_m=(1.0, -1.0), clock="realtime")
    _check_crowd(wide, 16)
    assert wide.world.clock == "realtime"


@pytest.mark.parametrize("n_drones", COUNTS)
def test_a_grid_swap_mirrors_each_drone_into_the_other_grid(n_drones):
    scenario = grid_swap(n_drones)
    _check_crowd(scenario, n_drones)
    xs = sorted({d.start[0] for d in scenario.drones})
    assert xs == [-1.0, 1.0]  # the grids start GRID_GAP_M = 2 m apart, centred on x = 0
    starts = {d.start for d in scenario.drones}
    for d in scenario.drones:
        assert d.goal == (-d.start[0], d.start[1], d.start[2])
        assert d.goal in starts  # the mirror is a place of the other grid
    assert sum(d.start[0] < 0 for d in scenario.drones) == n_drones // 2
    ys = [d.start[1] for d in scenario.drones]
    assert (min(ys) + max(ys)) / 2.0 == pytest.approx(0.0, abs=1e-12)  # centred in y


def test_a_grid_is_as_square_as_possible_with_a_half_metre_pitch():
    scenario = grid_swap(32)  # 16 per grid: 4 x 4
    left = [d.start for d in scenario.drones if d.start[0] < 0]
    assert len({p[1] for p in left}) == 4 and len({p[2] for p in left}) == 4
    assert sorted({p[2] for p in left}) == pytest.approx([0.75, 1.25, 1.75, 2.25])
    assert grid_swap(2).drones[0].start == (-1.0, 0.0, 1.0)  # a grid of one sits at the circle's height


def test_an_odd_grid_swap_and_bad_arguments_are_one_line_errors():
    with pytest.raises(ScenarioError, match="grid_swap: n_drones: two facing grids need an even number of drones, "
                                            "got 7") as err:
        grid_swap(7)
    assert "\n" not in str(err.value)
    with pytest.raises(ScenarioError, match="sphere_swap: n_drones:"):
        sphere_swap(0)
    with pytest.raises(ScenarioError, match="grid_swap: gap_m:"):
        grid_swap(4, gap_m=-1.0)


def test_the_circle_swap_and_its_resizing_are_unchanged():
    assert circle_swap(4).drones[1].start == pytest.approx((0.0, 1.0, 1.0))
    grown = with_overrides(circle_swap(4), n_drones=8)
    assert len(grown.drones) == 8 and all(d.start[2] == 1.0 for d in grown.drones)


def _up_args(*flags: str):
    return parser.build_parser().parse_args(["up", *flags])


@pytest.mark.parametrize("layout, builder", [(Layout.CIRCLE, circle_swap), (Layout.SPHERE, sphere_swap),
                                             (Layout.GRID_SWAP, grid_swap)])
def test_swarm_up_layout_builds_that_crowd(layout, builder):
    assert _resolve_scenario(_up_args("--drones", "8", "--layout", str(layout))) == builder(8)
    assert _resolve_scenario(_up_args("--drones", "8")) == circle_swap(8)  # circle is the default


@pytest.mark.parametrize("flags, message", [
    (("--layout", "sphere", "--scenario", "swap4"), "swarm up: --layout cannot be used with --scenario (a scenario "
                                                    "places its own drones)"),
    (("--layout", "circle", "--scenario", "swap4"), "swarm up: --layout cannot be used with --scenario (a scenario "
                                                    "places its own drones)"),
    (("--drones", "7", "--layout", "grid-swap"), "swarm up: --drones 7: --layout grid-swap needs an even number of "
                                                 "drones (two facing grids of N/2)"),
])
def test_swarm_up_refuses_a_bad_layout_in_one_line_and_starts_nothing(flags, message, capsys):
    with pytest.raises(UsageError) as err:
        _resolve_scenario(_up_args(*flags))
    assert str(err.value) == message
    assert parser.main(["up", *flags]) == 2  # the whole command: refused before the supervisor exists
    assert capsys.readouterr().err.strip() == message


def test_swarm_up_refuses_an_unknown_layout():
    with pytest.raises(UsageError, match="invalid choice: 'cube'"):
        _up_args("--layout", "cube")
