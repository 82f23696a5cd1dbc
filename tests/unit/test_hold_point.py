"""Where the world holds a drone it takes over, clear of the others (world.hold_point, world.arbiter)."""

import numpy as np
import pytest

from swarm.core.choices import HoldReason
from swarm.core.hold import BRAKE_MPS2, brake_path, brake_point
from world.arbiter import Arbiter, HoverAt, SlotState
from world.hold_point import HOLD_STEP_M, hold_point, predicted_positions

LOWER, UPPER = np.array([-2.0, -2.0, 0.35]), np.array([2.0, 2.0, 2.4])
KEEP = 0.4


def test_a_moving_drone_holds_where_braking_brings_it_to_rest():
    point = brake_point(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]))
    assert point == pytest.approx([1.0 / (2 * BRAKE_MPS2), 0.0, 1.0])
    path = brake_path(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.linspace(0.0, 2.0, 41))
    assert path[-1] == pytest.approx(point) and np.all(np.diff(path[:, 0]) >= 0.0)  # slows down, never back
    point, choice = hold_point(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.zeros((1, 0, 3)), KEEP,
                               LOWER, UPPER)
    assert choice == "brake" and point[0] > 0.0


def test_a_drone_braking_into_a_neighbour_holds_where_it_is_or_climbs_away():
    here = np.array([0.0, 0.0, 1.0])
    velocity = np.array([1.0, 0.0, 0.0])  # brakes to x = 0.25 m
    ahead = predicted_positions(np.array([[0.45, 0.0, 1.0]]), np.zeros((1, 3)), 24, 1 / 24)  # hovering there
    point, choice = hold_point(here, velocity, ahead, KEEP, LOWER, UPPER)
    assert choice == "here" and np.linalg.norm(point - ahead[0, 0]) >= KEEP
    both_sides = np.concatenate([ahead, predicted_positions(np.array([[-0.2, 0.0, 1.0]]), np.zeros((1, 3)), 24, 1 / 24)],
                                axis=1)
    point, choice = hold_point(here, velocity, both_sides, KEEP, LOWER, UPPER)
    assert choice == "climb" and point[2] == pytest.approx(1.0 + HOLD_STEP_M)


def test_with_no_room_anywhere_the_hold_takes_the_candidate_with_the_most():
    here = np.array([0.0, 0.0, 2.3])  # no room to climb: the volume caps it
    crowd = np.array([[[0.1, 0.0, 2.3], [-0.1, 0.0, 2.3], [0.0, 0.1, 2.2]]])
    point, choice = hold_point(here, np.zeros(3), crowd, KEEP, LOWER, UPPER)
    room = np.min(np.linalg.norm(crowd[0] - point, axis=1))
    assert choice == "descend" and room == pytest.approx(np.max([np.min(np.linalg.norm(crowd[0] - c, axis=1)) for c in (
        here, here, np.minimum(here + [0, 0, HOLD_STEP_M], UPPER), here - [0, 0, HOLD_STEP_M])]))
    assert np.all(point >= LOWER) and np.all(point <= UPPER)


def _arbiter(keep_m: float) -> Arbiter:
    arbiter = Arbiter(lambda p: True, 1 / 24, hold_volume_m=(LOWER, UPPER), hold_keep_m=keep_m)
    for drone_id, x in ((1, 0.0), (2, 0.55)):
        arbiter.join(drone_id, np.array([x, 0.0, 1.0]), np.array([x, 1.0, 1.0]), pid=drone_id, host="h", now=0.0)
        arbiter.ready(drone_id)
    arbiter.admit(0, 0.0)
    return arbiter


def test_two_drones_held_at_once_closing_on_each_other_keep_apart():
    """Head-on at 1 m/s each, 0.55 m apart: braking both to rest would leave them 0.05 m apart."""
    states = np.zeros((2, 12))
    states[0, :3], states[0, 3] = [0.0, 0.0, 1.0], 1.0
    states[1, :3], states[1, 3] = [0.55, 0.0, 1.0], -1.0
    ids = np.array([1, 2])
    braked = [brake_point(states[row, :3], states[row, 3:6]) for row in (0, 1)]
    assert np.linalg.norm(braked[0] - braked[1]) < 0.1  # where each would stop on its own
    arbiter = _arbiter(KEEP)
    for drone_id in (1, 2):
        arbiter._hold(arbiter.slots[drone_id], HoldReason.AGENT_LATE, lambda i: states[i - 1])
    flights = arbiter.decide(1, ids, states)
    assert all(isinstance(f, HoverAt) for f in flights)
    assert np.linalg.norm(flights[0].position_m - flights[1].position_m) >= KEEP
    assert all(arbiter.slots[i].state is SlotState.HELD for i in (1, 2))
    assert {arbiter.slots[1].hold_choice, arbiter.slots[2].hold_choice} != {"brake"}
    # held where they are, as the world did before (no keep distance): each at the point it was held
    arbiter = _arbiter(0.0)
    for drone_id in (1, 2):
        arbiter._hold(arbiter.slots[drone_id], HoldReason.AGENT_LATE, lambda i: states[i - 1])
    flights = arbiter.decide(1, ids, states)
    assert [list(f.position_m) for f in flights] == [list(states[0, :3]), list(states[1, :3])]


def test_a_gap_bridged_along_a_plan_that_closes_on_another_drone_stops_clear_of_it_instead():
    """Drone 1's agent falls silent while its last plan flies it at 1 m/s into drone 2, hovering 0.55 m
    ahead (held there): the world does not fly that plan on."""
    from swarm.protocol import wire

    def run(keep_m: float):
        arbiter = _arbiter(keep_m)
        arbiter._hold(arbiter.slots[2], HoldReason.AGENT_SILENT, lambda i: states[i - 1])
        arbiter.slots[2].place_hold = False  # held where it is (a held drone would move out of the way itself)
        trajectory = np.array([0.0, 0.0, 1.0]) + np.outer(np.arange(21), [1.0 / 24, 0.0, 0.0])
        cmd = wire.MotorCommand(drone_id=1, tick=0, rpm=np.full(4, 15000.0), seq=0, trajectory_m=trajectory)
        arbiter.accept_command(cmd, tick=0, now=0.0)
        return [arbiter.decide(tick, ids, states)[0] for tick in range(0, 6)], arbiter

    states = np.zeros((2, 12))
    states[0, :3], states[0, 3] = [0.0, 0.0, 1.0], 1.0
    states[1, :3] = [0.55, 0.0, 1.0]
    ids = np.array([1, 2])
    flights, arbiter = run(KEEP)
    bridged = [f for f in flights if isinstance(f, HoverAt)]
    assert bridged and all(f.velocity_mps is None for f in bridged) and arbiter.slots[1].gap_braked
    assert all(np.linalg.norm(f.position_m - states[1, :3]) >= 0.5 * KEEP for f in bridged)
    flights, arbiter = run(0.0)  # as the world did before: the plan is bridged whatever is ahead
    assert any(isinstance(f, HoverAt) and f.velocity_mps is not None for f in flights)
