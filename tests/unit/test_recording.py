"""swarm.recording.writer / swarm.recording.reader: write a short synthetic recording, read it back.

No sockets: file sink only. The 16-drone test checks that every tick's drones and plans are in the file,
and prints what logging them cost per tick (run pytest with -s to see it): a figure, never a pass mark
(`swarm bench swarm` measures the recorder's cost on a run).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from swarm.core.choices import ObstacleKind
from swarm.core.geometry import Obstacle
from swarm.recording import reader as recording_read
from swarm.recording.writer import (
    DEFAULT_BATCH_TICKS,
    DRONE_PALETTE_RGB,
    PLANES_ENTITY,
    TERMINAL_SETS_ENTITY,
    Recording,
    drone_color_rgba,
    plane_quads,
)

N_DRONES = 4
N_TICKS = 50
DT_S = 0.02
HORIZON = 10  # plan has HORIZON + 1 positions
TRAIL_EVERY = 4
OBSTACLES = [
    Obstacle(ObstacleKind.BOX, (1.0, 1.0, 1.0), (0.4, 0.6, 2.0)),
    Obstacle(ObstacleKind.SPHERE, (-1.0, 0.5, 1.2), (0.25,)),
    Obstacle(ObstacleKind.CYLINDER, (0.0, -1.5, 1.0), (0.15, 2.0)),
    Obstacle(ObstacleKind.BOX, (2.0, -2.0, 0.5), (1.0, 1.0, 1.0)),
]


def _positions(tick: int) -> np.ndarray:
    """(N_DRONES, 3) deterministic, distinct per drone and tick."""
    ids = np.arange(N_DRONES, dtype=np.float64)
    angle = 0.05 * tick + ids * np.pi / 2
    return np.stack([np.cos(angle), np.sin(angle), 1.0 + 0.01 * tick + 0.1 * ids], axis=1)


def _quaternions(tick: int) -> np.ndarray:
    """(N_DRONES, 4) xyzw, yaw rotation by 0.01 * tick + 0.1 * id."""
    yaw = 0.01 * tick + 0.1 * np.arange(N_DRONES)
    return np.stack(
        [np.zeros(N_DRONES), np.zeros(N_DRONES), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1
    )


def _plan(tick: int, drone_id: int) -> np.ndarray:
    start = _positions(tick)[drone_id]
    return start + np.outer(np.arange(HORIZON + 1), [0.01, 0.02 * (drone_id + 1), 0.0])


def _planes(tick: int, drone_id: int) -> tuple[np.ndarray, np.ndarray]:
    """One plane per other drone, between the two; tick 0 has none (exercises the empty mesh)."""
    if tick == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    positions = _positions(tick)
    others = [i for i in range(N_DRONES) if i != drone_id]
    points = (positions[others] + positions[drone_id]) / 2
    normals = positions[drone_id] - positions[others]
    return points, normals


def _write(path: Path, batch_ticks: int) -> None:
    with Recording(
        path,
        recording_id=f"test-{batch_ticks}",
        trail_every_ticks=TRAIL_EVERY,
        batch_ticks=batch_ticks,
    ) as rec:
        rec.log_static_world(np.array([[-3.0, -3.0, 0.0], [3.0, 3.0, 3.0]]), OBSTACLES)
        rec.log_goals(np.arange(N_DRONES), _positions(1000))
        for drone_id in range(N_DRONES):
            waypoints = [_positions(0)[drone_id], [0.0, 0.0, 1.5], _positions(1000)[drone_id]]
            rec.log_path(drone_id, np.array(waypoints))
        ids = np.arange(N_DRONES)
        for tick in range(N_TICKS):
            sim_time_s = tick * DT_S
            rec.log_states(tick, sim_time_s, ids, _positions(tick), _quaternions(tick))
            for drone_id in range(N_DRONES):
                points, normals = _planes(tick, drone_id)
                rec.log_plan(tick, sim_time_s, drone_id, _plan(tick, drone_id), points, normals)
            solve_ms = {i: 1.0 + 0.1 * i + 0.001 * tick for i in range(N_DRONES)}
            rec.log_scalars(tick, sim_time_s, solve_ms, 0.5 + 0.01 * tick)
            if tick % 10 == 0:
                rec.log_event(tick, sim_time_s, "checkpoint", f"tick {tick}", level="INFO")
        last = N_TICKS - 1
        rec.log_event(last, last * DT_S, "collision", "drones 0 and 1", level="warning")


@pytest.fixture(scope="module", params=[1, DEFAULT_BATCH_TICKS], ids=["immediate", "batched"])
def rrd(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / f"swarm_{request.param}.rrd"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        _write(path, request.param)
    # rerun reports API misuse as warnings (outside strict mode) and drops the data.
    rerun_warnings = [
        w for w in caught if "rerun" in w.filename or "Rerun" in type(w.message).__name__
    ]
    assert not rerun_warnings, [str(w.message) for w in rerun_warnings]
    return path


@pytest.mark.slow  # `rerun rrd verify` runs as a subprocess
def test_rrd_verify_passes(rrd: Path) -> None:
    ok, output = recording_read.verify(rrd)
    assert ok, output


def test_required_entity_paths_and_timelines(rrd: Path) -> None:
    paths = recording_read.entity_paths(rrd)
    required = {"world/obstacles", "world/goals", "plots/min_separation", "events", "world/drones",
                "world/trails", "world/plans", "world/paths"}
    required |= {f"world/planes/{i}" for i in range(N_DRONES)}  # one mesh per colour
    required |= {f"plots/solve_ms/{i}" for i in range(N_DRONES)}
    assert required <= paths, sorted(required - paths)
    assert not any(p.startswith("world/drones/") for p in paths)  # one entity for all drones
    assert recording_read.timelines(rrd) == {"tick", "sim_time"}  # log_time is switched off

    # The paths hold the intended kinds of data, not just styling.
    columns = recording_read.component_columns(rrd)
    expected_columns = {
        "world/obstacles:Boxes3D:half_sizes",
        "world/obstacles:Ellipsoids3D:half_sizes",
        "world/obstacles:Cylinders3D:lengths",
        "world/goals:Points3D:positions",
        "world/goals:Points3D:labels",
        "plots/min_separation:Scalars:scalars",
        "events:TextLog:text",
        "world/drones:Boxes3D:centers",
        "world/drones:Boxes3D:quaternions",
        "world/drones:Boxes3D:labels",
        "world/trails:LineStrips3D:strips",
        "world/plans:LineStrips3D:strips",
        "world/planes/0:Mesh3D:vertex_positions",
        "world/planes/0:Mesh3D:triangle_indices",
        "world/paths:LineStrips3D:strips",
    }
    expected_columns |= {f"plots/solve_ms/{i}:Scalars:scalars" for i in range(N_DRONES)}
    assert expected_columns <= columns, sorted(expected_columns - columns)


def test_pose_read_back_matches_logged(rrd: Path) -> None:
    tick = 17
    centers = recording_read.latest_at(rrd, "world/drones", "Boxes3D:centers", tick)
    quaternions = recording_read.latest_at(rrd, "world/drones", "Boxes3D:quaternions", tick)
    np.testing.assert_allclose(centers.reshape(N_DRONES, 3), _positions(tick), atol=1e-6)
    np.testing.assert_allclose(quaternions.reshape(N_DRONES, 4), _quaternions(tick), atol=1e-6)
    labels = recording_read.latest_at(rrd, "world/drones", "Boxes3D:labels", tick)
    assert [str(v) for v in labels] == [str(i) for i in range(N_DRONES)]  # instance k is drone k

    rows = recording_read.read_component(rrd, "world/drones", "Boxes3D:centers")
    assert [t for t, _ in rows] == list(range(N_TICKS))  # one row per tick for the whole swarm
    by_sim_time = recording_read.read_component(rrd, "world/drones", "Boxes3D:centers", timeline="sim_time")
    np.testing.assert_allclose([t for t, _ in by_sim_time], np.arange(N_TICKS) * DT_S, atol=1e-9)


def test_colours_and_labels_are_logged_only_when_the_drones_change(rrd: Path) -> None:
    for entity, archetype in (("world/drones", "Boxes3D"), ("world/trails", "LineStrips3D"),
                              ("world/plans", "LineStrips3D")):
        rows = [t for t, _ in recording_read.read_component(rrd, entity, f"{archetype}:colors")]
        assert len(rows) == 1, (entity, rows)


def test_trail_plan_planes_content(rrd: Path) -> None:
    drone_id = 3
    trail_rows = recording_read.read_component(rrd, "world/trails", "LineStrips3D:strips")
    trail_ticks = [t for t, _ in trail_rows if t is not None]
    assert trail_ticks == list(range(TRAIL_EVERY, N_TICKS, TRAIL_EVERY))
    last_tick, last_trails = trail_rows[-1]
    assert len(last_trails) == N_DRONES
    expected_trail = np.array([_positions(t)[drone_id] for t in range(last_tick + 1)])
    np.testing.assert_allclose(np.asarray(last_trails[drone_id]).reshape(-1, 3), expected_trail, atol=1e-6)

    # the plans of tick 30 go out once the first plan of tick 31 comes, at tick 30
    plans = recording_read.latest_at(rrd, "world/plans", "LineStrips3D:strips", 30)
    assert len(plans) == N_DRONES
    np.testing.assert_allclose(np.asarray(plans[drone_id]).reshape(-1, 3), _plan(30, drone_id), atol=1e-6)

    # the planes of drone 3 are in the mesh of its colour (4 drones: one colour each)
    vertices = recording_read.latest_at(rrd, "world/planes/3", "Mesh3D:vertex_positions", 30).reshape(-1, 3)
    triangles = recording_read.latest_at(rrd, "world/planes/3", "Mesh3D:triangle_indices", 30).reshape(-1, 3)
    per_drone = N_DRONES - 1
    assert vertices.shape == (4 * per_drone, 3) and triangles.shape == (2 * per_drone, 3)
    assert triangles.max() == len(vertices) - 1
    points, _ = _planes(30, drone_id)
    np.testing.assert_allclose(vertices.reshape(per_drone, 4, 3).mean(axis=1), points, atol=1e-5)
    r, g, b, a = drone_color_rgba(drone_id, 70)
    albedo = recording_read.latest_at(rrd, "world/planes/3", "Mesh3D:albedo_factor", 30)
    assert int(albedo.reshape(-1)[0]) == (r << 24) | (g << 16) | (b << 8) | a
    empty = recording_read.latest_at(rrd, "world/planes/3", "Mesh3D:vertex_positions", 0)
    assert empty.size == 0  # tick 0's plans have no planes


def test_drones_that_share_a_colour_share_its_planes_mesh(tmp_path: Path) -> None:
    path = tmp_path / "colours.rrd"
    point, normal = np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]])
    same = len(DRONE_PALETTE_RGB)  # drone 0 and drone 12 have the same colour
    with Recording(path, "colours", batch_ticks=1) as rec:
        for drone_id in (0, 1, same):
            rec.log_plan(4, 4 * DT_S, drone_id, np.zeros((3, 3)), point, normal)
    paths = recording_read.entity_paths(path)
    assert {p for p in paths if p.startswith("world/planes/")} == {"world/planes/0", "world/planes/1"}
    vertices = recording_read.latest_at(path, "world/planes/0", "Mesh3D:vertex_positions", 4)
    assert vertices.reshape(-1, 3).shape == (8, 3)  # one quad of each


def test_scalars_and_events(rrd: Path) -> None:
    solve = recording_read.read_component(rrd, "plots/solve_ms/1", "Scalars:scalars")
    assert len(solve) == N_TICKS
    np.testing.assert_allclose(dict(solve)[20], [1.1 + 0.02])
    separation = recording_read.read_component(rrd, "plots/min_separation", "Scalars:scalars")
    np.testing.assert_allclose(dict(separation)[49], [0.99])
    texts = [str(v[0]) for _, v in recording_read.read_component(rrd, "events", "TextLog:text")]
    assert texts[0] == "[checkpoint] tick 0"
    assert texts[-1] == "[collision] drones 0 and 1"
    levels = [str(v[0]) for _, v in recording_read.read_component(rrd, "events", "TextLog:level")]
    assert levels[-1] == "WARN"


def test_trail_ring_buffer_wraps(tmp_path: Path) -> None:
    path = tmp_path / "wrap.rrd"
    with Recording(path, "wrap", trail_length=5, trail_every_ticks=1, batch_ticks=3) as rec:
        for tick in range(12):
            rec.log_states(tick, tick * DT_S, [7], [[tick, 0.0, 0.0]], [[0.0, 0.0, 0.0, 1.0]])
    trail = recording_read.latest_at(path, "world/trails", "LineStrips3D:strips", 11)
    np.testing.assert_allclose(trail.reshape(-1, 3)[:, 0], [7, 8, 9, 10, 11])
    early = recording_read.latest_at(path, "world/trails", "LineStrips3D:strips", 2)
    np.testing.assert_allclose(early.reshape(-1, 3)[:, 0], [0, 1, 2])


@pytest.mark.slow  # `rerun rrd verify` runs as a subprocess
def test_lifecycle(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        Recording(None, "nothing")
    rec = Recording(tmp_path / "life.rrd", "life")
    rec.log_states(0, 0.0, [0], [[0.0, 0.0, 1.0]], [[0.0, 0.0, 0.0, 1.0]])
    rec.flush()
    rec.close()
    rec.close()  # idempotent
    assert rec.closed
    with pytest.raises(RuntimeError):
        rec.log_event(1, 0.02, "late", "after close")
    ok, output = recording_read.verify(tmp_path / "life.rrd")
    assert ok, output


def test_plane_quads_geometry() -> None:
    points = np.array([[0.0, 0.0, 1.0], [1.0, 2.0, 3.0], [5.0, 5.0, 5.0]])
    normals = np.array([[0.0, 0.0, 2.0], [1.0, 1.0, 0.0], [0.0, 0.0, 0.0]])  # last one is dropped
    vertices, triangles, vertex_normals = plane_quads(points, normals, half_size_m=0.25)
    assert vertices.shape == (8, 3) and triangles.shape == (4, 3) and vertex_normals.shape == (8, 3)
    assert triangles.max() == 7
    quads = vertices.reshape(2, 4, 3)
    unit = normals[:2] / np.linalg.norm(normals[:2], axis=1, keepdims=True)
    np.testing.assert_allclose(quads.mean(axis=1), points[:2], atol=1e-6)
    offsets_along_normal = np.einsum("kvj,kj->kv", quads - points[:2, None], unit)
    np.testing.assert_allclose(offsets_along_normal, 0.0, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(quads[:, 1] - quads[:, 0], axis=1), 0.5, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(quads[:, 3] - quads[:, 0], axis=1), 0.5, atol=1e-6)


@pytest.mark.parametrize("batch_ticks", [1, DEFAULT_BATCH_TICKS])
def test_every_tick_of_16_drones_is_in_the_file_batched_or_not(tmp_path: Path, batch_ticks: int) -> None:
    """log_states + 16 x log_plan per control tick: every tick's drones and the last tick's plans read back
    (the CPU per tick is printed, not judged: timing targets live in benches, not tests)."""
    n_drones, n_ticks, horizon, n_planes = 16, 150, 20, 15
    rng = np.random.default_rng(0)
    positions = rng.uniform(-3, 3, (n_ticks, n_drones, 3))
    quaternions = np.tile([0.0, 0.0, 0.0, 1.0], (n_drones, 1))
    plans = rng.uniform(-3, 3, (n_ticks, n_drones, horizon + 1, 3))
    plane_points = rng.uniform(-3, 3, (n_drones, n_planes, 3))
    plane_normals = rng.normal(size=(n_drones, n_planes, 3))
    path = tmp_path / f"cost_{batch_ticks}.rrd"
    durations_s = []
    with Recording(path, "cost", batch_ticks=batch_ticks) as rec:
        ids = np.arange(n_drones)
        for tick in range(n_ticks):
            start = time.thread_time()  # this thread's CPU: what the caller pays, however loaded the machine
            rec.log_states(tick, tick * DT_S, ids, positions[tick], quaternions)
            for i in range(n_drones):
                rec.log_plan(
                    tick, tick * DT_S, i, plans[tick, i], plane_points[i], plane_normals[i]
                )
            durations_s.append(time.thread_time() - start)
    ms = np.array(durations_s[10:]) * 1e3  # skip first-seen styling
    print(
        f"\n[recording cost] 16 drones, batch_ticks={batch_ticks}: log_states+log_plan CPU per tick "
        f"mean {ms.mean():.2f} ms, median {np.median(ms):.2f} ms, "
        f"p95 {np.percentile(ms, 95):.2f} ms, max {ms.max():.2f} ms; "
        f"file {path.stat().st_size / 1e6:.2f} MB for {n_ticks} ticks"
    )
    rows = recording_read.read_component(path, "world/drones", "Boxes3D:centers")
    assert [t for t, _ in rows] == list(range(n_ticks))
    np.testing.assert_allclose(rows[-1][1].reshape(n_drones, 3), positions[-1], atol=1e-5)
    last_plans = recording_read.latest_at(path, "world/plans", "LineStrips3D:strips", n_ticks - 1)
    assert len(last_plans) == n_drones
    np.testing.assert_allclose(np.asarray(last_plans[5]).reshape(-1, 3), plans[-1, 5], atol=1e-5)


@pytest.mark.parametrize("show", [True, False])
def test_the_blueprint_has_a_visibility_entry_for_the_terminal_sets(show):
    world_view = Recording.default_blueprint(show).root_container.contents[0]
    behaviour = world_view.visualizer_overrides[TERMINAL_SETS_ENTITY]
    assert behaviour.visible.as_arrow_array().to_pylist() == [show]


@pytest.mark.parametrize("drones, shown", [(None, True), (4, True), (16, True), (17, False), (64, False)])
def test_the_planes_start_hidden_in_a_big_swarm(drones, shown):
    world_view = Recording.default_blueprint(drone_count=drones).root_container.contents[0]
    assert world_view.visualizer_overrides[PLANES_ENTITY].visible.as_arrow_array().to_pylist() == [shown]


def test_plans_go_out_once_per_plan_tick_however_they_interleave_with_the_states(tmp_path: Path) -> None:
    path = tmp_path / "interleaved.rrd"
    pose = [[0.0, 0.0, 0.0, 1.0]] * 2
    none = np.zeros((0, 3))
    with Recording(path, "interleaved", batch_ticks=1) as rec:
        rec.log_states(4, 4 * DT_S, [0, 1], [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], pose)
        rec.log_plan(4, 4 * DT_S, 0, np.zeros((3, 3)), none, none)
        rec.log_states(5, 5 * DT_S, [0, 1], [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], pose)
        rec.log_plan(4, 4 * DT_S, 1, np.ones((3, 3)), none, none)  # drone 1's plan of tick 4 comes late
        rec.log_states(6, 6 * DT_S, [0, 1], [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]], pose)
        rec.log_plan(8, 8 * DT_S, 0, np.full((3, 3), 2.0), none, none)
    rows = recording_read.read_component(path, "world/plans", "LineStrips3D:strips")
    assert [(t, len(strips)) for t, strips in rows] == [(4, 2), (8, 2)]
    np.testing.assert_allclose(np.asarray(rows[0][1][1]).reshape(-1, 3), np.ones((3, 3)))
