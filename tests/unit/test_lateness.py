"""A late agent is a careful one (agents.control.pilot, planes, reference): the planes grow by what a
neighbour covers in the lateness, the reference slows down, and nothing changes when nothing is late."""

import numpy as np
import pytest

from agents.control.pilot import Pilot, PilotConfig
from agents.control.planes import LATE_ACCEL_MPS2, NeighbourTrack
from agents.planning.reference import ReferenceTracker, polyline_reference
from swarm.core.vehicle import POS

DT = 1.0 / 24.0


def hover_state(position):
    x = np.zeros(12)
    x[POS] = position
    return x


def crossing(tick: int) -> list[NeighbourTrack]:
    """A neighbour 0.6 m ahead flying across at 1 m/s, without a plan (an uncooperative one)."""
    return [NeighbourTrack(1, np.array([0.6, -0.2, 1.0]), np.array([0.0, 1.0, 0.0]), tick)]


def test_the_planes_grow_by_what_the_neighbour_covers_in_the_lateness():
    config = PilotConfig()
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([2.0, 0.0, 1.0])
    on_time = Pilot(0, start, goal, config).step(0, hover_state(start), crossing(0))
    late = Pilot(0, start, goal, config).step(0, hover_state(start), crossing(0), late_ticks=2)
    t = 2 * DT
    grown = 1.0 * t + 0.5 * LATE_ACCEL_MPS2 * t * t
    active = on_time.planes.active
    assert active.any() and np.array_equal(active, late.planes.active)
    assert late.planes.margins_m[active] == pytest.approx(on_time.planes.margins_m[active] + grown)
    assert late.lateness_s == pytest.approx(t) and on_time.lateness_s == 0.0


def test_lateness_beyond_the_cap_is_taken_as_the_cap():
    config = PilotConfig(max_late_ticks=3)
    start = np.array([0.0, 0.0, 1.0])
    step = Pilot(0, start, start + [2.0, 0, 0], config).step(0, hover_state(start), crossing(0), late_ticks=50)
    assert step.lateness_s == pytest.approx(3 * DT)


def test_a_late_agent_slows_its_reference():
    config = PilotConfig()
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([3.0, 0.0, 1.0])
    pilots = {late: Pilot(0, start, goal, config) for late in (0, 2)}
    for late, pilot in pilots.items():
        x = hover_state(start)
        for tick in range(48):  # the drone kept on its reference: only the pace differs
            x = hover_state(pilot.step(tick, x, [], late_ticks=late).reference_m[0])
    on_time, slowed = (pilots[k].tracker for k in (0, 2))
    pace = 1.0 / (1.0 + config.late_pace_per_tick * 2)
    assert slowed.index + slowed._fraction == pytest.approx(pace * (on_time.index + on_time._fraction), abs=1.0)
    assert on_time.index == 48
    # its window spans `pace` samples a stage, at `pace` of the reference's speed
    positions, velocities = slowed.window(start, 20, pace)
    reference = slowed.reference
    full = np.linalg.norm(reference.velocities_mps[min(slowed.index, len(reference.velocities_mps) - 1)])
    assert np.linalg.norm(velocities[0]) == pytest.approx(pace * full, rel=0.05)
    span = np.linalg.norm(positions[-1] - positions[0])
    assert span < 0.7 * np.linalg.norm(reference.positions_m[slowed.index + 20] - reference.positions_m[slowed.index])


def test_at_full_pace_the_window_is_the_reference_itself():
    reference = polyline_reference(np.array([[0.0, 0, 1], [2.0, 0, 1]]), 0.8, 1.0, DT)
    a, b = ReferenceTracker(reference), ReferenceTracker(reference)
    here = reference.positions_m[0]
    for _ in range(30):
        pa, va = a.window(here, 20)
        pb, vb = b.window(here, 20, 1.0)
        assert np.array_equal(pa, pb) and np.array_equal(va, vb)
        here = pa[1]
    assert np.array_equal(pa, reference.positions_m[a.index:a.index + 21])


def test_an_agent_in_time_flies_exactly_as_before():
    start, goal = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.5, 1.2])
    a, b = Pilot(0, start, goal), Pilot(0, start, goal)
    x = hover_state(start)
    for tick in range(20):
        sa, sb = a.step(tick, x, crossing(tick)), b.step(tick, x, crossing(tick), late_ticks=0)
        assert np.array_equal(sa.command, sb.command) and np.array_equal(sa.planes.margins_m, sb.planes.margins_m)
        x = x.copy()
        x[POS] = sa.trajectory_m[1]
