"""The library's defaults are the scenario's: a default PilotConfig (and its MPC and plane settings) is
what pilot_config makes of a default scenario, field by field where the scenario has a say."""

import dataclasses

import pytest

from agents.control.config import pilot_config
from agents.control.observer import DisturbanceObserver
from agents.control.pilot import PilotConfig
from agents.control.planes import PlaneSettings
from agents.control.qp import MpcSettings
from swarm.core.attitude import FirmwarePlant
from swarm.core.choices import ConstraintMode, ControlInterface
from swarm.core.hold import HoverHold
from swarm.core.scenario import MpcConfig, Scenario, WorldConfig
from swarm.core.vehicle import MAX_SPEED_MPS, MAX_TILT_RAD, LinearModel
from world.arbiter import COMMAND_DEADLINE_S
from world.node import WorldNode, build_parser


def default_scenario() -> Scenario:
    return Scenario(name="defaults", drones=())


PILOT_FIELDS_FROM_THE_SCENARIO = ("dt_s", "interface", "physics_dt_s", "cruise_speed_mps", "observer_gain",
                                  "controller", "predict_wakes")


@pytest.mark.parametrize("name", PILOT_FIELDS_FROM_THE_SCENARIO)
def test_a_default_pilot_is_what_a_default_scenario_makes(name):
    assert getattr(PilotConfig(), name) == getattr(pilot_config(default_scenario()), name)


@pytest.mark.parametrize("name", ["horizon", "constraints", "slack_weight", "slack_linear_weight", "q_diag", "r_diag",
                                  "max_speed_mps", "max_angle_rad"])
def test_the_default_mpc_settings_are_what_a_default_scenario_makes(name):
    assert getattr(MpcSettings(), name) == getattr(pilot_config(default_scenario()).mpc, name)


def test_the_default_neighbour_slots_are_the_scenarios():
    assert MpcSettings().max_neighbours == MpcConfig().max_neighbours


def test_the_paper_pilot_differs_only_in_interface_rate_wake_prediction_and_coasting():
    paper, default = dataclasses.asdict(PilotConfig.paper()), dataclasses.asdict(PilotConfig())
    differ = {k for k in default if paper[k] != default[k]}
    assert differ == {"dt_s", "interface", "predict_wakes", "coast"}
    assert PilotConfig.paper().coast.max_ticks == 0 < PilotConfig().coast.max_ticks == MpcConfig().coast_ticks
    assert PilotConfig.paper().interface is ControlInterface.MOTORS and PilotConfig.paper().dt_s == 1 / 48


def test_one_flight_envelope_and_one_physics_rate():
    assert MpcSettings().max_speed_mps == PlaneSettings().max_speed_mps == MAX_SPEED_MPS
    assert MpcSettings().max_angle_rad == MAX_TILT_RAD
    hold = HoverHold(LinearModel.hover(1 / 48))
    assert hold.max_tilt_rad == MAX_TILT_RAD
    assert FirmwarePlant().physics_dt_s == WorldConfig().physics_dt_s == PilotConfig().physics_dt_s


def test_the_observer_gain_has_one_source():
    observer = DisturbanceObserver(LinearModel.hover(1 / 48))
    assert observer.gain == PilotConfig().observer_gain


def test_the_worlds_command_deadline_has_one_source():
    import inspect

    assert inspect.signature(WorldNode).parameters["command_deadline_s"].default == COMMAND_DEADLINE_S
    args = build_parser().parse_args(["--run-dir", "/nowhere", "--run-id", "r"])
    assert args.command_deadline_s == COMMAND_DEADLINE_S


def test_constraints_are_a_closed_choice_even_when_given_as_a_word():
    assert MpcSettings(constraints="hard").constraints is ConstraintMode.HARD
    with pytest.raises(ValueError, match="constraints must be one of"):
        MpcSettings(constraints="firm")


SETTINGS_CLASSES = [("agents/control/qp.py", "MpcSettings"), ("agents/control/planes.py", "PlaneSettings"),
                    ("agents/control/pilot.py", "PilotConfig"), ("swarm/core/scenario/schema.py", "WorldConfig"),
                    ("swarm/core/scenario/schema.py", "MpcConfig"), ("swarm/core/scenario/schema.py", "PlannerConfig"),
                    ("swarm/core/scenario/schema.py", "DroneSpec")]


@pytest.mark.parametrize(("path", "name"), SETTINGS_CLASSES)
def test_every_setting_says_what_it_is_in_a_docstring_of_its_own(path, name):
    import ast
    from pathlib import Path

    tree = ast.parse((Path(__file__).parents[2] / path).read_text())
    cls = next(n for n in ast.walk(tree) if isinstance(n, ast.ClassDef) and n.name == name)
    undocumented = [stmt.target.id for stmt, after in zip(cls.body, [*cls.body[1:], None])
                    if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)
                    and not (isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant)
                             and isinstance(after.value.value, str))]
    assert cls.body and not undocumented
