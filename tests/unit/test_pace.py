"""The realtime clock's speed: when ticks are due, auto's measurement, lowering on misses, and the
admission line of a fixed speed the machine cannot hold (world.pace)."""

import pytest

from swarm.core.scenario import ScenarioError, load_scenario, parse_speed, with_overrides
from world.pace import MISS_LIMIT, RealtimePace, SpeedGovernor, step_down

DT = 1 / 24


def test_a_realtime_tick_is_due_one_period_of_wall_per_speed_after_its_start():
    pace = RealtimePace(0.25)
    pace.start(100.0)
    assert pace.due_wall_s(0) == 100.25 and pace.due_wall_s(3) == 101.0
    half = RealtimePace(0.25, speed=0.5)
    half.start(100.0)
    assert half.due_wall_s(0) == 100.5 and half.due_wall_s(3) == 102.0


def test_a_change_of_speed_starts_from_the_tick_before_or_from_now_when_the_world_is_behind():
    pace = RealtimePace(0.25)
    pace.start(100.0)
    pace.change(4, 0.5, wall_s=100.5)  # ahead: tick 3 was due at 101.0, tick 4 at 101.5 at half speed
    assert pace.due_wall_s(4) == pytest.approx(101.5)
    pace.change(6, 0.25, wall_s=110.0)  # far behind: no race to catch up, tick 6 is due a period from now
    assert pace.due_wall_s(6) == pytest.approx(111.0)


def test_a_world_far_behind_its_schedule_slips_it_so_the_tick_still_gives_a_full_period():
    pace = RealtimePace(0.25)
    pace.start(100.0)
    assert not pace.begin(3, 100.75 + 0.05)  # a little late (under SLIP_AFTER): it catches up
    assert pace.due_wall_s(3) == 101.0
    assert pace.begin(4, 101.2)  # tick 3 was due at 101.0: 0.2 s late is past a quarter period
    assert pace.due_wall_s(4) == pytest.approx(101.45) and pace.due_wall_s(5) == pytest.approx(101.7)
    half = RealtimePace(0.25, speed=0.5)
    half.start(100.0)
    assert not half.begin(1, 100.6) and half.begin(1, 100.7)  # at half speed a period is 0.5 s of wall


def test_speeds_step_down_to_multiples_of_a_twentieth_within_their_range():
    assert step_down(0.57) == pytest.approx(0.55)
    assert step_down(0.6) == pytest.approx(0.6)
    assert step_down(3.0) == 1.0 and step_down(0.001) == pytest.approx(0.05)


def _measure(governor: SpeedGovernor, tick_wall_s: float, drones: int = 8) -> list[str]:
    lines = []
    for tick in range(governor.measure_ticks):
        assert governor.measuring(tick) and governor.wire_speed(tick) == 0.0
        lines.append(governor.tick_done(tick, tick_wall_s, drones, 0))
    return [line for line in lines if line]


def test_auto_measures_the_tick_cost_paced_by_the_answers_then_flies_what_it_leaves_headroom_for():
    governor = SpeedGovernor(DT, "auto", drones=32)
    lines = _measure(governor, tick_wall_s=0.080)  # 80 ms per tick against 41.7
    assert not governor.measuring(governor.measure_ticks)
    assert governor.speed == pytest.approx(step_down(DT / (0.080 * 1.25)))  # 0.4
    assert governor.wire_speed(governor.measure_ticks) == governor.speed
    assert len(lines) == 1 and "cannot fly 32 drones at 1x" in lines[0] and "80.0 ms" in lines[0]
    assert governor.summary(10.0, 25.0)["tick_cost_ms"] == pytest.approx(80.0)


def test_auto_on_a_machine_that_keeps_up_flies_at_one_and_never_above():
    governor = SpeedGovernor(DT, "auto", drones=4)
    lines = _measure(governor, tick_wall_s=0.005)
    assert governor.speed == 1.0 and "flying at 1x" in lines[0] and not governor.admission


def test_auto_lowers_the_speed_when_misses_stay_above_the_limit_and_never_raises_it():
    governor = SpeedGovernor(DT, "auto", drones=10)
    _measure(governor, 0.050)  # 0.65x
    start = governor.speed
    tick = governor.measure_ticks
    lines = []
    for _ in range(governor.window_ticks):  # 20 % missed for a window: slower
        lines.append(governor.tick_done(tick, 0.01, 10, 2))
        tick += 1
    lowered = governor.speed
    assert lowered < start and next(line for line in lines if line).endswith(f"slows to {lowered:g}x real time")
    for _ in range(3 * governor.window_ticks):  # no misses at all: it stays where it is
        assert governor.tick_done(tick, 0.001, 10, 0) == ""
        tick += 1
    assert governor.speed == lowered
    for _ in range(governor.window_ticks):  # misses at the limit are no reason
        governor.tick_done(tick, 0.01, 100, int(100 * MISS_LIMIT))
        tick += 1
    assert governor.speed == lowered and len(governor.changes) == 2  # the measurement and one lowering


def test_a_fixed_speed_says_once_at_the_start_when_the_machine_cannot_hold_it_and_keeps_it():
    governor = SpeedGovernor(DT, 1.0, drones=32)
    assert not governor.measuring(0) and governor.wire_speed(0) == 1.0
    lines = [governor.tick_done(t, 0.04, 32, 16) for t in range(3 * governor.window_ticks)]
    said = [line for line in lines if line]
    assert len(said) == 1 and lines.index(said[0]) == governor.window_ticks - 1
    assert "cannot fly 32 drones at 1x real time: over the first 2 s 50 % of their ticks were missed" in said[0]
    assert "--speed auto would fly about 0.4x" in said[0]
    assert governor.speed == 1.0 and governor.changes == []


def test_a_fixed_speed_whose_world_ticks_take_longer_than_a_period_says_so_even_without_misses():
    governor = SpeedGovernor(DT, 1.0, drones=48)
    lines = [governor.tick_done(t, 3 * DT, 48, 0) for t in range(2 * governor.window_ticks)]
    said = [line for line in lines if line]
    assert len(said) == 1 and "0 % of their ticks were missed and a tick took 125 ms" in said[0]
    assert "(it flew 0.33x)" in said[0] and "--speed auto would fly about 0.25x" in said[0]
    assert governor.tick_cost_ms == pytest.approx(125.0)


def test_a_fixed_speed_the_machine_holds_says_nothing():
    governor = SpeedGovernor(DT, 0.5, drones=4)
    assert all(governor.tick_done(t, 0.01, 4, 0) == "" for t in range(100))
    assert governor.summary(5.0, 10.0) == {"setting": 0.5, "final": 0.5, "flown": 0.5, "tick_cost_ms": None,
                                           "admission": "", "slipped_ticks": 0, "changes": []}


@pytest.mark.parametrize("bad", [0.0, 1.5, -1, "fast", True])
def test_a_speed_is_auto_or_a_fraction_of_real_time(bad):
    with pytest.raises(ScenarioError, match="must be \"auto\" or a number in \\[0.05, 1\\]"):
        with_overrides(load_scenario("swap4"), speed=bad)
    assert parse_speed("auto") == "auto" and parse_speed(0.5) == 0.5
