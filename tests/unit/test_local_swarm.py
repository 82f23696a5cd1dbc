"""Several drones in one process (no bus): the multi-drone MPC with separating planes."""

import numpy as np
import pytest

from agents.control.local_swarm import circle_swap_points, fly
from agents.control.pilot import PilotConfig
from agents.control.qp import MpcSettings

RADIUS_M = 0.2


@pytest.mark.parametrize("n_drones", [2, pytest.param(4, marks=pytest.mark.slow)])  # 4: a 16 s flight in this process
def test_head_on_swap_with_soft_planes_reaches_every_goal_and_keeps_the_margin(n_drones):
    starts, goals = circle_swap_points(n_drones, radius_m=1.0)
    config = PilotConfig.paper(mpc=MpcSettings(constraints="soft"))
    run = fly(starts, goals, config, seconds=12.0)
    assert run.reached(goals, tol_m=0.02).all(), np.linalg.norm(run.positions_m[-1] - goals, axis=1)
    assert run.min_separation_m >= RADIUS_M - 0.01, run.min_separation_m
    assert run.failures == 0, run.statuses
    # the planes were really needed: flying straight would have met in the centre
    straight = np.linspace(starts, goals, 50)
    gaps = [np.linalg.norm(p[:, None] - p[None], axis=-1)[np.triu_indices(n_drones, 1)].min() for p in straight]
    assert min(gaps) < 0.05


def test_without_planes_the_same_swap_collides():
    starts, goals = circle_swap_points(2, radius_m=1.0)
    run = fly(starts, goals, PilotConfig.paper(mpc=MpcSettings(constraints="none")), seconds=6.0)
    assert run.min_separation_m < 0.05


def test_hard_planes_spawned_inside_each_other_s_margin_push_the_drones_out_and_never_raise():
    starts, goals = circle_swap_points(4, radius_m=1.0)
    starts[1] = starts[0] + [0.05, 0.0, 0.0]  # spawned inside each other's margin: no plan keeps the planes
    run = fly(starts, goals, PilotConfig.paper(mpc=MpcSettings(constraints="hard")), seconds=4.0)
    assert np.all(np.isfinite(run.positions_m))
    assert sum(run.statuses.values()) == 4 * 4 * 48 and run.failures == 0, run.statuses
    gap = np.linalg.norm(run.positions_m[:, 0] - run.positions_m[:, 1], axis=1)  # (ticks,) drones 0 and 1
    assert gap[0] < 0.1 and gap[48:].min() > 0.9 * 0.2, gap[::12]  # out of the 0.2 m margin within a second
