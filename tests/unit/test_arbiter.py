"""world.arbiter without processes: joins and their refusals, ready and leave, the lockstep hang rule,
the realtime lateness judge, late, out-of-order and out-of-range commands, gap bridging, lost and silent
agents."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.attitude import MAX_TILT_SETPOINT_RAD
from swarm.core.choices import ControlInterface, DroneMode, EventKind, HoldReason
from swarm.core.command_buffer import MAX_DELAY_TICKS
from swarm.core.vehicle import CF2X
from swarm.protocol import wire
from world.arbiter import (
    ANSWER_GRACE_S,
    BRIDGE_TICKS,
    FIRST_ANSWER_TIMEOUT_S,
    GUARD_HOLD_S,
    HANG_TIMEOUT_S,
    LATE_WINDOW_TICKS,
    LOSS_CONFIRM_S,
    MAX_ANSWER_AGE_S,
    SLOW_ANSWER_FACTOR,
    SLOW_ANSWER_WINDOW_TICKS,
    WARM_UP_ANSWERS,
    WATCHDOG_S,
    Arbiter,
    FlyRow,
    HoverAt,
    SlotState,
)

DT_S = 1 / 48
GOAL = np.array([0.0, 0.0, 1.0])
RPM = np.array([15000.0, 15001.0, 15002.0, 15003.0])


def inside(point) -> bool:
    return all(-5.0 <= c <= 5.0 for c in point)


def start(drone_id: int) -> np.ndarray:
    return np.array([float(drone_id), 0.0, 1.0])


def flown(*drone_ids: int, now: float = 0.0, tick: int = 0, warm_up_answers: int = 0) -> Arbiter:
    """An arbiter whose drones joined, said ready and are flown from `tick` on (agents past their
    warm-up unless warm_up_answers is given)."""
    arbiter = Arbiter(inside, DT_S, warm_up_answers=warm_up_answers)
    for drone_id in drone_ids:
        assert arbiter.join(drone_id, start(drone_id), GOAL, pid=100 + drone_id, host="h", now=now).changed
        assert arbiter.ready(drone_id).changed
    arbiter.admit(tick, now)
    assert all(arbiter.slots[i].state is SlotState.FLOWN for i in drone_ids)
    return arbiter


def physics(arbiter: Arbiter, yaw_rad: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """(ids, state12) of the arbiter's drones, each at its start with heading yaw_rad."""
    ids = np.array(sorted(arbiter.slots), dtype=np.int64)
    state12 = np.zeros((len(ids), 12))
    for row, drone_id in enumerate(ids):
        state12[row, :3] = start(int(drone_id))
        state12[row, 8] = yaw_rad
    return ids, state12


def state_of(arbiter: Arbiter, yaw_rad: float = 0.3):
    ids, state12 = physics(arbiter, yaw_rad)
    return dict(zip((int(i) for i in ids), state12, strict=True)).get


def flight(arbiter: Arbiter, tick: int, drone_id: int = 1):
    ids, state12 = physics(arbiter)
    flights = arbiter.decide(tick, ids, state12)
    return flights[list(ids).index(drone_id)]


def command(drone_id: int, tick: int, rpm=RPM, aim_tick: int = -1, trajectory_m=None, rpm_ahead=None) -> wire.MotorCommand:
    return wire.MotorCommand(drone_id=drone_id, tick=tick, rpm=np.asarray(rpm, float), seq=tick, aim_tick=aim_tick,
                             trajectory_m=np.zeros((0, 3)) if trajectory_m is None else trajectory_m,
                             rpm_ahead=np.zeros((0, 4)) if rpm_ahead is None else rpm_ahead)


SETPOINT = np.array([CF2X.weight_n, 0.1, -0.05, 0.2])


def attitude_command(drone_id: int, tick: int, setpoint=SETPOINT, aim_tick: int = -1,
                     setpoints_ahead=None) -> wire.AttitudeCommand:
    thrust, roll, pitch, yaw_rate = (float(v) for v in setpoint)
    return wire.AttitudeCommand(drone_id=drone_id, tick=tick, thrust_n=thrust, roll_rad=roll, pitch_rad=pitch,
                                yaw_rate_radps=yaw_rate, seq=tick, aim_tick=aim_tick,
                                setpoints_ahead=np.zeros((0, 4)) if setpoints_ahead is None else setpoints_ahead)


# ---- joins ----------------------------------------------------------------------------------------


def test_a_join_is_refused_while_a_live_agent_flies_the_drone_or_one_is_queued_for_it():
    arbiter = flown(1)
    refused = arbiter.join(1, start(1), GOAL, pid=7, host="h", now=1.0)
    assert not refused.changed and refused.refusal == "drone id 1 is already flown by a live agent"
    assert arbiter.join(2, start(2), GOAL, pid=8, host="h", now=1.0).changed  # queued until the next tick
    assert arbiter.join(2, start(2), GOAL, pid=9, host="h", now=1.0).refusal == "drone id 2 is already flown by a live agent"
    arbiter.admit(1, 1.0)
    assert arbiter.slots[2].state is SlotState.WAITING and arbiter.slots[2].pid == 8
    assert arbiter.join(2, start(2), GOAL, pid=9, host="h", now=1.0).refusal  # waiting for its ready: still its agent's


def test_the_same_agent_asking_again_for_its_slot_gets_it_again():
    """64 agents starting on 2 cores: the world answered a join after the agent's query had timed out,
    and the retry was refused as "already flown": the agent exited and the run failed."""
    arbiter = Arbiter(inside, DT_S)
    assert arbiter.join(2, start(2), GOAL, pid=8, host="a", now=0.0).changed
    again = arbiter.join(2, start(2), GOAL, pid=8, host="a", now=0.5)  # queued: the same agent
    assert not again.refusal and not again.changed and not again.reports
    assert len(arbiter.pending) == 1
    arbiter.admit(1, 1.0)
    assert not arbiter.join(2, start(2), GOAL, pid=8, host="a", now=1.5).refusal  # spawned, waiting: still its slot
    assert arbiter.join(2, start(2), GOAL, pid=8, host="b", now=1.5).refusal  # the same pid on another host
    assert arbiter.join(2, start(2), GOAL, pid=9, host="a", now=1.5).refusal  # another agent
    arbiter.ready(2)
    arbiter.admit(2, 2.0)
    assert arbiter.join(2, start(2), GOAL, pid=8, host="a", now=2.5).refusal  # flown: no join can be a retry


def test_a_join_whose_start_is_outside_the_bounds_is_refused():
    arbiter = Arbiter(inside, DT_S)
    refused = arbiter.join(3, np.array([0.0, 6.0, 1.0]), GOAL, pid=7, host="h", now=0.0)
    # the start as the old world wrote it (a list of numpy floats)
    assert refused.refusal == "start [0.0, 6.0, 1.0] is outside the world bounds"
    assert not arbiter.pending and not arbiter.admit(0, 0.0).spawned
    assert arbiter.join(3, np.array([0.0, 5.0, 1.0]), GOAL, pid=7, host="h", now=0.0).changed  # faces included


def test_a_join_is_spawned_at_the_next_admit_and_reported():
    arbiter = Arbiter(inside, DT_S)
    outcome = arbiter.join(4, start(4), GOAL, pid=7, host="h", now=0.0)
    assert outcome.changed and not outcome.reports and not arbiter.slots
    admission = arbiter.admit(5, 2.0)
    assert [s.drone_id for s in admission.spawned] == [4] and admission.removed == []
    assert [(r.kind, r.drone_id, r.text) for r in admission.reports] == [
        (EventKind.JOIN, 4, "drone 4 spawned at [4.0, 0.0, 1.0]")]
    assert arbiter.slots[4].joined_tick == 5 and arbiter.counts.joins == 1
    assert arbiter.admit(6, 2.1).spawned == []


def test_a_rejoin_of_a_held_drone_drops_the_previous_agents_command_and_trajectory():
    arbiter = flown(1)
    trajectory = np.cumsum(np.full((20, 3), 0.01), axis=0) + start(1)
    arbiter.accept_command(command(1, 0, trajectory_m=trajectory, rpm_ahead=np.tile(RPM, (5, 1))), tick=0, now=0.0)
    arbiter.decide(0, *physics(arbiter))
    arbiter.agent_lost(1, state_of(arbiter))
    assert arbiter.slots[1].state is SlotState.HELD

    outcome = arbiter.join(1, start(1), np.array([1.0, 2.0, 3.0]), pid=200, host="box", now=1.0)
    assert outcome.changed and not outcome.refusal
    assert [(r.kind, r.text) for r in outcome.reports] == [(EventKind.REJOIN, "agent pid 200 on box took drone 1 back")]
    slot = arbiter.slots[1]
    assert slot.state is SlotState.WAITING and slot.agent_alive and slot.pid == 200 and not slot.ready
    assert slot.trajectory_m is None and slot.trajectory_tick == -1 and slot.command_lag_ticks == -1
    assert slot.plans.row_for(1) == (None, False) and (slot.in_time_ticks == -1).all()
    assert slot.goal_m.tolist() == [1.0, 2.0, 3.0] and slot.command_wall_s == 1.0
    modes, lags, ticks = arbiter.relay(np.array([1]), np.zeros((1, 21, 3)))
    assert modes.tolist() == [DroneMode.WAITING] and lags.tolist() == [-1] and ticks.tolist() == [-1]
    # flown again once ready, but nothing of the old agent's rows or plan: it holds where it is
    arbiter.ready(1)
    arbiter.admit(1, 1.0)
    assert arbiter.slots[1].state is SlotState.FLOWN
    hold = flight(arbiter, 1)
    assert isinstance(hold, HoverAt) and hold.velocity_mps is None and hold.position_m.tolist() == start(1).tolist()


# ---- ready and leave ------------------------------------------------------------------------------


def test_ready_is_flown_from_the_next_admit_on():
    arbiter = Arbiter(inside, DT_S)
    arbiter.join(1, start(1), GOAL, pid=7, host="h", now=0.0)
    arbiter.admit(0, 0.0)
    assert arbiter.ready_count() == 0 and isinstance(flight(arbiter, 0), HoverAt)  # waiting: held at its start
    assert arbiter.ready(1).changed and arbiter.ready_count() == 1
    assert arbiter.slots[1].state is SlotState.WAITING  # not before the next tick
    arbiter.accept_command(command(1, 1), tick=1, now=0.5)
    arbiter.admit(1, 0.6)
    slot = arbiter.slots[1]
    assert slot.state is SlotState.FLOWN and slot.flown_since_tick == 1 and slot.command_tick == 0
    assert slot.command_wall_s == 0.6
    assert isinstance(flight(arbiter, 1), FlyRow)
    assert not arbiter.ready(1).changed  # flown already
    assert not arbiter.ready(9).changed  # nobody's


def test_ready_before_the_spawn_counts():
    arbiter = Arbiter(inside, DT_S)
    arbiter.join(1, start(1), GOAL, pid=7, host="h", now=0.0)
    assert arbiter.ready(1).changed and arbiter.ready_count() == 1
    arbiter.admit(3, 0.0)
    assert arbiter.slots[1].state is SlotState.FLOWN and arbiter.slots[1].flown_since_tick == 3


def test_a_leave_holds_the_drone_until_it_is_removed_at_the_next_tick_and_reported():
    arbiter = flown(1, 2)
    assert arbiter.leave(1).changed
    slot = arbiter.slots[1]
    assert slot.state is SlotState.LEAVING and not slot.agent_alive
    modes, _, _ = arbiter.relay(np.array([1, 2]), np.zeros((2, 5, 3)))
    assert modes.tolist() == [DroneMode.HOVER_HOLD, DroneMode.FLOWN]  # the wire modes stay 0, 1, 2
    assert isinstance(flight(arbiter, 0, 1), HoverAt)
    assert not arbiter.agent_lost(1, state_of(arbiter)).reports  # its token goes with it: no fault
    assert not arbiter.ready(1).changed
    assert not arbiter.accept_command(command(1, 0), tick=0, now=0.0).changed
    admission = arbiter.admit(1, 0.1)
    assert admission.removed == [1] and 1 not in arbiter.slots and 2 in arbiter.slots
    assert [(r.kind, r.drone_id, r.text) for r in admission.reports] == [
        (EventKind.LEAVE, 1, "drone 1 left; its body was removed")]
    assert arbiter.counts.leaves == 1
    assert arbiter.admit(2, 0.2).removed == []
    assert not arbiter.leave(1).changed


# ---- the lockstep hang rule -----------------------------------------------------------------------


def test_the_collector_is_told_only_once_every_awaited_drone_has_answered_the_asked_tick():
    arbiter = flown(1, 2, 3)
    assert arbiter.all_answered()  # nothing asked yet
    arbiter.asked(0, asked_at=0.0)
    assert not arbiter.all_answered()
    arbiter.accept_command(command(1, 0), tick=0, now=0.01)
    arbiter.accept_command(command(1, 0), tick=0, now=0.011)  # the same drone again is no other's answer
    arbiter.accept_command(command(2, 0), tick=0, now=0.02)
    assert not arbiter.all_answered()
    arbiter.accept_command(command(3, 0), tick=0, now=0.03)
    assert arbiter.all_answered()
    assert arbiter.hold_silent(0, 0.03, 0.0, state_of(arbiter)).drone_ids == []  # the truth agrees
    arbiter.accept_command(command(1, 1), tick=1, now=0.04)  # one answered ahead is not awaited at the next ask
    arbiter.asked(1, asked_at=0.05)
    arbiter.accept_command(command(2, 1), tick=1, now=0.06)
    assert not arbiter.all_answered()
    arbiter.accept_command(command(3, 1), tick=1, now=0.07)
    assert arbiter.all_answered()



@pytest.mark.parametrize(("last_command_s", "asked_s", "silent_s"), [
    (10.0, 10.05, 10.0 + HANG_TIMEOUT_S),  # a recent command: silent HANG_TIMEOUT_S after it
    (5.0, 10.0, 10.0 + ANSWER_GRACE_S),  # an old one: the tick's grace still counts
])
def test_an_unanswering_agent_is_held_silent_at_the_later_of_its_timeout_and_the_grace(last_command_s, asked_s, silent_s):
    arbiter = flown(1, 2, now=last_command_s)
    for drone_id in (1, 2):
        arbiter.accept_command(command(drone_id, 0), tick=0, now=last_command_s)
    arbiter.decide(0, *physics(arbiter))
    arbiter.accept_command(command(2, 1), tick=1, now=asked_s + 0.01)  # drone 2 answers tick 1, drone 1 not

    before = arbiter.hold_silent(1, silent_s - 1e-6, asked_s, state_of(arbiter))
    assert before.drone_ids == [1] and before.silent_at == pytest.approx(silent_s) and not before.reports
    assert arbiter.slots[1].state is SlotState.FLOWN and arbiter.counts.deadline_misses == 0

    at = arbiter.hold_silent(1, silent_s + 1e-6, asked_s, state_of(arbiter, yaw_rad=0.7))
    assert at.drone_ids == [] and at.silent_at is None
    assert [(r.kind, r.drone_id, r.fault) for r in at.reports] == [(EventKind.AGENT_SILENT, 1, True)]
    assert at.reports[0].text.startswith("no command from drone 1's agent for ")
    slot = arbiter.slots[1]
    assert slot.state is SlotState.HELD and slot.hold_reason is HoldReason.AGENT_SILENT
    assert slot.hold_position_m.tolist() == start(1).tolist() and slot.hold_yaw_rad == 0.7
    assert arbiter.counts.deadline_misses == 1
    assert arbiter.hold_silent(1, silent_s + 1.0, asked_s, state_of(arbiter)).drone_ids == []  # no longer waited for
    held = flight(arbiter, 1)
    assert isinstance(held, HoverAt) and held.yaw_rad == 0.7 and held.velocity_mps is None


def test_agents_late_together_are_a_slow_machine_not_hung_ones():
    arbiter = flown(1, 2, 3, 4, now=0.0)
    for drone_id in (1, 2, 3, 4):
        arbiter.accept_command(command(drone_id, 0), tick=0, now=0.0)
    arbiter.decide(0, *physics(arbiter))
    arbiter.accept_command(command(4, 1), tick=1, now=0.1)  # one of four answered tick 1 (asked at 0.05)
    slow = arbiter.hold_silent(1, 1.0, 0.05, state_of(arbiter))  # the others are 1 s old: still awaited
    assert slow.drone_ids == [1, 2, 3] and slow.silent_at is None and not slow.reports
    assert all(arbiter.slots[i].state is SlotState.FLOWN for i in (1, 2, 3))
    arbiter.accept_command(command(3, 1), tick=1, now=1.1)  # half have answered: the laggards are behind
    behind = arbiter.hold_silent(1, 1.2, 0.05, state_of(arbiter))
    assert behind.drone_ids == [] and [r.drone_id for r in behind.reports] == [1, 2]
    assert {r.kind for r in behind.reports} == {EventKind.AGENT_SILENT}


def test_on_a_machine_where_every_answer_is_slow_an_agent_is_silent_only_well_past_the_slowest():
    """32 agents on 2 cores: the first ticks are answered up to ~0.4 s after they are asked, by all of
    them. The hang timeout grows to SLOW_ANSWER_FACTOR times the slowest recent answer."""
    arbiter = flown(1, 2, 3, now=0.0)
    for drone_id in (1, 2, 3):
        arbiter.accept_command(command(drone_id, 0), tick=0, now=0.9)
    arbiter.decide(0, *physics(arbiter))
    arbiter.asked(1, 1.0)
    arbiter.accept_command(command(2, 1), tick=1, now=1.1)
    arbiter.accept_command(command(3, 1), tick=1, now=1.3)  # 0.3 s after it was asked
    slot = arbiter.slots[1]
    assert arbiter.silent_at(slot, 1.0) == pytest.approx(slot.command_wall_s + SLOW_ANSWER_FACTOR * 0.3)
    assert arbiter.hold_silent(1, 0.9 + HANG_TIMEOUT_S + 0.01, 1.0, state_of(arbiter)).drone_ids == [1]
    held = arbiter.hold_silent(1, 0.9 + SLOW_ANSWER_FACTOR * 0.3 + 0.01, 1.0, state_of(arbiter))
    assert [(r.kind, r.drone_id) for r in held.reports] == [(EventKind.AGENT_SILENT, 1)]
    # the slow ticks pass out of the window: quick answers bring the hang timeout back down
    for tick in range(2, 2 + SLOW_ANSWER_WINDOW_TICKS):
        arbiter.decide(tick - 1, *physics(arbiter))
        arbiter.asked(tick, 10.0 + tick)
        for drone_id in (2, 3):
            arbiter.accept_command(command(drone_id, tick), tick=tick, now=10.0 + tick + 0.005)
    assert arbiter.silent_at(arbiter.slots[2], 0.0) == pytest.approx(arbiter.slots[2].command_wall_s + HANG_TIMEOUT_S)


def test_an_agent_first_answers_may_be_slow_but_not_forever():
    arbiter = flown(1, 2, now=0.0, warm_up_answers=WARM_UP_ANSWERS)  # flown from tick 0, not answered yet
    arbiter.accept_command(command(2, 0), tick=0, now=0.1)
    waiting = arbiter.hold_silent(0, 3.0, 0.0, state_of(arbiter))  # 3 s without a first answer: slow, awaited
    assert waiting.drone_ids == [1] and not waiting.reports
    assert arbiter.miss_deadline(0, 3.0, state_of(arbiter)) == [] and arbiter.slots[1].state is SlotState.FLOWN
    late = arbiter.miss_deadline(0, FIRST_ANSWER_TIMEOUT_S + 0.1, state_of(arbiter))
    assert [(r.kind, r.drone_id) for r in late] == [(EventKind.AGENT_SILENT, 1)]
    slot = arbiter.slots[2]  # once warmed up, the usual hang timeout
    slot.answers = WARM_UP_ANSWERS - 1
    assert arbiter.silent_at(slot, 0.0) == pytest.approx(slot.command_wall_s + FIRST_ANSWER_TIMEOUT_S)
    slot.answers = WARM_UP_ANSWERS
    assert arbiter.silent_at(slot, 0.0) == pytest.approx(slot.command_wall_s + HANG_TIMEOUT_S)


def test_the_deadline_counts_a_miss_of_each_awaited_agent_and_holds_the_silent_ones():
    arbiter = flown(1, 2, now=0.0)
    arbiter.accept_command(command(1, 0), tick=0, now=0.0)
    arbiter.accept_command(command(2, 0), tick=0, now=1.9)
    arbiter.decide(0, *physics(arbiter))
    reports = arbiter.miss_deadline(1, 2.0, state_of(arbiter))
    assert arbiter.counts.deadline_misses == 2
    assert [(r.kind, r.drone_id) for r in reports] == [(EventKind.AGENT_SILENT, 1)]  # drone 2 answered 0.1 s ago
    assert arbiter.slots[1].state is SlotState.HELD and arbiter.slots[2].state is SlotState.FLOWN


# ---- commands -------------------------------------------------------------------------------------


def test_a_command_more_than_three_ticks_late_is_not_flown_and_is_counted():
    arbiter = flown(1)
    for tick in range(14):
        arbiter.decide(tick, *physics(arbiter))  # nothing answered: the world is at tick 14 now
    ahead = np.tile(RPM + 1.0, (4, 1))
    # aimed as far ahead as an agent aims (MAX_DELAY_TICKS): its rows would cover tick 14
    assert arbiter.accept_command(command(1, 10, rpm=RPM + 7.0, aim_tick=13, rpm_ahead=ahead), tick=14, now=0.0).changed
    assert arbiter.counts.too_late == 1 and arbiter.slots[1].command_lag_ticks == 4
    assert arbiter.slots[1].command_tick == 10
    assert isinstance(flight(arbiter, 14), HoverAt)
    assert arbiter.slots[1].in_time_ticks.max() == -1

    arbiter = flown(1)
    for tick in range(13):
        arbiter.decide(tick, *physics(arbiter))
    arbiter.accept_command(command(1, 10, rpm=RPM + 7.0, aim_tick=13), tick=13, now=0.0)  # 3 late: flown
    assert arbiter.counts.too_late == 0 and arbiter.slots[1].command_lag_ticks == 3
    fly = flight(arbiter, 13)
    assert isinstance(fly, FlyRow) and fly.values.tolist() == (RPM + 7.0).tolist()


def at_tick(arbiter: Arbiter, tick: int) -> Arbiter:
    """The world stepped ticks 0 .. tick - 1 (nobody answered): it waits for tick `tick`'s commands."""
    ids, state12 = physics(arbiter)
    for t in range(tick):
        arbiter.decide(t, ids, state12)
    return arbiter


@pytest.mark.parametrize("lag", [0, 1, MAX_DELAY_TICKS, MAX_DELAY_TICKS + 1])
def test_a_command_up_to_the_delay_limit_late_is_flown_and_a_later_one_counted_as_before(lag):
    arbiter = at_tick(flown(1), 10)
    aim_tick = min(10, 10 - lag + MAX_DELAY_TICKS)  # it would cover tick 10 (a one-row command covers one more)
    outcome = arbiter.accept_command(command(1, 10 - lag, rpm=RPM + lag, aim_tick=aim_tick), tick=10, now=0.0)
    assert outcome.changed and outcome.refusal == ""
    slot = arbiter.slots[1]
    assert slot.command_tick == 10 - lag and slot.command_lag_ticks == lag
    fly = flight(arbiter, 10)
    if lag <= MAX_DELAY_TICKS:
        assert arbiter.counts.too_late == 0
        assert isinstance(fly, FlyRow) and fly.values.tolist() == (RPM + lag).tolist()
    else:
        assert arbiter.counts.too_late == 1 and isinstance(fly, HoverAt)


def test_a_command_for_a_tick_the_world_has_not_published_is_refused_and_does_not_freeze_the_drone():
    arbiter = at_tick(flown(1), 5)
    slot = arbiter.slots[1]
    for future in (10**9, 6):  # absurdly far, and the very next tick (not published while at tick 5)
        outcome = arbiter.accept_command(command(1, future, rpm=RPM + 9.0), tick=5, now=0.2)
        assert not outcome.changed and not outcome.reports
        assert outcome.refusal == f"command for tick {future}: the world is at tick 5"
        assert slot.command_tick == -1 and slot.command_wall_s == 0.0 and slot.command_lag_ticks == -1
        assert slot.plans.row_for(10**9) == (None, False)
    assert arbiter.hold_silent(5, 0.3, 0.3, state_of(arbiter)).drone_ids == [1]  # still awaited for tick 5
    # the agent's own command for the tick is taken and flown: the drone is not frozen
    outcome = arbiter.accept_command(command(1, 5, rpm=RPM + 5.0), tick=5, now=0.3)
    assert outcome.changed and outcome.refusal == "" and slot.command_tick == 5
    fly = flight(arbiter, 5)
    assert isinstance(fly, FlyRow) and fly.values.tolist() == (RPM + 5.0).tolist()
    assert arbiter.accept_command(command(1, 6, rpm=RPM + 6.0), tick=6, now=0.4).changed
    fly = flight(arbiter, 6)
    assert isinstance(fly, FlyRow) and fly.values.tolist() == (RPM + 6.0).tolist()
    assert arbiter.counts.too_late == 0


def test_a_command_older_than_the_answer_window_is_refused_and_one_just_inside_it_counted_too_late():
    arbiter = flown(1)
    window = arbiter.max_answer_age_ticks
    assert window == round(MAX_ANSWER_AGE_S * 48) == 1440  # 30 s at 48 Hz: more than any link fault holds one up
    at_tick(arbiter, window + 2)
    old = arbiter.accept_command(command(1, 1), tick=window + 2, now=0.5)
    assert not old.changed and old.refusal == f"command for tick 1: more than {window} ticks before tick {window + 2}"
    assert arbiter.slots[1].command_tick == -1 and arbiter.counts.too_late == 0
    inside_window = arbiter.accept_command(command(1, 2), tick=window + 2, now=0.5)
    assert inside_window.changed and inside_window.refusal == ""
    assert arbiter.slots[1].command_tick == 2 and arbiter.counts.too_late == 1
    assert Arbiter(inside, 1.0).max_answer_age_ticks == 30  # in ticks of the run's control rate


def test_a_command_aimed_more_than_the_delay_limit_ahead_is_refused():
    arbiter = at_tick(flown(1), 5)
    far = arbiter.accept_command(command(1, 5, rpm=RPM + 4.0, aim_tick=5 + MAX_DELAY_TICKS + 1), tick=5, now=0.1)
    assert not far.changed and far.refusal == "command for tick 5 aims at tick 9: more than 3 ticks ahead"
    assert arbiter.slots[1].command_tick == -1 and arbiter.slots[1].plans.row_for(9) == (None, False)
    # as far ahead as an agent aims: flown from the aimed tick on
    assert arbiter.accept_command(command(1, 5, rpm=RPM + 3.0, aim_tick=5 + MAX_DELAY_TICKS), tick=5, now=0.1).changed
    for tick in range(5, 8):
        assert isinstance(flight(arbiter, tick), HoverAt), tick
    fly = flight(arbiter, 8)
    assert isinstance(fly, FlyRow) and fly.values.tolist() == (RPM + 3.0).tolist()


@pytest.mark.parametrize("where", ["rpm", "rpm_ahead"])
def test_rpm_above_the_motor_limit_are_refused_and_not_flown(where):
    arbiter = flown(1)
    over = np.array([15000.0, CF2X.max_rpm + 2.0, 15000.0, 15000.0])
    bad = command(1, 0, rpm=over) if where == "rpm" else command(1, 0, rpm_ahead=np.vstack((RPM, over)))
    outcome = arbiter.accept_command(bad, tick=0, now=0.1)
    assert not outcome.changed
    assert outcome.refusal == f"command for tick 0: {CF2X.max_rpm + 2.0:.1f} rpm is above the motor limit 21702.6 rpm"
    assert arbiter.slots[1].command_tick == -1 and isinstance(flight(arbiter, 0), HoverAt)


def test_rpm_at_the_motor_limit_within_float_noise_are_flown():
    arbiter = flown(1)
    top = np.full(4, CF2X.max_rpm + 0.5)
    outcome = arbiter.accept_command(command(1, 0, rpm=top, rpm_ahead=np.full((2, 4), CF2X.max_rpm)), tick=0, now=0.1)
    assert outcome.changed and outcome.refusal == ""
    fly = flight(arbiter, 0)
    assert isinstance(fly, FlyRow) and fly.values.tolist() == top.tolist()


def test_an_out_of_order_command_is_ignored():
    arbiter = flown(1)
    arbiter.accept_command(command(1, 5, rpm=RPM + 5.0), tick=5, now=0.0)
    assert not arbiter.accept_command(command(1, 4, rpm=RPM + 4.0, aim_tick=5), tick=5, now=0.1).changed
    slot = arbiter.slots[1]
    assert slot.command_tick == 5 and slot.command_wall_s == 0.0
    fly = flight(arbiter, 5)
    assert isinstance(fly, FlyRow) and fly.values.tolist() == (RPM + 5.0).tolist()


def test_a_command_rides_with_its_trajectory_which_is_relayed_while_the_drone_is_flown():
    arbiter = flown(1)
    trajectory = np.arange(9.0).reshape(3, 3)
    arbiter.accept_command(command(1, 0, trajectory_m=trajectory), tick=0, now=0.0)
    out = np.zeros((1, 5, 3))
    modes, lags, ticks = arbiter.relay(np.array([1]), out)
    assert modes.tolist() == [DroneMode.FLOWN] and lags.tolist() == [0] and ticks.tolist() == [0]
    assert out[0, :3].tolist() == trajectory.tolist() and out[0, 3:].tolist() == [trajectory[2].tolist()] * 2
    arbiter.accept_trajectory(1, 0, trajectory + 1.0)  # not newer: kept
    assert arbiter.slots[1].trajectory_m.tolist() == trajectory.tolist()
    arbiter.accept_trajectory(1, 1, trajectory + 1.0)
    assert arbiter.slots[1].trajectory_tick == 1
    arbiter.agent_lost(1, state_of(arbiter))
    out.fill(0.0)
    assert arbiter.relay(np.array([1]), out)[2].tolist() == [-1] and not out.any()  # held: nothing relayed


# ---- gap bridging ---------------------------------------------------------------------------------


def test_a_gap_follows_the_agents_trajectory_for_up_to_twelve_ticks_then_holds_where_it_got_to():
    arbiter = flown(1)
    trajectory = start(1) + np.outer(np.arange(31), [0.01, 0.0, 0.002])
    arbiter.accept_command(command(1, 0, trajectory_m=trajectory), tick=0, now=0.0)
    assert isinstance(flight(arbiter, 0), FlyRow)
    assert isinstance(flight(arbiter, 1), FlyRow)  # a one-row command covers the tick after it too
    assert BRIDGE_TICKS == 12
    for tick in range(2, 13):
        bridge = flight(arbiter, tick)
        assert isinstance(bridge, HoverAt), tick
        assert bridge.position_m.tolist() == trajectory[tick].tolist()
        assert bridge.velocity_mps == pytest.approx(np.array([0.01, 0.0, 0.002]) / DT_S)
        assert bridge.yaw_rad == 0.3  # the heading it had when the gap began
    for tick in range(13, 17):
        stop = flight(arbiter, tick)
        assert isinstance(stop, HoverAt) and stop.velocity_mps is None
        assert stop.position_m.tolist() == trajectory[12].tolist()
    arbiter.accept_command(command(1, 17), tick=17, now=0.0)
    assert isinstance(flight(arbiter, 17), FlyRow)
    assert arbiter.slots[1].gap_hold_m is None


def test_a_gap_without_a_trajectory_holds_where_it_began():
    arbiter = flown(1)
    arbiter.accept_command(command(1, 0), tick=0, now=0.0)
    for tick in (0, 1):
        flight(arbiter, tick)
    ids, state12 = physics(arbiter)
    state12[0, :3] = [0.5, 0.5, 0.5]
    hold = arbiter.decide(2, ids, state12)[0]
    assert isinstance(hold, HoverAt) and hold.position_m.tolist() == [0.5, 0.5, 0.5] and hold.velocity_mps is None
    state12[0, :3] = [0.9, 0.9, 0.9]
    assert arbiter.decide(3, ids, state12)[0].position_m.tolist() == [0.5, 0.5, 0.5]


# ---- lost, silent and late agents -----------------------------------------------------------------


def test_a_lost_agent_is_held_at_once_and_reported_after_the_confirmation_delay():
    arbiter = flown(1)
    arbiter.accept_command(command(1, 0), tick=0, now=0.0)
    ids, state12 = physics(arbiter)
    state12[0, :3], state12[0, 8] = [1.5, 0.5, 2.0], -0.4
    outcome = arbiter.agent_lost(1, dict(zip([1], state12, strict=True)).get)
    assert outcome.changed
    [report] = outcome.reports
    assert (report.kind, report.drone_id, report.fault, report.after_s) == (EventKind.AGENT_LOST, 1, True, LOSS_CONFIRM_S)
    assert report.text == "agent of drone 1 is gone (liveliness lost)"
    slot = arbiter.slots[1]
    assert slot.state is SlotState.HELD and slot.hold_reason is HoldReason.AGENT_LOST and not slot.agent_alive
    hold = arbiter.decide(0, ids, state12)[0]
    assert isinstance(hold, HoverAt) and hold.position_m.tolist() == [1.5, 0.5, 2.0] and hold.yaw_rad == -0.4
    assert not arbiter.agent_lost(1, state_of(arbiter)).changed  # once
    assert not arbiter.accept_command(command(1, 1), tick=1, now=0.1).changed  # a dead agent's command is no resume
    assert arbiter.slots[1].state is SlotState.HELD


def test_a_drone_without_a_body_is_held_at_its_start():
    arbiter = flown(2)
    arbiter.agent_lost(2, {}.get)
    assert arbiter.slots[2].hold_position_m.tolist() == start(2).tolist()


def test_a_silent_agent_that_answers_again_takes_its_drone_back():
    arbiter = flown(1, 2)
    arbiter.accept_command(command(1, 0), tick=0, now=0.0)
    arbiter.accept_command(command(2, 0), tick=0, now=0.0)
    arbiter.decide(0, *physics(arbiter))
    arbiter.accept_command(command(2, 1), tick=1, now=0.6)  # the other agent answers: drone 1's is behind
    arbiter.hold_silent(1, 1.0, 0.5, state_of(arbiter))
    assert arbiter.slots[1].state is SlotState.HELD
    outcome = arbiter.accept_command(command(1, 1), tick=1, now=1.1)
    assert [(r.kind, r.drone_id, r.fault, r.text) for r in outcome.reports] == [
        (EventKind.RESUME, 1, True, "agent of drone 1 answers again")]
    slot = arbiter.slots[1]
    assert slot.state is SlotState.FLOWN and slot.hold_reason is None and slot.flown_since_tick == 1
    assert isinstance(flight(arbiter, 1), FlyRow)


def test_a_stopped_agent_takes_its_drone_back_with_a_command_it_can_fly_not_with_its_answer_to_a_tick_long_gone():
    """SIGCONT: an agent stopped mid-solve first sends its answer to the tick it was solving then."""
    arbiter = flown(1, 2)
    arbiter.accept_command(command(1, 0), tick=0, now=0.0)
    for tick in range(5):
        arbiter.accept_command(command(2, tick), tick=tick, now=0.02 * tick)
        arbiter.decide(tick, *physics(arbiter))
    arbiter.accept_command(command(2, 5), tick=5, now=0.6)
    arbiter.hold_silent(5, 1.0, 0.5, state_of(arbiter))
    assert arbiter.slots[1].state is SlotState.HELD
    stale = arbiter.accept_command(command(1, 1), tick=5, now=1.1)
    assert arbiter.slots[1].command_lag_ticks > MAX_DELAY_TICKS  # too late to fly
    assert stale.reports == [] and arbiter.slots[1].state is SlotState.HELD
    fresh = arbiter.accept_command(command(1, 5), tick=5, now=1.12)
    assert [r.kind for r in fresh.reports] == [EventKind.RESUME] and arbiter.slots[1].state is SlotState.FLOWN


def test_nobody_else_takes_a_held_drone_while_its_agent_is_alive():
    arbiter = flown(1, 2)
    arbiter.slots[1].key = b"k1"
    arbiter.accept_command(command(1, 0), tick=0, now=0.0)
    arbiter.accept_command(command(2, 0), tick=0, now=0.0)
    arbiter.decide(0, *physics(arbiter))
    arbiter.accept_command(command(2, 1), tick=1, now=0.6)  # the other agent answers: drone 1's is behind
    arbiter.hold_silent(1, 1.0, 0.5, state_of(arbiter))
    assert arbiter.slots[1].state is SlotState.HELD and arbiter.slots[1].agent_alive
    refused = arbiter.join(1, start(1), GOAL, pid=666, host="elsewhere", now=1.1, key=b"stolen")
    assert refused.refusal == "drone id 1 is already flown by a live agent" and not refused.reports
    assert arbiter.key_of(1) == b"k1" and arbiter.slots[1].state is SlotState.HELD
    arbiter.agent_lost(1, state_of(arbiter))  # once its agent is gone, a new one may take it back
    assert arbiter.join(1, start(1), GOAL, pid=667, host="elsewhere", now=1.2, key=b"k2").changed
    assert arbiter.key_of(1) == b"k2"


def realtime(arbiter: Arbiter, ticks: range, answers) -> list[tuple[int, SlotState]]:
    """Run realtime ticks; the agent's command for tick t comes in time for it when answers(t).
    Times stay put, so nobody is ever silent: only the lateness judge decides."""
    history = []
    for tick in ticks:
        arbiter.admit(tick, 0.0)
        if answers(tick):
            arbiter.accept_command(command(1, tick), tick=tick, now=0.0)
        arbiter.judge_realtime(tick, 0.0, state_of(arbiter))
        history.append((tick, arbiter.slots[1].state))
        arbiter.decide(tick, *physics(arbiter))
    return history


def first_tick_in(history, state: SlotState) -> int | None:
    return next((tick for tick, s in history if s is state), None)


def test_realtime_an_agent_in_time_for_half_the_ticks_keeps_its_drone():
    arbiter = flown(1)
    history = realtime(arbiter, range(300), lambda t: t % LATE_WINDOW_TICKS < LATE_WINDOW_TICKS // 2)
    assert first_tick_in(history, SlotState.HELD) is None
    assert arbiter.counts.deadline_misses > 0  # the ticks it missed were counted (and bridged)


def test_realtime_an_agent_in_time_for_less_than_half_the_ticks_is_held_late_after_a_full_window():
    arbiter = flown(1)
    history = realtime(arbiter, range(300), lambda t: t % LATE_WINDOW_TICKS < LATE_WINDOW_TICKS // 2 - 1)
    assert first_tick_in(history, SlotState.HELD) == LATE_WINDOW_TICKS  # not judged before a window is flown
    assert arbiter.slots[1].hold_reason is HoldReason.AGENT_LATE
    assert first_tick_in(history[LATE_WINDOW_TICKS:], SlotState.FLOWN) is None  # an answer is no resume


def test_realtime_a_late_held_drone_is_given_back_once_its_agent_is_in_time_for_80_percent():
    arbiter = flown(1)
    realtime(arbiter, range(49), lambda t: t < 10)
    assert arbiter.slots[1].state is SlotState.HELD and arbiter.slots[1].hold_reason is HoldReason.AGENT_LATE
    # 38 of every 48 ticks (79 %): still held
    history = realtime(arbiter, range(49, 400), lambda t: t % LATE_WINDOW_TICKS < 38)
    assert first_tick_in(history, SlotState.FLOWN) is None
    # 39 of 48 (81 %): given back as soon as the window holds 39
    reports = []
    for tick in range(400, 600):
        arbiter.admit(tick, 0.0)
        if tick % LATE_WINDOW_TICKS < 39:
            arbiter.accept_command(command(1, tick), tick=tick, now=0.0)
        reports = arbiter.judge_realtime(tick, 0.0, state_of(arbiter))
        if arbiter.slots[1].state is SlotState.FLOWN:
            break
        arbiter.decide(tick, *physics(arbiter))
    else:
        pytest.fail("never given back")
    in_time = np.count_nonzero(arbiter.slots[1].in_time_ticks > tick - LATE_WINDOW_TICKS)
    assert in_time == 39
    assert [(r.kind, r.fault, r.text) for r in reports] == [(EventKind.RESUME, True, "drone 1's agent is in time again")]
    assert arbiter.slots[1].flown_since_tick == tick


def test_realtime_the_late_hold_is_reported_with_the_fraction():
    arbiter = flown(1)
    reports = []
    for tick in range(LATE_WINDOW_TICKS + 1):
        arbiter.admit(tick, 0.0)
        if tick < 12:
            arbiter.accept_command(command(1, tick), tick=tick, now=0.0)
        reports += arbiter.judge_realtime(tick, 0.0, state_of(arbiter))
        arbiter.decide(tick, *physics(arbiter))
    late = [r for r in reports if r.kind == EventKind.AGENT_LATE]
    assert [(r.drone_id, r.fault, r.text) for r in late] == [
        (1, True, "drone 1's agent answered only 23 % of the last 48 ticks in time: held")]


# ---- the ground guard -----------------------------------------------------------------------------


def test_a_drone_flown_into_the_ground_is_caught_and_given_back_once_it_hovers_again():
    """Late motor commands on a loaded machine flew a drone down at 2.5 m/s into the ground."""
    arbiter = flown(1, 2)
    ids, state12 = physics(arbiter)
    state12[:, 2] = [0.6, 0.6]
    state12[0, 5] = -1.7  # drone 1 would be at 0.09 m in 0.3 s; drone 2 hovers at 0.6 m
    reports = arbiter.guard_ground(5, ids, state12, floor_m=0.0, flight_floor_m=0.25, now=10.0)
    assert [(r.kind, r.drone_id, r.fault) for r in reports] == [(EventKind.GROUND_GUARD, 1, True)]
    slot = arbiter.slots[1]
    assert slot.state is SlotState.HELD and slot.hold_reason is HoldReason.GROUND_GUARD
    assert arbiter.slots[2].state is SlotState.FLOWN
    held = flight(arbiter, 5, 1)
    assert isinstance(held, HoverAt) and held.position_m[2] == pytest.approx(0.6)
    arbiter.accept_command(command(1, 5), tick=5, now=10.1)  # its agent answering does not take it back
    assert slot.state is SlotState.HELD
    state12[0, 5] = 0.0
    assert arbiter.guard_ground(6, ids, state12, 0.0, 0.25, now=10.1) == []  # settled, but not for long enough
    back = arbiter.guard_ground(7, ids, state12, 0.0, 0.25, now=10.0 + GUARD_HOLD_S)
    assert [(r.kind, r.drone_id) for r in back] == [(EventKind.RESUME, 1)] and slot.state is SlotState.FLOWN


def test_the_guard_holds_a_drone_that_could_not_stop_above_the_ground_and_lets_a_slow_descent_be():
    """At 2 m/s from 0.9 m it would reach the ground after 0.45 s, but it needs 0.6 m to level out
    and another 0.5 m to brake: held. At 1 m/s from 1 m it can stop 0.45 m up: flown on."""
    arbiter = flown(1, 2)
    ids, state12 = physics(arbiter)
    state12[:, 2] = [0.9, 1.0]
    state12[:, 5] = [-2.0, -1.0]
    reports = arbiter.guard_ground(5, ids, state12, floor_m=0.0, flight_floor_m=0.25, now=10.0)
    assert [(r.kind, r.drone_id) for r in reports] == [(EventKind.GROUND_GUARD, 1)]
    assert arbiter.slots[2].state is SlotState.FLOWN


def test_a_drone_below_the_guard_height_is_held_at_the_flight_floor():
    arbiter = flown(1)
    ids, state12 = physics(arbiter)
    state12[0, 2] = 0.05 + 1.0  # 5 cm above a floor at z = 1
    reports = arbiter.guard_ground(0, ids, state12, floor_m=1.0, flight_floor_m=1.25, now=0.0)
    assert [r.kind for r in reports] == [EventKind.GROUND_GUARD]
    assert arbiter.slots[1].hold_position_m[2] == pytest.approx(1.25)
    # held for another reason, or waiting to take off: not the guard's to hold or give back
    other = flown(2)
    other.slots[2].state, other.slots[2].hold_reason = SlotState.HELD, HoldReason.AGENT_SILENT
    ids2, s2 = physics(other)
    s2[0, 2] = 0.5
    assert other.guard_ground(0, ids2, s2, 0.0, 0.25, now=99.0) == [] and other.slots[2].state is SlotState.HELD


# ---- attitude commands ----------------------------------------------------------------------------


def test_an_attitude_command_is_flown_as_setpoints_and_its_planned_rows_after_it():
    arbiter = flown(1)
    ahead = np.vstack((SETPOINT + [0.0, 0.01, 0.0, 0.0], SETPOINT + [0.0, 0.02, 0.0, 0.0]))
    assert arbiter.accept_command(attitude_command(1, 0, setpoints_ahead=ahead), tick=0, now=0.1).changed
    for tick, expected in ((0, SETPOINT), (1, ahead[0]), (2, ahead[1])):
        fly = flight(arbiter, tick)
        assert isinstance(fly, FlyRow) and fly.interface is ControlInterface.ATTITUDE
        np.testing.assert_array_equal(fly.values, expected)


def test_the_watchdog_keeps_the_last_setpoint_for_a_while_then_levels_and_holds_and_counts_it():
    arbiter = flown(1)
    arbiter.accept_command(attitude_command(1, 0), tick=0, now=0.1)
    kept = round(WATCHDOG_S / DT_S)
    for tick in range(kept + 1):
        fly = flight(arbiter, tick)
        assert isinstance(fly, FlyRow), tick
        np.testing.assert_array_equal(fly.values, SETPOINT)
    assert arbiter.counts.watchdog == 0
    held = flight(arbiter, kept + 1)
    assert isinstance(held, HoverAt)
    assert arbiter.counts.watchdog == 1
    (report,) = arbiter.watchdog_reports
    assert report.kind == EventKind.WATCHDOG and report.fault and report.drone_id == 1
    assert isinstance(flight(arbiter, kept + 2), HoverAt) and arbiter.counts.watchdog == 1  # once per gap
    assert arbiter.watchdog_reports == []


def test_a_drone_no_command_has_reached_yet_hovers_where_it_is_without_a_watchdog_fault():
    """Pipelined clock: a drone flown from tick 5 is first answered from tick 5's states, for tick 6;
    at tick 5 it hovers at its start, and that is no gap in its commands."""
    arbiter = Arbiter(inside, DT_S, warm_up_answers=0, interface=ControlInterface.ATTITUDE)
    assert arbiter.join(1, start(1), GOAL, pid=101, host="h", now=0.0).changed and arbiter.ready(1).changed
    arbiter.admit(5, 0.0)
    # its answer to tick 5, for tick 6, may come in before the world flies tick 5
    assert arbiter.accept_command(attitude_command(1, 5, aim_tick=6), tick=5, now=0.1).changed
    first = flight(arbiter, 5)
    assert isinstance(first, HoverAt) and first.interface is ControlInterface.ATTITUDE
    np.testing.assert_array_equal(first.position_m, start(1))
    assert arbiter.counts.watchdog == 0 and arbiter.watchdog_reports == []
    fly = flight(arbiter, 6)
    assert isinstance(fly, FlyRow)
    np.testing.assert_array_equal(fly.values, SETPOINT)


def test_motor_commands_keep_their_one_tick_rule_after_an_agent_switched_from_setpoints():
    arbiter = flown(1)
    arbiter.accept_command(attitude_command(1, 0), tick=0, now=0.1)
    arbiter.accept_command(command(1, 1, rpm=RPM), tick=1, now=0.2)
    assert flight(arbiter, 1).interface is ControlInterface.MOTORS
    assert isinstance(flight(arbiter, 2), FlyRow)
    assert isinstance(flight(arbiter, 3), HoverAt)


@pytest.mark.parametrize(("column", "value", "name"), [(1, MAX_TILT_SETPOINT_RAD + 0.1, "roll_rad"),
                                                       (3, -10.0, "yaw_rate_radps"),
                                                       (0, 5 * CF2X.max_motor_thrust_n, "thrust_n")])
def test_setpoints_beyond_the_attitude_loop_limits_are_refused_and_not_flown(column, value, name):
    arbiter = flown(1)
    bad = SETPOINT.copy()
    bad[column] = value
    outcome = arbiter.accept_command(attitude_command(1, 0, setpoints_ahead=bad[None, :]), tick=0, now=0.1)
    assert not outcome.changed and name in outcome.refusal and "outside the attitude loop" in outcome.refusal
    assert isinstance(flight(arbiter, 0), HoverAt)


# ---- what a drone owns is released -----------------------------------------------------------------


def test_a_left_or_replaced_drone_leaves_nothing_behind_in_the_arbiter_over_many_cycles():
    import gc
    import weakref

    arbiter = flown(1)
    released = []
    for cycle in range(50):
        drone_id = 2 + cycle % 3  # ids reused
        now = float(cycle)
        assert arbiter.join(drone_id, start(drone_id), GOAL, pid=1000 + cycle, host="h", now=now).changed
        arbiter.ready(drone_id)
        arbiter.admit(2 * cycle, now)
        slot = arbiter.slots[drone_id]
        arbiter.accept_command(command(drone_id, 2 * cycle, trajectory_m=np.zeros((21, 3)),
                                       rpm_ahead=np.tile(RPM, (5, 1))), tick=2 * cycle, now=now)
        released.append(weakref.ref(slot))
        if cycle % 2:  # a graceful leave: the body goes at the next tick
            arbiter.leave(drone_id)
            arbiter.admit(2 * cycle + 1, now)
            assert drone_id not in arbiter.slots
        else:  # a crash: held, then its id taken by the next agent to join it
            arbiter.agent_lost(drone_id, state_of(arbiter))
        del slot
    gc.collect()
    alive = [ref for ref in released[:-3] if ref() is not None]
    assert not alive, f"{len(alive)} slots of gone agents are still referenced"
    assert set(arbiter.slots) <= {1, 2, 3, 4} and not arbiter.pending
    assert arbiter.counts.leaves == 25  # (a rejoin of a held body is no new spawn: joins count bodies)


def test_each_join_gets_its_key_a_retry_keeps_it_and_a_rejoin_replaces_it():
    arbiter = Arbiter(inside, DT_S)
    assert arbiter.key_of(2) == b""  # nobody's drone: no key
    arbiter.join(2, start(2), GOAL, pid=8, host="a", now=0.0, key=b"k1")
    assert arbiter.key_of(2) == b"k1"  # queued
    arbiter.join(2, start(2), GOAL, pid=8, host="a", now=0.5, key=b"k2")  # its first reply was lost
    assert arbiter.key_of(2) == b"k1"
    arbiter.join(2, start(2), GOAL, pid=9, host="a", now=0.5, key=b"k3")  # refused: another agent
    assert arbiter.key_of(2) == b"k1"
    arbiter.admit(1, 1.0)
    arbiter.ready(2)
    arbiter.admit(2, 2.0)
    arbiter.agent_lost(2, state_of(arbiter))
    assert arbiter.join(2, start(2), GOAL, pid=9, host="a", now=3.0, key=b"k4").changed  # taken back
    assert arbiter.key_of(2) == b"k4"


def test_a_new_drone_keeps_the_safety_radius_from_every_other_unless_the_scenario_puts_it_there():
    arbiter = Arbiter(inside, DT_S, join_clearance_m=0.2, scenario_starts={1: start(1), 2: np.array([1.1, 0.0, 1.0])})
    flying = np.array([[0.0, 0.0, 1.0]])  # drone 0's body, where the last states had it
    near = np.array([0.03, 0.0, 1.0])
    refused = arbiter.join(7, near, GOAL, pid=1, host="h", now=0.0, others_m=flying)
    assert "0.030 m from another drone" in refused.refusal and not arbiter.pending
    assert arbiter.join(7, np.array([0.25, 0.0, 1.0]), GOAL, pid=1, host="h", now=0.0, others_m=flying).changed
    # a queued drone counts at its start
    assert "from another drone" in arbiter.join(8, np.array([0.3, 0.0, 1.0]), GOAL, pid=2, host="h", now=0.0,
                                                others_m=flying).refusal
    # the scenario's own placements are the scenario's business (validated when it was loaded)
    assert arbiter.join(1, start(1), GOAL, pid=3, host="h", now=0.0, others_m=flying).changed
    assert arbiter.join(2, np.array([1.1, 0.0, 1.0]), GOAL, pid=4, host="h", now=0.0, others_m=flying).changed
    # ... but not a scenario id asking for somewhere else
    assert arbiter.join(3, np.array([1.05, 0.0, 1.0]), GOAL, pid=5, host="h", now=0.0, others_m=flying).refusal


def test_a_rejoin_takes_the_body_where_it_is_whatever_start_it_names():
    arbiter = Arbiter(inside, DT_S, join_clearance_m=0.2)
    arbiter.join(1, start(1), GOAL, pid=1, host="h", now=0.0)
    arbiter.ready(1)
    arbiter.admit(0, 0.0)
    arbiter.agent_lost(1, state_of(arbiter))
    others = np.array([[1.01, 0.0, 1.0]])
    assert arbiter.join(1, start(1), GOAL, pid=2, host="h", now=1.0, others_m=others).changed


def test_the_roster_lists_every_slot_and_queued_drone_with_its_join():
    arbiter = flown(1)
    arbiter.join(7, np.array([1.5, 1.5, 1.5]), np.array([0.5, 0.25, 1.0]), pid=42, host="elsewhere", now=0.0)
    roster = {d["id"]: d for d in arbiter.roster()}
    assert set(roster) == {1, 7}
    assert roster[1]["state"] == "flown" and roster[1]["agent_alive"]
    assert roster[7] == {"id": 7, "state": "queued", "agent_alive": True, "pid": 42, "host": "elsewhere",
                         "joined_tick": 0, "start_m": [1.5, 1.5, 1.5], "goal_m": [0.5, 0.25, 1.0]}
    arbiter.agent_lost(1, state_of(arbiter))
    assert {d["id"]: (d["state"], d["agent_alive"]) for d in arbiter.roster()}[1] == ("held", False)
