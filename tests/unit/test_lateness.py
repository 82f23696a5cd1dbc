"""A late agent is a careful one (agents.control.pilot, planes, reference): the planes grow by what a
neighbour covers in the lateness, the reference slows down, and nothing changes when nothing is late."""

import numpy as np
import pytest

from agents.control.pilot import Pilot, PilotConfig
from agents.control.planes import LATE_ACCEL_MPS2, NeighbourTrack, PlaneBuilder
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


def _diving_past_a_hoverer(lead_ticks: int, lateness_s: float = 0.0):
    """Planes of a drone 0.3 m above a hovering neighbour whose predicted path (its last plan, from a state
    it has not reached) dives through that neighbour's height."""
    builder = PlaneBuilder(20, 4, DT)
    ego = np.c_[np.zeros(21), np.zeros(21), np.linspace(1.3, 0.5, 21)]
    hoverer = NeighbourTrack(1, np.array([0.05, 0.0, 1.0]), np.zeros(3), 0)
    return builder, builder.build(0, ego, 0, [hoverer], lead_ticks=lead_ticks, lateness_s=lateness_s)


def test_a_drone_planning_ahead_or_late_keeps_its_side_where_its_predicted_pair_has_swapped():
    on_time_builder, on_time = _diving_past_a_hoverer(0)
    below = np.linspace(1.3, 0.5, 21)[1:] < 1.0  # stages the prediction puts under the hoverer
    assert on_time.normals_scaled[below, 0, 2].max() < 0.0  # on time: pushed on down, through it
    assert on_time_builder.sides_kept == 0
    for lead_ticks, lateness_s in ((1, 0.0), (0, 2 * DT)):
        builder, planes = _diving_past_a_hoverer(lead_ticks, lateness_s)
        assert builder.sides_kept == int(below.sum())
        assert planes.normals_scaled[below, 0, 2].min() > 0.98  # up: it stays above the hoverer
        a, b = planes.world_coefficients(planes.normals_scaled)[below, 0], planes.offsets(planes.normals_scaled)[below, 0]
        hovering_under = np.array([0.05, 0.0, 1.0])  # every kept stage asks for at least a margin above it
        assert np.all(a @ hovering_under < b)
        # the stages still above it are as on time
        assert np.allclose(planes.normals_scaled[~below, 0], on_time.normals_scaled[~below, 0])


def test_a_far_neighbour_is_not_a_reason_to_keep_sides():
    builder = PlaneBuilder(20, 4, DT)
    ego = np.c_[np.linspace(0.0, 3.0, 21), np.zeros(21), np.ones(21)]
    far = NeighbourTrack(1, np.array([1.5, 0.0, 1.0]), np.zeros(3), 0)  # passed through, 1.5 m off now
    builder.build(0, ego, 0, [far], lead_ticks=2)
    assert builder.sides_kept == 0
