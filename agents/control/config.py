"""A drone's controller configuration from its scenario: the one place where scenario keys become
MPC, plane and pilot settings."""

from __future__ import annotations

import hashlib
import math

import numpy as np

from agents.control.coast import CoastSettings
from agents.control.observer import OBSERVER_GAIN
from agents.control.pilot import PilotConfig, pilot_model
from agents.control.planes import PlaneSettings
from agents.control.qp import SLACK_LINEAR_PER_QUADRATIC, MpcSettings
from agents.control.terminal_set import StabilityReport, TerminalSet, check_stability, terminal_set
from swarm.core.choices import Clock, ControlInterface
from swarm.core.hold import ground_approach
from swarm.core.lqr import Lqr
from swarm.core.scenario import Scenario
from swarm.core.vehicle import CF2X, MAX_SPEED_MPS
from swarm.core.wake import wake_vertical_scale

# The planes keep the safety radius and a little more: between two stages a drone cuts the corner of its
# predicted path, and it flies its plan only as well as it tracks it. At 1.0 a 32-drone swap (motors,
# 48 Hz) came to 0.179-0.182 m of the 0.2 m radius from run to run, at 1.05 to 0.205 m; with setpoints
# at 24 Hz (stages twice as far apart) 1.05 came to 0.178 m and 1.10 to 0.194 m.
PLANE_RADIUS_FACTOR = 1.10

# A plan carries (for the recorder and the supervisor) each neighbour's plane at the stage the plan comes
# nearest to it, when that is within this distance, and every plane it leans into: the ones a viewer
# needs to see. With every plane of every stage (and longer trails) a 16-drone recording took 84 KB per
# drone and sim second; with these, 9.2.
PLANES_SHOWN_WITHIN_M = 0.5

# Realtime: the share of the control period (wall clock) one solve may take. The command is due within
# the period, and the world, the bus and every other agent on the machine need their part of it.
REALTIME_SOLVE_SHARE = 0.4

# Planned setpoints sent beyond the aimed tick, flown by the drone's attitude loop when a command is
# late (the world's watchdog counts from the last of them). Motor commands are not flown open loop:
# the world bridges a gap in them with its closed-loop hold.
COMMANDS_AHEAD_TICKS = {ControlInterface.ATTITUDE: 3, ControlInterface.MOTORS: 0}


def pilot_config(scenario: Scenario, clock: Clock = Clock.LOCKSTEP) -> PilotConfig:
    """The pilot of a drone of `scenario`; a realtime clock adds a wall-clock budget to every solve
    (lockstep runs stay deterministic)."""
    m = scenario.mpc
    dt_s = scenario.world.control_dt_s
    q = (m.q_position,) * 3 + (m.q_other,) * 9
    # Neighbour slots are fixed when the QP is built: room for every scenario drone plus two that may
    # join later, up to the scenario's cap (empty slots still cost solver time).
    slots = min(m.max_neighbours, max(len(scenario.drones) - 1, 0) + 2)
    lookahead_s, ground_clearance_m = ground_approach(MAX_SPEED_MPS)
    mpc = MpcSettings(horizon=m.horizon, constraints=m.constraints, max_neighbours=slots,
                      slack_weight=m.slack_weight, slack_linear_weight=SLACK_LINEAR_PER_QUADRATIC * m.slack_weight,
                      q_diag=q, r_diag=(m.r_input,) * 4,
                      position_lower_m=(-math.inf, -math.inf, scenario.world.flight_floor_m),
                      ground_lookahead_s=lookahead_s, ground_min_m=scenario.world.bounds[0][2] + ground_clearance_m,
                      time_limit_s=REALTIME_SOLVE_SHARE * dt_s if clock == Clock.REALTIME else None)
    plane_radius_m = PLANE_RADIUS_FACTOR * m.safety_radius_m
    planes = PlaneSettings(safety_radius_m=plane_radius_m, vertical_scale=plane_vertical_scale(scenario, plane_radius_m))
    return PilotConfig(dt_s=dt_s, interface=m.interface, physics_dt_s=scenario.world.physics_dt_s, mpc=mpc,
                       planes=planes, cruise_speed_mps=scenario.planner.max_speed_mps,
                       commands_ahead_ticks=COMMANDS_AHEAD_TICKS[m.interface], controller=m.controller,
                       observer_gain=OBSERVER_GAIN if m.observer else None,
                       predict_wakes=scenario.world.aero and m.predict_wakes, coast=CoastSettings(max_ticks=m.coast_ticks))


def plane_vertical_scale(scenario: Scenario, plane_radius_m: float) -> float:
    """The scenario's [mpc] vertical_scale, or when it sets none: stretched out of the wakes when the
    world has them (swarm.core.wake.wake_vertical_scale), a ball when it does not."""
    if scenario.mpc.vertical_scale is not None:
        return scenario.mpc.vertical_scale
    if not scenario.world.aero:
        return 1.0
    return wake_vertical_scale(plane_radius_m, CF2X.weight_n)  # the drone the pilots plan for


def _terminal_inputs(config: PilotConfig):
    model = pilot_model(config)
    s = config.mpc
    lqr = Lqr.from_model(model, np.array(s.q_diag), np.array(s.r_diag))  # the MPC's own terminal cost
    limits = {"max_speed_mps": s.max_speed_mps, "max_angle_rad": s.max_angle_rad,
              "thrust_min_weights": s.thrust_min_weights, "thrust_max_weights": s.thrust_max_weights}
    return model, lqr, limits


def terminal_set_key(config: PilotConfig) -> str:
    """What the terminal set of this config depends on (model, weights, limits), as a short hash: the
    name it is cached under."""
    model, lqr, limits = _terminal_inputs(config)
    digest = hashlib.sha256()
    for array in (model.a, model.b, lqr.q, lqr.r, np.array(sorted(limits.items()), dtype=object).astype(str)):
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()[:16]


def pilot_terminal_set(config: PilotConfig) -> TerminalSet:
    """The terminal set of this config's model under its LQR and limits (seconds to compute: cache it)."""
    model, lqr, limits = _terminal_inputs(config)
    return terminal_set(model, lqr, **limits)


def terminal_set_report(config: PilotConfig, tset: TerminalSet) -> StabilityReport:
    model, lqr, limits = _terminal_inputs(config)
    return check_stability(model, lqr, tset, **limits)


__all__ = ["COMMANDS_AHEAD_TICKS", "PLANES_SHOWN_WITHIN_M", "REALTIME_SOLVE_SHARE",
           "pilot_config", "pilot_terminal_set", "plane_vertical_scale",
           "terminal_set_key", "terminal_set_report"]
