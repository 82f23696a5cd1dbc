import numpy as np
import pytest

from agents.control.mpc import OutputMpc
from agents.control.planes import Neighbours, NeighbourTrack, PlaneBuilder, PlaneSettings
from agents.control.qp import MpcSettings
from agents.planning.reference import ReferenceTracker, polyline_reference
from swarm.core.vehicle import POS, LinearModel

DT = 1 / 48


@pytest.fixture(scope="module")
def output_mpc():
    settings = MpcSettings(max_neighbours=0, position_lower_m=(-2, -2, 0.1), position_upper_m=(2, 2, 2.5))
    return OutputMpc(LinearModel.hover(DT), settings)


def test_ots_gives_the_steady_hover_for_a_reachable_reference(output_mpc):
    ots = output_mpc.ots
    x_s, du_s = ots.select(np.array([[0.3, -0.4, 1.2]]))
    model = output_mpc.mpc.model
    np.testing.assert_allclose(x_s[0, POS], [0.3, -0.4, 1.2], atol=1e-9)
    np.testing.assert_allclose(x_s[0, 3:], 0.0, atol=1e-9)
    np.testing.assert_allclose(model.a @ x_s[0] + model.b @ du_s[0], x_s[0], atol=1e-9)  # a true steady state
    assert ots.qp_solves == 0  # no bound was active: the affine map answered


def test_ots_solves_the_qp_for_an_unreachable_reference(output_mpc):
    ots = output_mpc.ots
    x_s, _ = ots.select(np.array([[3.0, 0.0, -1.0]]))
    assert ots.qp_solves >= 1
    np.testing.assert_allclose(x_s[0, POS], [2.0, 0.0, 0.1], atol=1e-4)  # the nearest admissible output


def test_ots_compensates_a_constant_disturbance(output_mpc):
    model = output_mpc.mpc.model
    d = np.zeros(12)
    d[5] = -0.02 * DT  # a downward push on vz each step
    x_s, du_s = output_mpc.ots.select(np.array([[0.0, 0.0, 1.0]]), d)
    np.testing.assert_allclose(model.a @ x_s[0] + model.b @ du_s[0] + d, x_s[0], atol=1e-9)
    assert du_s[0, 0] > 0  # more thrust
    np.testing.assert_allclose(x_s[0, POS], [0, 0, 1.0], atol=1e-6)


def test_neighbour_plan_is_shifted_to_the_current_tick_and_extended_at_its_final_velocity():
    plan = np.c_[np.arange(6) * 0.1, np.zeros(6), np.ones(6)]
    nb = Neighbours.from_tracks([NeighbourTrack(1, plan[0], np.zeros(3), state_tick=10, plan_positions_m=plan,
                                                plan_tick=10)])
    rows = np.array([0])
    paths, from_plan, _ = nb.predicted_paths(rows, 12, 5, DT)
    assert from_plan[0]
    np.testing.assert_allclose(paths[:, 0, 0], [0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    paths, from_plan, _ = nb.predicted_paths(rows, 20, 5, DT)
    assert not from_plan[0]  # too old: constant velocity from the state instead
    nb.velocities_mps[:] = [0.0, 1.0, 0.0]
    paths, _, _ = nb.predicted_paths(rows, 20, 5, DT)
    np.testing.assert_allclose(paths[0, 0], plan[0] + [0, 10 * DT, 0])


def test_cooperative_planes_split_the_margin_and_keep_the_pair_apart():
    st = PlaneSettings(safety_radius_m=0.2, traffic_angle_rad=0.0)
    builder = PlaneBuilder(5, 2, DT, st)
    ego = np.tile([0.0, 0.0, 1.0], (6, 1))
    other = np.tile([1.0, 0.0, 1.0], (6, 1))
    nb = NeighbourTrack(1, other[0], np.zeros(3), 0, plan_positions_m=other, plan_tick=0)
    planes = builder.build(0, ego, 0, [nb])
    assert planes.active[:, 0].all() and not planes.active[:, 1].any()
    a = planes.world_coefficients(planes.normals_scaled)[:, 0]
    b = planes.offsets(planes.normals_scaled)[:, 0]
    np.testing.assert_allclose(a, np.tile([-1.0, 0, 0], (5, 1)), atol=1e-12)
    np.testing.assert_allclose(b, -0.4)  # x <= 0.5 - 0.1: half the margin from the midpoint
    # the neighbour's own plane is the mirror image: together they keep 0.2 m
    mirror = builder.build(1, other, 0, [NeighbourTrack(0, ego[0], np.zeros(3), 0, ego, 0)])
    b_other = mirror.offsets(mirror.normals_scaled)[0, 0]
    assert (-b[0]) + 0.2 <= b_other + 1e-12


def test_uncooperative_neighbour_gets_the_whole_margin_grown_with_the_age_of_its_data():
    st = PlaneSettings(safety_radius_m=0.2, traffic_angle_rad=0.0, max_speed_mps=2.0, expected_lag_ticks=1)
    builder = PlaneBuilder(3, 1, DT, st)
    ego = np.tile([0.0, 0.0, 1.0], (4, 1))
    fresh = builder.build(0, ego, 5, [NeighbourTrack(1, np.array([1.0, 0, 1]), np.zeros(3), state_tick=5)])
    np.testing.assert_allclose(fresh.margins_m, 0.2)
    stale = builder.build(0, ego, 17, [NeighbourTrack(1, np.array([1.0, 0, 1]), np.zeros(3), state_tick=5)])
    np.testing.assert_allclose(stale.margins_m, 0.2 + 2.0 * 11 * DT)


def test_traffic_rule_turns_both_drones_of_a_head_on_pair_to_their_right():
    builder = PlaneBuilder(3, 1, DT, PlaneSettings(traffic_angle_rad=0.2))
    a = np.tile([-1.0, 0.0, 1.0], (4, 1))  # flying +x
    b = np.tile([1.0, 0.0, 1.0], (4, 1))  # flying -x
    na = builder.build(0, a, 0, [NeighbourTrack(1, b[0], np.zeros(3), 0)]).normals_scaled[0, 0]
    nb = builder.build(1, b, 0, [NeighbourTrack(0, a[0], np.zeros(3), 0)]).normals_scaled[0, 0]
    assert na[1] < 0 and nb[1] > 0  # right of +x is -y, right of -x is +y
    np.testing.assert_allclose(na, -nb, atol=1e-12)  # parallel planes: consistent separation


def test_vertical_scale_stretches_the_safety_region_along_z():
    builder = PlaneBuilder(1, 1, DT, PlaneSettings(vertical_scale=2.0, traffic_angle_rad=0.0))
    ego = np.tile([0.0, 0.0, 1.0], (2, 1))
    nb = NeighbourTrack(1, np.array([0.0, 0.0, 1.2]), np.zeros(3), 0)
    planes = builder.build(0, ego, 0, [nb])
    a = planes.world_coefficients(planes.normals_scaled)[0, 0]
    b = planes.offsets(planes.normals_scaled)[0, 0]
    # directly below: the ego drone must stay 0.2 * 2 = 0.4 m under the neighbour
    assert a @ [0, 0, 0.8] >= b - 1e-12 and a @ [0, 0, 0.81] < b


def test_far_neighbours_are_ignored_and_the_nearest_fill_the_slots():
    builder = PlaneBuilder(2, 2, DT, PlaneSettings(interaction_range_m=2.0))
    ego = np.tile([0.0, 0.0, 1.0], (3, 1))
    nbs = [NeighbourTrack(i, np.array([d, 0, 1.0]), np.zeros(3), 0) for i, d in [(1, 1.5), (2, 0.5), (3, 5.0), (4, 1.0)]]
    planes = builder.build(0, ego, 0, nbs)
    assert list(planes.neighbour_ids) == [2, 4]


def test_a_neighbour_keeps_its_slot_while_it_stays_among_the_nearest():
    """Slots in distance order changed hands whenever two neighbours swapped ranks, and a slot that
    changes hands turns its normals: a new factorisation of the QP."""
    builder = PlaneBuilder(2, 2, DT, PlaneSettings(interaction_range_m=2.0))
    ego = np.tile([0.0, 0.0, 1.0], (3, 1))

    def at(*placed):
        return [NeighbourTrack(i, np.array([d, 0, 1.0]), np.zeros(3), 0) for i, d in placed]

    assert list(builder.build(0, ego, 0, at((1, 0.5), (2, 1.0))).neighbour_ids) == [1, 2]
    assert list(builder.build(0, ego, 0, at((1, 1.0), (2, 0.5))).neighbour_ids) == [1, 2]  # swapped ranks
    # a third comes nearer than 1: it takes the slot 1 leaves, 2 stays where it was
    assert list(builder.build(0, ego, 0, at((1, 1.5), (2, 0.5), (3, 0.4))).neighbour_ids) == [3, 2]
    assert list(builder.build(0, ego, 0, []).neighbour_ids) == [-1, -1]
    assert list(builder.build(0, ego, 0, at((2, 0.5), (1, 0.4))).neighbour_ids) == [1, 2]  # afresh: distance order


def test_ranked_by_approach_the_slots_go_to_the_neighbours_whose_paths_come_nearest():
    builder = PlaneBuilder(4, 2, DT)  # (ranked by approach is the default)
    ego = np.tile([0.0, 0.0, 1.0], (5, 1))
    away = NeighbourTrack(1, np.array([0.5, 0, 1.0]), np.array([10.0, 0, 0]), 0)  # near now, leaving fast
    coming = NeighbourTrack(2, np.array([0, 0.8, 1.0]), np.array([0, -9.0, 0]), 0)  # further, straight at us
    still = NeighbourTrack(3, np.array([0, -0.7, 1.0]), np.zeros(3), 0)
    assert sorted(builder.build(0, ego, 0, [away, coming, still]).neighbour_ids) == [1, 2]
    by_distance = PlaneBuilder(4, 2, DT, PlaneSettings(slot_rank="distance"))
    assert sorted(by_distance.build(0, ego, 0, [away, coming, still]).neighbour_ids) == [1, 3]


@pytest.mark.parametrize("seed", range(3))
def test_ranked_by_approach_a_neighbour_is_cooperative_exactly_when_it_ranks_us_too(seed):
    """Both sides of a pair decide from the same shared plans, so they agree on who keeps half the margin."""
    horizon, m, slots = 6, 10, 3
    rng = np.random.default_rng(seed)
    start = rng.uniform([-1, -1, 0.5], [1, 1, 1.5], (m, 3))
    plans = start[:, None, :] + np.arange(horizon + 1)[None, :, None] * DT * rng.uniform(-2, 2, (m, 1, 3)) * 10
    builders = [PlaneBuilder(horizon, slots, DT) for _ in range(m)]
    chosen, cooperative = {}, {}
    for i in range(m):
        rows = np.arange(m) != i
        nbs = Neighbours(ids=np.flatnonzero(rows), positions_m=start[rows], velocities_mps=np.zeros((m - 1, 3)),
                         state_ticks=np.zeros(m - 1, dtype=np.int64), plans_m=plans[rows],
                         plan_ticks=np.zeros(m - 1, dtype=np.int64))
        planes = builders[i].build(i, plans[i], 0, nbs)
        chosen[i] = set(planes.neighbour_ids[planes.active[0]].tolist())
        half = planes.margins_m[0] < builders[i].settings.safety_radius_m - 1e-12
        cooperative[i] = set(planes.neighbour_ids[planes.active[0] & half].tolist())
    for i in range(m):
        assert cooperative[i] == {j for j in chosen[i] if i in chosen[j]}


def _crowd(seed: int, m: int, horizon: int):
    rng = np.random.default_rng(seed)
    positions = rng.uniform([-1.5, -1.5, 0.5], [1.5, 1.5, 1.5], (m, 3))
    velocities = rng.uniform(-1, 1, (m, 3))
    plans = positions[:, None, :] + np.arange(horizon + 1)[None, :, None] * DT * velocities[:, None, :]
    plan_ticks = rng.choice([-1, 3, 6, 8, 9], m)  # none, too old, fresh
    return positions, velocities, plans, plan_ticks


@pytest.mark.parametrize("seed", range(4))
def test_the_array_path_the_agent_uses_builds_the_planes_the_tracks_do(seed):
    horizon, tick, lead = 8, 10, 1
    m = 12
    positions, velocities, plans, plan_ticks = _crowd(seed, m, horizon)
    tracks = [NeighbourTrack(i + 1, positions[i], velocities[i], tick,
                             plan_positions_m=plans[i] if plan_ticks[i] >= 0 else None, plan_tick=int(plan_ticks[i]))
              for i in range(m)]
    arrays = Neighbours(ids=np.arange(1, m + 1), positions_m=positions, velocities_mps=velocities,
                        state_ticks=np.full(m, tick), plans_m=plans, plan_ticks=plan_ticks)
    builder = PlaneBuilder(horizon, 5, DT)
    ego = np.tile([0.0, 0.0, 1.0], (horizon + 1, 1))
    a = builder.build(0, ego, tick + lead, tracks, lead_ticks=lead)
    b = builder.build(0, ego, tick + lead, arrays, lead_ticks=lead)
    for field in ("normals_scaled", "anchors_scaled", "margins_m", "active", "neighbour_ids"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    # only a neighbour with a fresh plan (at most 6 ticks before tick 10: 6, 8 or 9) may keep half the margin
    halves = [int(i) for slot, i in enumerate(b.neighbour_ids) if i >= 0 and np.isclose(b.margins_m[0, slot], 0.1)]
    assert all(plan_ticks[i - 1] in (6, 8, 9) for i in halves)


def test_a_neighbour_without_a_plan_is_never_cooperative_early_in_a_run():
    """plan tick -1 means "none": at tick 3 it must not read as a plan 4 ticks old."""
    arrays = Neighbours(ids=np.array([1]), positions_m=np.array([[0.5, 0.0, 1.0]]), velocities_mps=np.zeros((1, 3)),
                        state_ticks=np.array([3]), plans_m=np.zeros((1, 5, 3)), plan_ticks=np.array([-1]))
    planes = PlaneBuilder(4, 1, DT, PlaneSettings(traffic_angle_rad=0.0)).build(0, np.zeros((5, 3)) + [0, 0, 1], 3, arrays)
    np.testing.assert_allclose(planes.margins_m, 0.2)  # the whole margin, from its measured position


def test_reference_respects_speed_and_acceleration_and_ends_at_rest_on_the_goal():
    pts = np.array([[0, 0, 1.0], [2.0, 0, 1.0], [2.0, 1.0, 2.0]])
    ref = polyline_reference(pts, 0.8, 1.0, DT)
    speed = np.linalg.norm(ref.velocities_mps, axis=1)
    assert speed.max() <= 0.8 + 1e-9
    assert np.abs(np.diff(speed)).max() / DT <= 1.0 + 1e-6
    np.testing.assert_allclose(ref.positions_m[-1], pts[-1])
    assert speed[-1] == 0
    step = np.linalg.norm(np.diff(ref.positions_m, axis=0), axis=1)
    assert step.max() <= 0.8 * DT + 1e-9
    with pytest.raises(ValueError):
        polyline_reference(np.array([[0, 0, np.nan]]), 1, 1, DT)


def test_tracker_holds_the_reference_back_while_the_drone_lags():
    ref = polyline_reference(np.array([[0, 0, 1.0], [2.0, 0, 1.0]]), 1.0, 1.0, DT)
    tracker = ReferenceTracker(ref, max_lag_m=0.3)
    for _ in range(200):
        pos, _ = tracker.window(np.array([0.0, 0, 1.0]), 10)  # a drone that does not move
    assert np.linalg.norm(pos[0] - [0, 0, 1]) < 0.3 + 1.0 * DT + 1e-9  # at most one step past the lag
    assert not tracker.finished


def test_tracker_catches_up_with_a_drone_that_got_ahead_of_its_held_back_schedule():
    ref = polyline_reference(np.array([[1.0, 0, 1.0], [-1.0, 0, 1.0]]), 0.8, 1.0, DT)
    tracker = ReferenceTracker(ref, max_lag_m=0.3)
    for _ in range(100):  # blocked at the start by a neighbour: the schedule waits
        tracker.window(np.array([1.0, 0.3, 1.0]), 20)
    held_index = tracker.index
    for _ in range(400):  # then it went round and stands 0.3 m from the goal
        pos, _ = tracker.window(np.array([-0.7, 0.0, 1.0]), 20)
    assert tracker.index > held_index
    np.testing.assert_allclose(pos[-1], [-1.0, 0, 1.0])
    assert tracker.finished  # the whole window is the goal now: nothing holds the drone 0.3 m short


def test_a_relayed_plan_counts_only_when_made_before_this_tick_by_a_drone_its_agent_flies():
    from agents.control.planes import Neighbours

    plans = np.zeros((4, 21, 3))
    seen = Neighbours.at_tick(10, np.array([1, 2, 3, 4]), np.zeros((4, 3)), np.zeros((4, 3)), plans_m=plans,
                              plan_ticks=np.array([9, 10, -1, 8]), flown=np.array([True, True, True, False]))
    assert seen.plan_ticks.tolist() == [9, -1, -1, -1]  # this tick's is not yet relayed; a held drone's is not flown
    assert (seen.state_ticks == 10).all()
    without = Neighbours.at_tick(10, np.array([1]), np.zeros((1, 3)), np.zeros((1, 3)))
    assert without.plans_m is None and without.plan_ticks is None


def test_plane_rows_go_on_the_wire_as_unit_normals_bounding_from_above():
    from agents.control.planes import as_upper_bounds

    coef = np.array([[0.0, 2.0, 0.0], [0.0, 0.0, 0.0]])
    offsets = np.array([1.0, 0.5])
    normals, bounds = as_upper_bounds(coef, offsets)
    np.testing.assert_allclose(normals, [[0.0, -1.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(bounds, [-0.5, -0.5])
    p = np.array([0.3, 0.7, 1.0])  # a . p >= b  <=>  n . p <= c
    assert (coef[0] @ p >= offsets[0]) == (normals[0] @ p <= bounds[0])
