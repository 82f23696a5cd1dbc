"""The planner process for real: `python -m swarm.services.planner` as a subprocess on a Zenoh router hosted
by the test, answering PathRequests on its queryable with the real planners.

One planner per module (start-up imports take a second); the space-time requests use drone ids of
their own, so the reservations they leave do not touch the other tests. Every wait has a deadline.
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from agents.control.config import pilot_config
from agents.control.pilot import Pilot
from agents.node import AgentNode
from agents.planning import obstacle_distance, spacetime_reference
from swarm.core.scenario import load_scenario
from swarm.protocol import keys, wire
from swarm.protocol.bus import Bus, BusConfig, free_tcp_endpoint
from tests.helpers import REPO_ROOT, copy_scenario, scenario_file, wait_until

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]  # the planner runs as a subprocess

# the map and the margins are the fixture file's (tests/scenarios/planner-pillar.toml): one box pillar
SCENARIO_PATH = scenario_file("planner-pillar")
SCENARIO = load_scenario(SCENARIO_PATH)
(_PILLAR,) = SCENARIO.world.obstacles
RESOLUTION_M = SCENARIO.planner.resolution_m
SAFETY_RADIUS_M = SCENARIO.mpc.safety_radius_m
SPEED_MPS = SCENARIO.planner.max_speed_mps
PILLAR = (str(_PILLAR.kind), np.array(_PILLAR.center), np.array(_PILLAR.size))
# the planner's inflation: drone radius + safety / 2 + h sqrt(3) / 2; what its paths keep from obstacles
INFLATION_M = 0.06 + SAFETY_RADIUS_M / 2 + RESOLUTION_M * math.sqrt(3) / 2
GUARANTEED_CLEARANCE_M = INFLATION_M - RESOLUTION_M * math.sqrt(3) / 2 - RESOLUTION_M / 4  # checks at h/2


class PlannerClient:
    """Queries the planner subprocess through the test's router session."""

    def __init__(self, bus: Bus, run_id: str, log_path: Path):
        self.bus, self.run_id, self.log_path = bus, run_id, log_path
        self._ids = iter(range(1, 1_000_000))

    def ask(self, start, goal, algorithm: str = "astar", drone_id: int = 0) -> wire.PathReply:
        req = wire.PathRequest(drone_id=drone_id, start_m=np.array(start, float), goal_m=np.array(goal, float),
                               algorithm=algorithm, max_speed_mps=SPEED_MPS, request_id=next(self._ids))
        reply = self.raw(req.pack())
        assert reply.request_id == req.request_id
        return reply

    def raw(self, payload: bytes) -> wire.PathReply:
        return wire.PathReply.unpack(self.bus.query_one(keys.planner(self.run_id), payload, timeout_s=15.0))


@pytest.fixture(scope="module")
def planner(tmp_path_factory):
    run_id = f"t{uuid.uuid4().hex[:12]}"
    run_dir = tmp_path_factory.mktemp("planner-run")
    copy_scenario("planner-pillar", run_dir / "scenario.toml")
    log_path = run_dir / "planner.log"
    endpoint = free_tcp_endpoint()
    with Bus(BusConfig.router([endpoint]), name="router") as bus, open(log_path, "wb") as log_file:
        child = subprocess.Popen(
            [sys.executable, "-m", "swarm.services.planner", "--run-dir", str(run_dir), "--run-id", run_id,
             "--connect", endpoint],
            cwd=REPO_ROOT, stdin=subprocess.DEVNULL, stdout=log_file, stderr=subprocess.STDOUT,
            start_new_session=True)
        try:
            def up():
                assert child.poll() is None, f"planner exited ({child.returncode}):\n{log_path.read_text()}"
                return bus.alive_keys(keys.alive(run_id, "planner"), timeout_s=0.5)

            wait_until(up, 30.0, "the planner's liveliness token")
            yield PlannerClient(bus, run_id, log_path)
        finally:
            if child.poll() is None:
                os.killpg(child.pid, signal.SIGKILL)
            child.wait(timeout=10)


# --------------------------------------------------------------------------- helpers


def sample_polyline(waypoints: np.ndarray, spacing_m: float = 0.01) -> np.ndarray:
    """Points every <= spacing_m along every segment (both ends included)."""
    points = [waypoints[:1]]
    for p, q in zip(waypoints[:-1], waypoints[1:]):
        n = max(1, int(math.ceil(np.linalg.norm(q - p) / spacing_m)))
        points.append(p + np.linspace(0.0, 1.0, n + 1)[1:, None] * (q - p))
    return np.vstack(points)


def pillar_clearance_m(waypoints: np.ndarray) -> float:
    return float(obstacle_distance(sample_polyline(waypoints), *PILLAR).min())


def assert_path_between(reply: wire.PathReply, start, goal) -> None:
    assert reply.status == "ok", reply
    np.testing.assert_allclose(reply.waypoints_m[0], start, atol=1e-9)
    np.testing.assert_allclose(reply.waypoints_m[-1], goal, atol=1e-9)
    assert len(reply.times_s) == len(reply.waypoints_m) and reply.times_s[0] == 0.0
    assert np.all(np.diff(reply.times_s) >= 0) and reply.planning_ms > 0


START, GOAL = (-1.5, 0.05, 1.0), (1.5, -0.05, 1.0)  # the straight line runs through the pillar


# --------------------------------------------------------------------------- paths


def test_astar_routes_around_the_pillar_and_times_the_polyline(planner):
    assert pillar_clearance_m(np.array([START, GOAL])) < 0  # the straight line hits it
    reply = planner.ask(START, GOAL, "astar")
    assert_path_between(reply, START, GOAL)
    assert reply.algorithm == "astar"
    assert pillar_clearance_m(reply.waypoints_m) >= GUARANTEED_CLEARANCE_M
    length_m = np.linalg.norm(np.diff(reply.waypoints_m, axis=0), axis=1).sum()
    assert reply.times_s[-1] == pytest.approx(length_m / SPEED_MPS)
    assert len(reply.waypoints_m) <= 6  # shortened, not the staircase of cells
    assert length_m < 3.0 + 0.5


def test_default_means_the_scenarios_algorithm_and_a_blocked_straight_line_becomes_astar(planner):
    assert planner.ask(START, GOAL, "").algorithm == "astar"
    blocked = planner.ask(START, GOAL, "straight")
    assert_path_between(blocked, START, GOAL)
    assert blocked.algorithm.startswith("astar") and "straight" in blocked.algorithm
    assert pillar_clearance_m(blocked.waypoints_m) >= GUARANTEED_CLEARANCE_M
    clear = planner.ask((-1.5, 1.2, 1.0), (1.5, 1.2, 1.0), "straight")
    assert clear.algorithm == "straight" and len(clear.waypoints_m) == 2


def test_rrtstar_finds_a_clear_path(planner):
    reply = planner.ask(START, GOAL, "rrtstar", drone_id=3)
    assert_path_between(reply, START, GOAL)
    assert reply.algorithm == "rrtstar"
    assert pillar_clearance_m(reply.waypoints_m) >= GUARANTEED_CLEARANCE_M


def test_spacetime_astar_keeps_two_crossing_drones_apart_at_equal_times(planner):
    # drone 20 flies along x, drone 21 climbs; both would pass (0, -1, 1) at the same moment
    a_start, a_goal = (-0.65, -1.0, 1.0), (0.65, -1.0, 1.0)
    b_start, b_goal = (0.0, -1.0, 0.35), (0.0, -1.0, 1.65)
    dt_s = 0.01
    naive = [spacetime_reference(np.array([s, g]), [0.0, 1.3 / SPEED_MPS], dt_s)[0]
             for s, g in ((a_start, a_goal), (b_start, b_goal))]
    assert np.linalg.norm(naive[0] - naive[1], axis=1).min() < 0.05  # without the planner they meet
    a = planner.ask(a_start, a_goal, "spacetime-astar", drone_id=20)
    b = planner.ask(b_start, b_goal, "spacetime-astar", drone_id=21)
    for reply, start, goal in ((a, a_start, a_goal), (b, b_start, b_goal)):
        assert_path_between(reply, start, goal)
        assert reply.algorithm == "spacetime-astar"
        steps = np.diff(reply.times_s)
        np.testing.assert_allclose(steps, steps[0])  # one move (or wait) per step
    pa, pb = (spacetime_reference(r.waypoints_m, r.times_s, dt_s)[0] for r in (a, b))
    n = max(len(pa), len(pb))
    pa, pb = (np.vstack([p, np.repeat(p[-1:], n - len(p), axis=0)]) for p in (pa, pb))  # parked at the goal
    assert np.linalg.norm(pa - pb, axis=1).min() >= SAFETY_RADIUS_M


# --------------------------------------------------------------------------- errors


def test_error_answers(planner):
    inside = planner.ask(START, (0.0, 0.0, 1.0))
    assert inside.status == "goal_in_obstacle" and len(inside.waypoints_m) == 0
    near = planner.ask(START, (0.3, 0.0, 1.0))  # outside the pillar, within the inflated margin
    assert near.status == "goal_in_obstacle"
    assert planner.ask(START, (2.5, 0.0, 1.0)).status == "out_of_bounds"
    assert planner.ask((-1.5, 0.0, -0.5), GOAL).status == "out_of_bounds"
    assert planner.ask((0.0, 0.0, 1.0), GOAL).status == "bad_request"  # start inside the pillar
    assert planner.ask(START, GOAL, "dijkstra").status == "bad_request"
    garbage = planner.raw(b"\x00\xffnot msgpack at all")
    assert garbage.status == "bad_request" and len(garbage.waypoints_m) == 0
    wrong_type = planner.raw(wire.Control(command="shutdown").pack())
    assert wrong_type.status == "bad_request"


def test_a_start_in_the_margin_is_moved_out_and_still_begins_the_path(planner):
    start = (0.35, 0.0, 1.0)  # 0.15 m from the pillar: inside the 0.247 m margin
    reply = planner.ask(start, (1.5, 1.0, 1.0))
    assert_path_between(reply, start, (1.5, 1.0, 1.0))
    assert pillar_clearance_m(reply.waypoints_m[1:]) >= GUARANTEED_CLEARANCE_M


def test_every_request_is_logged(planner):
    planner.ask(START, GOAL, "astar", drone_id=7)

    def logged():
        return [line for line in planner.log_path.read_text().splitlines() if "drone 7 request" in line]

    lines = wait_until(logged, 5.0, "the planner's log line")
    assert "ok via astar" in lines[-1] and "planning" in lines[-1]


# --------------------------------------------------------------------------- the agent's side


@pytest.fixture
def agent(planner):
    """An AgentNode on the test's session with its scenario and pilot set as `join` would set them."""
    made = []

    def make(drone_id: int, start, goal, algorithm: str = "astar") -> AgentNode:
        node = AgentNode(planner.bus, planner.run_id, drone_id, start, goal)
        node.scenario = dataclasses.replace(SCENARIO, planner=dataclasses.replace(SCENARIO.planner,
                                                                                  algorithm=algorithm))
        node.pilot = Pilot(drone_id, start, goal, pilot_config(node.scenario))
        made.append(node)
        return node

    yield make
    for node in made:
        node.token.close()


def published_paths(planner, drone_id: int) -> list[wire.PathReply]:
    """Collects what is published on the drone's path key (the agent shares the test's session)."""
    got: list[wire.PathReply] = []
    planner.bus.subscribe(keys.path(planner.run_id, drone_id), lambda _k, p: got.append(wire.PathReply.unpack(p)))
    return got


def test_the_agent_follows_the_path_publishes_it_and_replans_when_far_behind(planner, agent):
    node = agent(30, START, GOAL)
    paths = published_paths(planner, 30)
    node.request_path()
    reference = node.pilot.tracker.reference
    assert pillar_clearance_m(reference.positions_m) >= GUARANTEED_CLEARANCE_M  # it flies the A* path
    wait_until(lambda: len(paths) >= 1, 5.0, "the followed path on keys.path")
    assert paths[0].algorithm == "astar"
    stuck = np.zeros(12)
    stuck[:3] = START  # the drone does not move: its schedule runs away from it
    dt_s = node.pilot.config.dt_s
    for tick in range(int(10.0 / dt_s)):  # noqa: B007 (read after the loop)
        node.maybe_replan(stuck)
        if node.pilot.tracker.reference is not reference:
            break
    else:
        raise AssertionError("no replan although the drone stayed behind its schedule")
    assert 3.0 < tick * dt_s < 8.0  # > 1 m behind (about 2 s at cruise) for 2 s more
    np.testing.assert_allclose(node.pilot.tracker.reference.positions_m[0], START)
    wait_until(lambda: len(paths) >= 2, 5.0, "the replanned path on keys.path")


def test_a_spacetime_path_is_flown_on_its_own_times(planner, agent):
    start, goal = (-1.5, 1.2, 1.0), (1.0, 1.5, 1.4)
    node = agent(31, start, goal, algorithm="spacetime-astar")
    paths = published_paths(planner, 31)
    node.request_path()
    wait_until(lambda: len(paths) >= 1, 5.0, "the followed path on keys.path")
    reply = paths[0]
    assert reply.algorithm == "spacetime-astar"
    reference = node.pilot.tracker.reference
    expected, _ = spacetime_reference(reply.waypoints_m, reply.times_s, reference.dt_s)
    np.testing.assert_allclose(reference.positions_m, expected)  # not re-timed by the pilot
    assert reference.duration_s == pytest.approx(reply.times_s[-1], abs=reference.dt_s)
