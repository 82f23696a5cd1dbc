"""The world tick's order per clock, the duration stop and contact edges (world.ticks)."""

import pytest

from swarm.core.choices import Clock, ContactKind
from world.ticks import ContactEdges, Phase, describe_contact, duration_reached, tick_phases

P = Phase


def test_lockstep_asks_then_waits_for_every_answer_to_this_tick_before_anything_flies():
    assert tick_phases(Clock.LOCKSTEP, 0) == tick_phases(Clock.LOCKSTEP, 7) == (
        P.ADMIT, P.MARK_ASKED, P.PUBLISH_STATES, P.COLLECT, P.APPLY, P.STEP_PHYSICS, P.CHECK_CONTACTS)


def test_pipelined_flies_the_previous_ticks_answers_and_its_first_tick_has_none():
    assert tick_phases(Clock.PIPELINED, 3) == (
        P.ADMIT, P.COLLECT_PREVIOUS, P.MARK_ASKED, P.PUBLISH_STATES, P.APPLY, P.STEP_PHYSICS, P.CHECK_CONTACTS)
    assert P.COLLECT_PREVIOUS not in tick_phases(Clock.PIPELINED, 0)
    # the answers collected before the states go out: their trajectories are relayed with this tick's states
    phases = tick_phases(Clock.PIPELINED, 1)
    assert phases.index(P.COLLECT_PREVIOUS) < phases.index(P.PUBLISH_STATES)


def test_realtime_never_marks_a_question_and_waits_for_the_wall_clock_not_for_answers():
    phases = tick_phases(Clock.REALTIME, 5)
    assert phases == (P.ADMIT, P.PUBLISH_STATES, P.WAIT_DUE, P.APPLY, P.STEP_PHYSICS, P.CHECK_CONTACTS)
    assert P.COLLECT not in phases and P.MARK_ASKED not in phases


@pytest.mark.parametrize("clock", list(Clock))
def test_every_clock_flies_after_its_answers_and_checks_contacts_after_the_step(clock):
    phases = tick_phases(clock, 2)
    waits = [i for i, p in enumerate(phases) if p.waits]
    assert len(waits) == 1 and waits[0] < phases.index(P.APPLY)
    assert phases[-3:] == (P.APPLY, P.STEP_PHYSICS, P.CHECK_CONTACTS)
    assert phases[0] is P.ADMIT and len(set(phases)) == len(phases)


def test_a_timed_run_stops_at_the_first_tick_at_its_duration_despite_rounding():
    dt = 1 / 24
    duration_s = 5 / 24
    assert 5 * dt < duration_s  # 0.20833333333333331 < 0.20833333333333334
    assert next(t for t in range(1, 10) if duration_reached(t, dt, duration_s)) == 5
    assert not duration_reached(4, dt, duration_s)
    assert not duration_reached(10**9, dt, None)


def test_a_contact_is_reported_when_it_begins_and_again_only_after_it_let_go():
    edges = ContactEdges()
    pair = (ContactKind.DRONE_DRONE, 1, 3)
    ground = (ContactKind.DRONE_GROUND, 0, -1)
    assert edges.update([pair]) == [pair]
    assert edges.update([pair, ground]) == [ground]
    assert edges.update([pair, ground]) == []
    assert edges.update([ground]) == []
    assert edges.update([pair, ground]) == [pair]


def test_contact_events_name_what_was_touched():
    assert describe_contact(ContactKind.DRONE_DRONE, 1, 3) == "drone-drone: drone 1 touches drone 3"
    assert describe_contact(ContactKind.DRONE_GROUND, 0, -1) == "drone-ground: drone 0 touches the ground"
    assert describe_contact(ContactKind.DRONE_OBSTACLE, 2, 9) == "drone-obstacle: drone 2 touches obstacle 9"
