"""When the supervisor ends a run and which losses it records (swarm.services.stopping)."""

import pytest

from swarm.core.choices import StopReason
from swarm.services.stopping import DEFAULT_UNTIL_DONE_LIMIT_S, UNTIL_DONE_SETTLE_S, LossLedger, StopRule, run_limit_s


def test_until_done_without_a_duration_has_a_limit_and_an_open_run_has_none():
    assert run_limit_s(None, until_done=True) == DEFAULT_UNTIL_DONE_LIMIT_S
    assert run_limit_s(None, until_done=False) is None
    assert run_limit_s(7.0, until_done=True) == 7.0


def test_until_done_stops_once_every_drone_has_held_its_goal_for_the_settling_time():
    rule = StopRule(until_done=True, limit_s=60.0)
    dt = 1 / 24
    assert rule.observe(1.0, all_at_goal=True) is None
    assert rule.observe(1.0 + dt, all_at_goal=False) is None  # left it again: the settling starts afresh
    t = 2.0
    assert rule.observe(t, all_at_goal=True) is None
    while rule.observe(t, all_at_goal=True) is None:
        t += dt
    assert t - 2.0 == pytest.approx(UNTIL_DONE_SETTLE_S, abs=dt)
    assert rule.observe(t, all_at_goal=True) is StopReason.ALL_AT_GOAL


def test_goals_do_not_stop_a_run_that_was_not_asked_to_stop_there():
    rule = StopRule(until_done=False, limit_s=None)
    assert all(rule.observe(k / 24, all_at_goal=True) is None for k in range(1000))


def test_the_limit_stops_a_run_at_its_first_states_there_and_fails_an_until_done_run():
    rule = StopRule(until_done=True, limit_s=5 / 24)
    assert rule.observe(4 / 24, all_at_goal=False) is None
    assert rule.observe(5 * (1 / 24), all_at_goal=False) is StopReason.DURATION  # 0.20833333333333331
    assert rule.failure_at_limit() == "not every drone reached its goal within 0.2 s"
    timed = StopRule(until_done=False, limit_s=3.0)
    assert timed.observe(3.0, all_at_goal=False) is StopReason.DURATION
    assert timed.failure_at_limit() is None  # a timed run is meant to stop there


def test_a_loss_is_recorded_once_however_often_it_is_noticed():
    ledger = LossLedger()
    assert ledger.lost(3, stopping=False)
    assert not ledger.lost(3, stopping=False)  # its liveliness token after its process's exit


def test_a_leave_is_no_loss_and_after_a_join_a_loss_counts_again():
    ledger = LossLedger()
    ledger.left(2)
    assert not ledger.lost(2, stopping=False)
    ledger.joined(2)
    assert ledger.lost(2, stopping=False)


def test_nothing_is_a_loss_while_the_run_stops():
    ledger = LossLedger()
    assert not ledger.lost(1, stopping=True)
    assert ledger.lost(1, stopping=False)  # it was not marked gone by the refused notice
