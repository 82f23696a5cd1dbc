"""Scenarios: the TOML files that describe one swarm experiment (world, MPC, planner, drones).

`load_scenario` reads a built-in name ("swap4") or a path into frozen dataclasses; every problem is a
`ScenarioError` whose message is one line naming the source and the offending key path. `to_toml` writes a
scenario back out; `circle_swap` builds the default N-drone swap, `sphere_swap` and `grid_swap` the 3-D
crowds of `swarm up --layout`; `with_overrides` applies changes and re-validates. The parts: `schema` (the
dataclasses and their validation), `files` (reading and writing TOML) and `builders` (crowd swaps and
overrides), each over the schema.
"""

from swarm.core.scenario.builders import START_SPACING_FACTOR, circle_swap, grid_swap, sphere_swap, with_overrides
from swarm.core.scenario.files import builtin_scenarios, load_scenario, scenario_from_toml_text, to_toml
from swarm.core.scenario.schema import (
    DEFAULT_BOUNDS,
    FLOOR_CLEARANCE_M,
    MAX_DRONE_ID,
    MAX_FAULT_DELAY_MS,
    MIN_CONTROL_HZ,
    MIN_SPEED,
    SPEED_AUTO,
    Bounds,
    DroneSpec,
    FaultSpec,
    MpcConfig,
    Obstacle,
    PlannerConfig,
    Scenario,
    ScenarioError,
    Vec3,
    WorldConfig,
    parse_speed,
    scenario_from_dict,
    scenario_to_dict,
    validate_scenario,
)

__all__ = [
    "DEFAULT_BOUNDS",
    "FLOOR_CLEARANCE_M",
    "MAX_DRONE_ID",
    "MAX_FAULT_DELAY_MS",
    "MIN_CONTROL_HZ",
    "MIN_SPEED",
    "SPEED_AUTO",
    "START_SPACING_FACTOR",
    "Bounds",
    "DroneSpec",
    "FaultSpec",
    "MpcConfig",
    "Obstacle",
    "PlannerConfig",
    "Scenario",
    "ScenarioError",
    "Vec3",
    "WorldConfig",
    "builtin_scenarios",
    "circle_swap",
    "grid_swap",
    "load_scenario",
    "parse_speed",
    "scenario_from_dict",
    "scenario_from_toml_text",
    "scenario_to_dict",
    "sphere_swap",
    "to_toml",
    "validate_scenario",
    "with_overrides",
]
