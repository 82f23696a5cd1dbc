"""Run metrics on synthetic trajectories with known answers."""

import numpy as np
import pytest

from swarm.services.metrics import RunMetrics
from tests.helpers import Table

DT = 1 / 48


def feed(metrics, positions, velocities=None):
    """positions: (T, n, 3); ids 0..n-1."""
    ids = np.arange(positions.shape[1])
    for tick, pos in enumerate(positions):
        vel = np.zeros_like(pos) if velocities is None else velocities[tick]
        metrics.add_states(tick, tick * DT, ids, pos, vel)


def test_min_separation_time_to_goal_and_path_length():
    t = np.arange(0, 101) * DT
    a = np.c_[t, np.zeros_like(t), np.ones_like(t)]  # 1 m/s along x for ~2.08 s
    b = np.c_[2.0 - t, np.full_like(t, 0.3), np.ones_like(t)]  # towards a, 0.3 m to the side
    m = RunMetrics()
    m.set_goal(0, a[-1])
    m.set_goal(1, [5.0, 5.0, 5.0])  # never reached
    vel = np.stack([np.tile([1.0, 0, 0], (len(t), 1)), np.tile([-1.0, 0, 0], (len(t), 1))], axis=1)
    vel[-1] = 0.0  # at rest on the last tick only
    feed(m, np.stack([a, b], axis=1), vel)
    s = m.summary()
    assert s["min_separation_m"] == pytest.approx(0.3, abs=0.03)  # closest at the crossing, x gap <= 1 step
    assert s["min_separation_pair"] == [0, 1]
    assert s["path_length_m"]["0"] == pytest.approx(100 * DT, abs=1e-3)
    assert s["time_to_goal_s"]["0"] == pytest.approx(100 * DT, abs=1e-4)  # within 0.1 m but moving before that
    assert s["reached_goal"] == {"0": True, "1": False}
    assert s["time_to_goal_s"]["1"] is None
    table = Table(m.state_table(), RunMetrics.STATE_COLUMNS)
    assert table.shape == (2 * len(t), 10) and table.ids == [0, 1]
    np.testing.assert_allclose(table.rows_of(1).select("x", "y", "z"), b)  # the columns hold what they are named


def test_goal_needs_to_be_slow_and_close_and_reached_means_still_there_at_the_end():
    m = RunMetrics()
    m.set_goal(0, [0, 0, 1.0])
    m.add_states(0, 0.0, [0], np.array([[0.05, 0, 1.0]]), np.array([[0.5, 0, 0]]))  # close but fast
    assert m.summary()["time_to_goal_s"]["0"] is None
    m.add_states(1, DT, [0], np.array([[0.05, 0, 1.0]]), np.array([[0.05, 0, 0]]))
    assert m.summary()["time_to_goal_s"]["0"] == pytest.approx(DT, abs=1e-4)
    m.add_states(2, 2 * DT, [0], np.array([[0.5, 0, 1.0]]), np.zeros((1, 3)))  # drifted away
    s = m.summary()
    assert s["reached_goal"]["0"] is False and s["time_to_goal_s"]["0"] == pytest.approx(DT, abs=1e-4)
    m.add_states(2, 2 * DT, [0], np.array([[0.0, 0, 1.0]]), np.zeros((1, 3)))  # a repeated tick is ignored
    assert m.summary()["reached_goal"]["0"] is False


def test_solve_percentiles_failures_tracking_and_slack():
    m = RunMetrics()
    for k in range(100):
        ok = k % 10 != 0
        m.add_plan(3, solve_ms=float(k), ok=ok, fallback=not ok, tracking_error_m=0.01 * (k % 4), slack_max_m=0.001 * k,
                   tick=k)
    s = m.summary()
    assert s["solve_ms"]["p50"] == pytest.approx(49.5) and s["solve_ms"]["max"] == 99.0
    assert s["qp_failures"] == 10 and s["fallbacks"] == 10 and s["plans"] == 100
    assert s["tracking_error_m"]["3"]["max"] == pytest.approx(0.03, abs=1e-4)
    assert s["tracking_error_m"]["3"]["rms"] == pytest.approx(np.sqrt(np.mean((0.01 * (np.arange(100) % 4)) ** 2)), abs=1e-4)
    assert s["slack_max_m"]["3"] == pytest.approx(0.099, abs=1e-4)
    plans = Table(m.plan_table(), RunMetrics.PLAN_COLUMNS)
    assert plans.shape == (100, 5) and plans.ids == [3]
    np.testing.assert_allclose(plans.column("solve_ms"), np.arange(100.0))
    np.testing.assert_allclose(plans.column("ok"), np.arange(100) % 10 != 0)


def test_no_breach_of_the_safety_radius_gives_zeros_and_nulls():
    t = np.arange(20) * DT
    a = np.c_[t, np.zeros_like(t), np.ones_like(t)]
    b = np.c_[t, np.full_like(t, 0.25), np.ones_like(t)]  # always 0.25 m apart
    m = RunMetrics(safety_radius_m=0.2)
    feed(m, np.stack([a, b], axis=1))
    s = m.summary()
    assert s["separation_breaches"] == {"safety_radius_m": 0.2, "pair_ticks": 0, "worst_pair": None, "worst_m": None,
                                        "first_t_s": None}
    assert s["min_separation_m"] == pytest.approx(0.25)
    m1 = RunMetrics(safety_radius_m=0.2)
    feed(m1, a[:, None, :])  # one drone: no pairs at all
    assert m1.summary()["separation_breaches"]["pair_ticks"] == 0


def test_a_pair_inside_the_radius_for_three_ticks_is_three_pair_ticks_with_its_worst_distance_and_first_time():
    gaps = np.array([0.5, 0.3, 0.19, 0.15, 0.18, 0.2, 0.4])  # inside 0.2 at ticks 2, 3, 4 (0.2 itself is no breach)
    positions = np.zeros((len(gaps), 3, 3))
    positions[:, :, 2] = 1.0
    positions[:, 0, 0] = 5.0  # drone 0 far away from both
    positions[:, 2, 1] = gaps  # drones 1 and 2 close in along y
    m = RunMetrics(safety_radius_m=0.2)
    feed(m, positions)
    s = m.summary()["separation_breaches"]
    assert s["pair_ticks"] == 3 and s["worst_pair"] == [1, 2]
    assert s["worst_m"] == pytest.approx(0.15, abs=1e-9) and s["first_t_s"] == pytest.approx(2 * DT, abs=1e-4)


def test_three_drones_all_inside_the_radius_are_three_pair_ticks_per_tick():
    ticks = 5
    triangle = 0.1 * np.array([[0.0, 0, 1], [1, 0, 1], [0.5, np.sqrt(3) / 2, 1]])  # 0.1 m sides
    positions = np.repeat(triangle[None], ticks, axis=0)
    positions[:, 2, 1] += 0.01 * np.arange(ticks)  # drone 2 drifts away a little: pair 0-1 stays the closest
    m = RunMetrics(safety_radius_m=0.2)
    feed(m, positions)
    s = m.summary()["separation_breaches"]
    assert s["pair_ticks"] == 3 * ticks and s["first_t_s"] == 0.0
    assert s["worst_pair"] == [0, 1] and s["worst_m"] == pytest.approx(0.1)


def test_breaches_are_counted_against_the_radius_given_and_vectorised_for_64_drones():
    rng = np.random.default_rng(7)
    positions = rng.uniform(-1.0, 1.0, (3, 64, 3))
    m = RunMetrics(safety_radius_m=0.3)
    feed(m, positions)
    d = np.linalg.norm(positions[:, :, None, :] - positions[:, None, :, :], axis=-1)
    i, j = np.triu_indices(64, 1)
    expected = d[:, i, j]
    s = m.summary()
    assert s["separation_breaches"]["pair_ticks"] == int((expected < 0.3).sum())
    assert s["separation_breaches"]["worst_m"] == pytest.approx(expected.min(), abs=1e-4)
    assert s["min_separation_m"] == pytest.approx(expected.min(), abs=1e-4)


def test_a_coasted_tick_counts_as_answered_but_not_as_a_solve():
    m = RunMetrics()
    for k in range(10):
        m.add_plan(1, solve_ms=1.0 + k if k % 2 == 0 else 0.01, ok=True, fallback=False, tick=k, coasted=k % 2 == 1)
    s = m.summary()
    assert s["plans"] == 10 and s["coasted_ticks"] == 5
    assert s["solve_ms"]["p50"] == pytest.approx(5.0) and s["solve_ms"]["max"] == 9.0  # the solves only
    solve_ms = Table(m.plan_table(), RunMetrics.PLAN_COLUMNS).column("solve_ms")
    assert np.isnan(solve_ms[1::2]).all() and np.isfinite(solve_ms[::2]).all()
