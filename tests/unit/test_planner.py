"""agents.planning: voxel map, A*, RRT*, space-time A* and timed references (pure, no sockets)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from agents.planning import (
    OccupancyGrid,
    OutOfBounds,
    PlanResult,
    RRTStar,
    SpaceTimePlanner,
    astar,
    path_length_m,
    result_reference,
    rrt_star,
    shorten,
    spacetime_reference,
)

ROOM = ((0.0, 0.0, 0.0), (3.0, 3.0, 2.0))


def centres_of(grid: OccupancyGrid) -> np.ndarray:
    idx = np.argwhere(np.ones(grid.shape, dtype=bool))
    return grid.points_of(idx).reshape(*grid.shape, 3)


# Independent reference distances: the nearest point of the solid by clamping (no shared code).
def ref_box_distance(p, center, extents):
    lo, hi = np.asarray(center) - np.asarray(extents) / 2, np.asarray(center) + np.asarray(extents) / 2
    return np.linalg.norm(p - np.clip(p, lo, hi), axis=-1)  # 0 inside


def ref_sphere_distance(p, center, radius):
    return np.maximum(np.linalg.norm(p - np.asarray(center), axis=-1) - radius, 0.0)


def ref_cylinder_distance(p, center, radius, height):
    d = p - np.asarray(center)
    rho = np.hypot(d[..., 0], d[..., 1])
    radial_out = np.maximum(rho - radius, 0.0)
    axial_out = np.maximum(np.abs(d[..., 2]) - height / 2, 0.0)
    return np.hypot(radial_out, axial_out)


# ---------------------------------------------------------------------------------------------- map
@pytest.mark.parametrize(
    "kind, center, size, ref",
    [
        ("box", (-0.31, 0.27, 0.12), (0.42, 0.3, 0.55), lambda p, c, s: ref_box_distance(p, c, s)),
        ("sphere", (0.23, -0.41, -0.07), (0.33,), lambda p, c, s: ref_sphere_distance(p, c, s[0])),
        ("cylinder", (-0.12, -0.2, 0.31), (0.27, 0.5), lambda p, c, s: ref_cylinder_distance(p, c, *s)),
    ],
)
def test_inflation_is_exact_for_each_shape(kind, center, size, ref):
    bounds = ((-1.0, -1.2, -0.8), (1.1, 0.9, 1.0))  # negative coordinates throughout
    res, inflate = 0.05, 0.137
    grid = OccupancyGrid.from_obstacles(bounds, [(kind, center, size)], res, inflate, inflate_bounds=False)
    d = ref(centres_of(grid), center, size)
    np.testing.assert_array_equal(grid.occupancy, d <= inflate)
    # Cells right at the inflation distance: a hair more inflation takes them, a hair less frees them.
    outside = (d > 0.05) & (d < 0.3)
    pick = np.argwhere(outside)[::97][:6]
    assert len(pick) >= 3
    for idx in map(tuple, pick):
        dist = float(d[idx])
        tight = OccupancyGrid.from_obstacles(bounds, [(kind, center, size)], res, dist + 1e-6, inflate_bounds=False)
        loose = OccupancyGrid.from_obstacles(bounds, [(kind, center, size)], res, dist - 1e-6, inflate_bounds=False)
        assert tight.occupied(idx) and not loose.occupied(idx), (idx, dist)


def test_box_corner_uses_euclidean_not_per_axis_distance():
    grid_args = (((-1, -1, -1), (1, 1, 1)), [("box", (0, 0, 0), (0.4, 0.4, 0.4))], 0.1)
    # Centre (0.35, 0.35, 0.35) is 0.15 from the box on each axis but 0.15*sqrt(3) = 0.2598 away.
    corner_cell = OccupancyGrid.from_obstacles(*grid_args, 0.2).index_of((0.35, 0.35, 0.35))
    assert not OccupancyGrid.from_obstacles(*grid_args, 0.259, inflate_bounds=False).occupied(corner_cell)
    assert OccupancyGrid.from_obstacles(*grid_args, 0.2599, inflate_bounds=False).occupied(corner_cell)
    face_cell = corner_cell[0], 10, 10  # centre (0.35, 0.05, 0.05): 0.15 from the +x face
    assert OccupancyGrid.from_obstacles(*grid_args, 0.1501, inflate_bounds=False).occupied(face_cell)
    assert not OccupancyGrid.from_obstacles(*grid_args, 0.1499, inflate_bounds=False).occupied(face_cell)


def test_negative_coordinates_indexing_and_out_of_bounds():
    grid = OccupancyGrid.from_obstacles(((-2.0, -1.5, -0.5), (0.5, 1.0, 1.0)), [], 0.1, 0.0)
    assert grid.shape == (25, 25, 15)
    assert grid.index_of((-2.0, -1.5, -0.5)) == (0, 0, 0)
    assert grid.index_of((0.5, 1.0, 1.0)) == (24, 24, 14)  # the upper face belongs to the last cell
    assert grid.index_of((-1.95, -0.01, 0.0)) == (0, 14, 5)
    np.testing.assert_allclose(grid.point_of((0, 14, 5)), (-1.95, -0.05, 0.05))
    for i in [(3, 7, 2), (24, 0, 14)]:
        assert grid.index_of(grid.point_of(i)) == i
    for bad in [(-2.01, 0, 0), (0, 1.0001, 0), (0, 0, -0.6), (0.6, 0, 0)]:
        with pytest.raises(OutOfBounds):
            grid.index_of(bad)
        assert not grid.free_point(bad)
    with pytest.raises(OutOfBounds):
        grid.point_of((25, 0, 0))
    with pytest.raises(OutOfBounds):
        grid.occupied((0, -1, 0))


def test_bounds_inflation_and_nearest_free():
    grid = OccupancyGrid.from_obstacles(ROOM, [], 0.1, 0.17)
    assert grid.occupied((1, 10, 10)) and not grid.occupied((2, 10, 10))  # centres 0.15 / 0.25 m from x=0
    assert grid.occupied((10, 10, 18)) and not grid.occupied((10, 10, 17))  # 0.15 / 0.25 m below z=2
    off = OccupancyGrid.from_obstacles(ROOM, [], 0.1, 0.17, inflate_bounds=False)
    assert not off.occupancy.any()
    p = grid.nearest_free((0.02, 1.53, 1.01), 0.5)
    np.testing.assert_allclose(p, (0.25, 1.55, 1.05))
    q = (1.0, 1.0, 1.0)
    np.testing.assert_array_equal(grid.nearest_free(q, 0.5), q)  # a free point is its own answer
    assert grid.nearest_free((0.0, 0.0, 0.0), 0.1) is None


def test_segment_free():
    grid = OccupancyGrid.from_obstacles(ROOM, [("box", (1.5, 1.5, 1.0), (0.2, 3.0, 0.2))], 0.05, 0.1)
    assert not grid.segment_free((1.0, 1.5, 1.0), (2.0, 1.5, 1.0))  # straight through the beam
    assert grid.segment_free((1.0, 1.5, 1.6), (2.0, 1.5, 1.6))  # above it
    assert not grid.segment_free((1.0, 1.5, 1.6), (3.2, 1.5, 1.6))  # leaves the workspace
    # A sheet thinner than a cell (centres 0.02 m from it are taken by the 0.03 m inflation) that
    # a coarsely sampled line would hop over.
    thin = OccupancyGrid.from_obstacles(ROOM, [("box", (1.5, 1.5, 1.0), (0.01, 3.0, 3.0))], 0.05, 0.03)
    assert thin.occupancy.sum() > 0
    assert not thin.segment_free((0.4, 1.5, 1.0), (2.6, 1.5, 1.0))


# ---------------------------------------------------------------------------------------------- A*
def dijkstra_cost(grid: OccupancyGrid, s_idx, g_idx) -> float:
    """Brute-force shortest path (m) over the 26-connected free-cell graph."""
    shape = np.array(grid.shape)
    free = ~grid.occupancy
    ids = -np.ones(grid.shape, dtype=int)
    cells = np.argwhere(free)
    ids[tuple(cells.T)] = np.arange(len(cells))
    rows, cols, w = [], [], []
    for d in np.argwhere(np.ones((3, 3, 3))) - 1:
        if not d.any():
            continue
        nb = cells + d
        ok = np.all((nb >= 0) & (nb < shape), axis=1)
        src, nb = cells[ok], nb[ok]
        ok2 = free[tuple(nb.T)]
        rows.append(ids[tuple(src[ok2].T)])
        cols.append(ids[tuple(nb[ok2].T)])
        w.append(np.full(ok2.sum(), np.linalg.norm(d) * grid.resolution_m))
    graph = coo_matrix((np.concatenate(w), (np.concatenate(rows), np.concatenate(cols))), shape=(len(cells),) * 2)
    dist = dijkstra(graph.tocsr(), indices=ids[s_idx])
    return float(dist[ids[g_idx]])


@pytest.mark.parametrize("seed", range(10))
def test_astar_is_optimal_against_dijkstra(seed):
    rng = np.random.default_rng(seed)
    occ = rng.random((12, 12, 6)) < 0.15
    if seed % 2:  # half the maps get random boxes instead of speckle
        occ[:] = False
        for _ in range(5):
            lo = rng.integers(0, (10, 10, 4))
            occ[lo[0]: lo[0] + rng.integers(1, 5), lo[1]: lo[1] + rng.integers(1, 5), lo[2]: lo[2] + rng.integers(1, 4)] = True
    grid = OccupancyGrid((-0.6, -0.3, -0.2), (0.6, 0.9, 0.4), 0.1, occ)
    free = np.argwhere(~occ)
    for _ in range(3):
        s_idx, g_idx = (tuple(free[i]) for i in rng.choice(len(free), 2, replace=False))
        best = dijkstra_cost(grid, s_idx, g_idx)
        result = astar(grid, grid.point_of(s_idx), grid.point_of(g_idx))
        if math.isinf(best):
            assert result.status == "no_path"
            continue
        assert result.status == "ok"
        assert result.cost_m == pytest.approx(best, abs=1e-9)
        cells = np.array([grid.index_of(p) for p in result.waypoints_m])
        assert not occ[tuple(cells.T)].any()
        assert np.abs(np.diff(cells, axis=0)).max() <= 1  # 26-neighbour moves only


def test_astar_exact_endpoints_and_shortening():
    grid = OccupancyGrid.from_obstacles(
        ROOM, [("cylinder", (1.5, 1.5, 1.0), (0.3, 2.0)), ("sphere", (2.2, 0.9, 1.0), (0.25,))], 0.05, 0.15
    )
    start, goal = np.array([0.43, 0.51, 0.97]), np.array([2.61, 2.44, 1.12])
    result = astar(grid, start, goal)
    assert result.ok and result.times_s is None
    np.testing.assert_array_equal(result.waypoints_m[0], start)
    np.testing.assert_array_equal(result.waypoints_m[-1], goal)
    assert result.cost_m == pytest.approx(path_length_m(result.waypoints_m))
    short = shorten(grid, result.waypoints_m)
    assert len(short) < len(result.waypoints_m) / 5
    np.testing.assert_array_equal(short[[0, -1]], result.waypoints_m[[0, -1]])
    assert all(grid.segment_free(a, b) for a, b in zip(short[:-1], short[1:]))
    assert path_length_m(short) <= result.cost_m + 1e-12
    # A random staircase is shortened safely too.
    for seed in range(5):
        occ = np.random.default_rng(seed).random((20, 20, 8)) < 0.2
        g = OccupancyGrid((0, 0, 0), (2.0, 2.0, 0.8), 0.1, occ)
        free = np.argwhere(~occ)
        r = astar(g, g.point_of(free[0]), g.point_of(free[-1]))
        if r.ok:
            s = shorten(g, r.waypoints_m)
            assert all(g.segment_free(a, b) for a, b in zip(s[:-1], s[1:]))
            assert path_length_m(s) <= r.cost_m + 1e-12


def test_astar_failures():
    wall = OccupancyGrid.from_obstacles(ROOM, [("box", (1.5, 1.5, 1.0), (0.1, 3.0, 2.0))], 0.1, 0.05)
    r = astar(wall, (0.5, 1.5, 1.0), (2.5, 1.5, 1.0))
    assert r.status == "no_path" and r.waypoints_m.shape == (0, 3) and math.isinf(r.cost_m)
    assert r.expansions > 0
    assert astar(wall, (1.5, 1.5, 1.0), (2.5, 1.5, 1.0)).status == "start_in_obstacle"
    assert astar(wall, (0.5, 1.5, 1.0), (1.5, 0.2, 1.0)).status == "goal_in_obstacle"
    assert astar(wall, (0.5, 1.5, 1.0), (3.5, 1.5, 1.0)).status == "out_of_bounds"
    assert astar(wall, (-0.1, 1.5, 1.0), (2.5, 1.5, 1.0)).status == "out_of_bounds"
    assert astar(wall, (0.5, 1.5, 1.0), (0.2, 0.3, 1.0), max_expansions=3).status == "timeout"


# ---------------------------------------------------------------------------------------------- RRT*
PILLAR = OccupancyGrid.from_obstacles(ROOM, [("cylinder", (1.5, 1.5, 1.0), (0.4, 2.0))], 0.05, 0.15)


def test_rrt_star_goes_around_a_pillar():
    start, goal = (0.4, 1.5, 1.0), (2.6, 1.5, 1.0)
    assert not PILLAR.segment_free(start, goal)
    r = rrt_star(PILLAR, start, goal, PILLAR.bounds, rng_seed=1, max_iterations=3000, time_limit_s=20.0)
    assert r.ok
    np.testing.assert_array_equal(r.waypoints_m[[0, -1]], [start, goal])
    assert all(PILLAR.segment_free(a, b) for a, b in zip(r.waypoints_m[:-1], r.waypoints_m[1:]))
    assert r.cost_m == pytest.approx(path_length_m(r.waypoints_m))
    # The shortest way round the inflated pillar (radius 0.55) is about 2.55 m.
    assert 2.2 < r.cost_m < 3.2
    early = rrt_star(PILLAR, start, goal, PILLAR.bounds, rng_seed=1, max_iterations=3000, time_limit_s=20.0,
                     extra_iterations_after_solution=50)
    assert early.ok and early.expansions < 3000 and early.cost_m >= r.cost_m - 1e-9


def test_rrt_star_improves_and_keeps_tree_costs_consistent():
    start, goal = (0.4, 1.5, 1.0), (2.6, 1.5, 1.0)
    costs = []
    for iters in (400, 1500, 4000):
        tree = RRTStar(PILLAR, start, goal, PILLAR.bounds, rng_seed=3, max_iterations=iters, time_limit_s=60.0)
        r = tree.run()
        assert r.ok
        costs.append(r.cost_m)
    assert costs[0] >= costs[1] >= costs[2]
    assert tree.rewires > 100  # the consistency check below is meaningful
    assert tree.cost_errors() < 1e-9
    n = tree.n_nodes
    parents = tree.parent[1:n]
    assert np.all((parents >= 0) & (parents < n))
    assert all(len(set(c)) == len(c) for c in tree.children[:n])


def test_rrt_star_no_path_from_a_closed_box_and_respects_bounds():
    walls = [
        ("box", (1.0, 1.0, 0.6), (0.8, 0.8, 0.05)),
        ("box", (1.0, 1.0, 1.4), (0.8, 0.8, 0.05)),
        ("box", (0.6, 1.0, 1.0), (0.05, 0.8, 0.8)),
        ("box", (1.4, 1.0, 1.0), (0.05, 0.8, 0.8)),
        ("box", (1.0, 0.6, 1.0), (0.8, 0.05, 0.8)),
        ("box", (1.0, 1.4, 1.0), (0.8, 0.05, 0.8)),
    ]
    boxed = OccupancyGrid.from_obstacles(ROOM, walls, 0.05, 0.05)
    r = rrt_star(boxed, (1.0, 1.0, 1.0), (2.5, 2.5, 1.0), boxed.bounds, max_iterations=600, time_limit_s=20.0)
    assert r.status == "no_path" and r.waypoints_m.shape == (0, 3)
    # Sampling uses the given bounds, here a box with negative coordinates.
    bounds = ((-2.0, -1.0, -0.5), (1.0, 1.0, 0.5))
    open_grid = OccupancyGrid.from_obstacles(bounds, [], 0.1, 0.0)
    tree = RRTStar(open_grid, (-1.9, -0.9, -0.4), (0.9, 0.9, 0.4), bounds, max_iterations=800, time_limit_s=20.0)
    assert tree.run().ok
    pos = tree.positions[: tree.n_nodes]
    assert np.all(pos >= np.array(bounds[0])) and np.all(pos <= np.array(bounds[1]))
    assert pos[:, 0].min() < -1.6 and pos[:, 0].max() > 0.7  # the whole box was explored
    assert rrt_star(open_grid, (0, 0, 0), (1.5, 0, 0), bounds).status == "out_of_bounds"
    assert rrt_star(boxed, (1.0, 0.6, 1.0), (2.5, 2.5, 1.0), boxed.bounds).status == "start_in_obstacle"


# ---------------------------------------------------------------------------------------------- space-time
R_SAFE = 0.3


def separation_bound_m(safety_radius_m: float, resolution_m: float) -> float:
    """The bound proved in SpaceTimePlanner: sqrt(R^2 - 3/2 h^2)."""
    return math.sqrt(safety_radius_m**2 - 1.5 * resolution_m**2)


def sampled(result: PlanResult, dt_s: float, n_samples: int) -> np.ndarray:
    """Positions (n_samples, 3) at t = k dt_s, parked at the goal after the path ends."""
    pos, _ = spacetime_reference(result.waypoints_m, result.times_s, dt_s)
    pad = np.repeat(pos[-1:], max(n_samples - len(pos), 0), axis=0)
    return np.vstack([pos, pad])[:n_samples]


def min_pair_distance(results, dt_s: float) -> float:
    n = int(max(r.times_s[-1] for r in results) / dt_s) + 2
    tracks = [sampled(r, dt_s, n) for r in results]
    return min(
        float(np.linalg.norm(tracks[a] - tracks[b], axis=1).min())
        for a in range(len(tracks))
        for b in range(a + 1, len(tracks))
    )


def crossing(n: int, rng, grid: OccupancyGrid, snap: bool = True):
    """Starts on a circle round the room centre, goals diametrically opposite (all cross the middle)."""
    centre = np.array([1.5, 1.5, 1.0])
    phase = rng.uniform(0, 2 * np.pi)
    pairs = []
    for a in phase + np.arange(n) * 2 * np.pi / n:
        start = centre + np.array([1.1 * np.cos(a), 1.1 * np.sin(a), rng.uniform(-0.4, 0.4)])
        goal = 2 * centre - start
        if snap:
            start, goal = grid.point_of(grid.index_of(start)), grid.point_of(grid.index_of(goal))
        pairs.append((start, goal))
    return pairs


EMPTY_01 = OccupancyGrid.from_obstacles(ROOM, [], 0.1, 0.1)


def test_spacetime_crossings_keep_the_proved_separation():
    rng = np.random.default_rng(7)
    bound = separation_bound_m(R_SAFE, EMPTY_01.resolution_m)
    assert bound >= R_SAFE - EMPTY_01.resolution_m * math.sqrt(3) / 2  # stronger than R - h sqrt(3)/2
    for trial in range(10):
        n = int(rng.integers(2, 7))
        planner = SpaceTimePlanner(EMPTY_01, dt_s=0.1, safety_radius_m=R_SAFE, max_time_steps=400)
        results = [planner.plan(i, s, g) for i, (s, g) in enumerate(crossing(n, rng, EMPTY_01))]
        assert all(r.ok for r in results), [r.status for r in results]
        assert planner.reserved_drones == tuple(range(n))
        for r in results:
            cells = np.array([EMPTY_01.index_of(p) for p in r.waypoints_m])
            assert np.abs(np.diff(cells, axis=0)).max() <= 1  # one cell (or a wait) per step
            np.testing.assert_allclose(np.diff(r.times_s), 0.1)
            assert not EMPTY_01.occupancy[tuple(cells.T)].any()
        assert min_pair_distance(results, 0.01) >= bound - 1e-9, trial


def test_spacetime_waits_where_it_cannot_go_round():
    occ = np.ones((30, 30, 20), dtype=bool)  # two one-cell corridors crossing at (15, 15, 10)
    occ[:, 15, 10] = False
    occ[15, :, 10] = False
    grid = OccupancyGrid(*ROOM, 0.1, occ)
    planner = SpaceTimePlanner(grid, dt_s=0.1, safety_radius_m=R_SAFE, max_time_steps=200)
    a = planner.plan(0, grid.point_of((2, 15, 10)), grid.point_of((28, 15, 10)))
    b = planner.plan(1, grid.point_of((15, 2, 10)), grid.point_of((15, 28, 10)))  # would meet a mid-way
    assert a.ok and b.ok
    cells = np.array([grid.index_of(p) for p in b.waypoints_m])
    waits = int(np.all(np.diff(cells, axis=0) == 0, axis=1).sum())
    assert waits >= 3 and len(a.waypoints_m) == 27
    assert min_pair_distance([a, b], 0.01) >= separation_bound_m(R_SAFE, 0.1) - 1e-9


def test_spacetime_off_centre_endpoints_lose_at_most_their_snap_offsets():
    rng = np.random.default_rng(11)
    planner = SpaceTimePlanner(EMPTY_01, dt_s=0.1, safety_radius_m=R_SAFE, max_time_steps=400)
    pairs = crossing(4, rng, EMPTY_01, snap=False)
    results = [planner.plan(i, s, g) for i, (s, g) in enumerate(pairs)]
    assert all(r.ok for r in results)
    for r, (s, g) in zip(results, pairs):
        np.testing.assert_array_equal(r.waypoints_m[[0, -1]], [s, g])
    worst_offset = EMPTY_01.resolution_m * math.sqrt(3) / 2
    assert min_pair_distance(results, 0.01) >= separation_bound_m(R_SAFE, 0.1) - 2 * worst_offset


def test_spacetime_parks_and_replans():
    planner = SpaceTimePlanner(EMPTY_01, dt_s=0.1, safety_radius_m=R_SAFE, max_time_steps=200)
    first = planner.plan("a", (0.55, 1.55, 1.05), (1.55, 1.55, 1.05))
    assert first.ok
    # A second drone whose goal lies within R of the first one's parking spot can never park.
    assert planner.plan("b", (2.55, 1.55, 1.05), (1.75, 1.55, 1.05)).status == "no_path"
    # Through the parked drone's spot: it must go round it.
    second = planner.plan("b", (2.55, 1.55, 1.05), (0.55, 1.55, 1.05))
    assert second.ok
    assert min_pair_distance([first, second], 0.01) >= separation_bound_m(R_SAFE, 0.1) - 1e-9
    assert planner.reserved_drones == ("a", "b")
    again = planner.plan("a", (0.55, 1.55, 1.05), (1.55, 2.55, 1.05))  # replanning releases "a" first
    assert again.ok and planner.reserved_drones == ("b", "a")
    planner.reset()
    assert planner.reserved_drones == ()
    assert planner.plan("x", (-1, 0, 0), (1, 1, 1)).status == "out_of_bounds"


def test_spacetime_two_drones_at_5cm_is_fast():
    grid = OccupancyGrid.from_obstacles(ROOM, [], 0.05, 0.1)
    planner = SpaceTimePlanner(grid, dt_s=0.05, safety_radius_m=R_SAFE, max_time_steps=1000)
    t0 = time.perf_counter()
    a = planner.plan(0, (0.525, 1.525, 1.025), (2.475, 1.525, 1.025))
    b = planner.plan(1, (2.475, 1.525, 1.025), (0.525, 1.525, 1.025))  # head-on
    elapsed = time.perf_counter() - t0
    assert a.ok and b.ok
    assert elapsed < 5.0, elapsed
    assert min_pair_distance([a, b], 0.005) >= separation_bound_m(R_SAFE, 0.05) - 1e-9


def test_spacetime_planning_time_grows_sanely():
    rng = np.random.default_rng(5)
    total = 0.0
    per_fleet = {}
    for n in (1, 2, 4, 8):
        planner = SpaceTimePlanner(EMPTY_01, dt_s=0.1, safety_radius_m=R_SAFE, max_time_steps=400)
        t0 = time.perf_counter()
        results = [planner.plan(i, s, g) for i, (s, g) in enumerate(crossing(n, rng, EMPTY_01))]
        per_fleet[n] = time.perf_counter() - t0
        total += per_fleet[n]
        assert all(r.ok for r in results), (n, [r.status for r in results])
        if n > 1:
            assert min_pair_distance(results, 0.01) >= separation_bound_m(R_SAFE, 0.1) - 1e-9
    assert total < 30.0, per_fleet


def test_spacetime_reference_keeps_separation_at_the_control_rate():
    planner = SpaceTimePlanner(EMPTY_01, dt_s=0.1, safety_radius_m=R_SAFE, max_time_steps=400)
    a = planner.plan(0, (0.45, 0.45, 1.05), (2.55, 2.55, 1.05))
    b = planner.plan(1, (2.55, 0.45, 1.05), (0.45, 2.55, 1.05))
    assert a.ok and b.ok
    control_dt = 1 / 48
    assert min_pair_distance([a, b], control_dt) >= separation_bound_m(R_SAFE, 0.1) - 1e-9
    pos, vel = spacetime_reference(a.waypoints_m, a.times_s, control_dt)
    np.testing.assert_allclose(pos[0], a.waypoints_m[0])
    np.testing.assert_allclose(pos[-1], a.waypoints_m[-1])
    np.testing.assert_allclose(vel[:-1], np.diff(pos, axis=0) / control_dt)
    np.testing.assert_array_equal(vel[-1], 0.0)
    # Interpolation hits every waypoint at its time.
    k = np.round(a.times_s / control_dt).astype(int)
    exact = np.abs(k * control_dt - a.times_s) < 1e-9
    np.testing.assert_allclose(pos[k[exact]], a.waypoints_m[exact], atol=1e-12)
    ref = result_reference(a, control_dt, 1.0, 2.0)
    np.testing.assert_allclose(ref.positions_m, pos)
    # Untimed results go through agents.planning.reference.polyline_reference.
    straight = astar(EMPTY_01, (0.45, 0.45, 1.05), (2.55, 0.45, 1.05))
    ref2 = result_reference(straight, control_dt, 1.0, 2.0)
    np.testing.assert_allclose(ref2.goal_m, (2.55, 0.45, 1.05))
    np.testing.assert_array_equal(ref2.velocities_mps[-1], 0.0)
    with pytest.raises(ValueError):
        spacetime_reference(a.waypoints_m, a.times_s[::-1], control_dt)
