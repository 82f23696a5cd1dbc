"""Which planner reply an agent follows, and when it asks again (agents.planning.following)."""

import numpy as np
import pytest

from agents.planning.following import (
    REPLAN_AFTER_S,
    REPLAN_COOLDOWN_S,
    ReplanRule,
    holds_start_without_path,
    path_to_follow,
)
from swarm.core.choices import PathStatus, PlannerAlgorithm

START = np.array([0.0, 0.0, 1.0])
WAYPOINTS = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [1.0, 2.0, 1.0]])
TIMES = np.array([0.0, 1.0, 3.0])


@pytest.mark.parametrize("status", [s for s in PathStatus if s is not PathStatus.OK])
def test_a_refusal_is_no_path_to_follow(status):
    assert path_to_follow(status, PlannerAlgorithm.ASTAR, WAYPOINTS, TIMES, START, 1.0) is None


def test_an_empty_path_is_no_path_to_follow():
    assert path_to_follow(PathStatus.OK, PlannerAlgorithm.ASTAR, np.zeros((0, 3)), np.zeros(0), START, 1.0) is None


def test_a_path_from_the_drone_is_flown_as_given_and_only_spacetime_paths_on_their_own_times():
    untimed = path_to_follow(PathStatus.OK, PlannerAlgorithm.ASTAR, WAYPOINTS, TIMES, START, 1.0)
    assert untimed is not None and not untimed.timed
    np.testing.assert_array_equal(untimed.waypoints_m, WAYPOINTS)
    timed = path_to_follow(PathStatus.OK, PlannerAlgorithm.SPACETIME_ASTAR, WAYPOINTS, TIMES, START, 1.0)
    assert timed is not None and timed.timed
    np.testing.assert_array_equal(timed.times_s, TIMES)
    # a space-time reply whose times do not match its waypoints cannot be flown on them
    short = path_to_follow(PathStatus.OK, PlannerAlgorithm.SPACETIME_ASTAR, WAYPOINTS, TIMES[:2], START, 1.0)
    assert short is not None and not short.timed


def test_a_path_that_starts_elsewhere_gets_the_drones_position_first_and_its_times_shift():
    drone = START + np.array([0.0, -0.5, 0.0])
    path = path_to_follow(PathStatus.OK, PlannerAlgorithm.SPACETIME_ASTAR, WAYPOINTS, TIMES, drone, 2.0)
    assert path is not None and path.timed
    np.testing.assert_array_equal(path.waypoints_m[0], drone)
    np.testing.assert_array_equal(path.waypoints_m[1:], WAYPOINTS)
    np.testing.assert_allclose(path.times_s, [0.0, 0.25, 1.25, 3.25])  # 0.5 m at 2 m/s first


def test_without_a_path_a_drone_holds_its_start_when_refused_or_among_obstacles():
    assert holds_start_without_path(got_reply=True, has_obstacles=False)
    assert holds_start_without_path(got_reply=False, has_obstacles=True)
    assert not holds_start_without_path(got_reply=False, has_obstacles=False)  # the straight line is safe


def reference_running_away(n: int, speed_mps: float, dt_s: float) -> np.ndarray:
    return np.array([[speed_mps * dt_s * k, 0.0, 1.0] for k in range(n)])


def test_a_replan_is_due_after_the_drone_lagged_long_enough_and_then_not_before_the_cooldown():
    dt_s = 0.05
    rule = ReplanRule(dt_s)
    reference = reference_running_away(2000, 1.0, dt_s)
    stuck = np.array([0.0, 0.0, 1.0])
    due = [k for k in range(400) if rule.observe(stuck, reference) is not None]
    # 1 m behind after 1 s at 1 m/s, then 2 s more of lagging: due from then on, until confirmed
    first = due[0]
    assert first * dt_s == pytest.approx(1.0 + REPLAN_AFTER_S, abs=2 * dt_s)
    rule = ReplanRule(dt_s)
    starts = []
    for k in range(1000):
        if rule.observe(stuck, reference) is not None:
            rule.replanning()
            starts.append(k)
    assert len(starts) >= 2
    gaps_s = np.diff(starts) * dt_s
    assert gaps_s.min() >= REPLAN_COOLDOWN_S  # at most once per cooldown, even while still lagging


def test_a_drone_on_its_schedule_never_replans_and_a_new_path_restarts_the_schedule():
    dt_s = 0.05
    rule = ReplanRule(dt_s)
    reference = reference_running_away(400, 1.0, dt_s)
    assert all(rule.observe(reference[k], reference) is None for k in range(300))
    assert rule.lag_ticks == 0
    rule.path_set()
    assert rule.path_ticks == 0
    # after the reference ends the schedule stays at its last point
    rule.path_ticks = 10_000
    assert rule.observe(reference[-1], reference) is None


def test_the_off_schedule_distance_is_reported_when_due():
    rule = ReplanRule(0.5, lag_m=1.0, after_s=1.0)
    reference = np.array([[3.0, 0.0, 1.0]] * 10)
    here = np.array([0.0, 0.0, 1.0])
    assert rule.observe(here, reference) is None  # lagged 0.5 s
    assert rule.observe(here, reference) == pytest.approx(3.0)
