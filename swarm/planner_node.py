"""The planner process: answers path requests on the run's planner queryable.

`python -m swarm.planner_node --run-dir DIR --run-id RUN --connect ENDPOINT`.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path

import numpy as np

from swarm import keys, wire
from swarm.bus import Bus, BusConfig
from swarm.runtime import OncePerKind, RunDir, setup_logging, stop_on_signals
from swarm.scenario import Scenario, load_scenario

log = logging.getLogger("planner")


class PlannerService:
    """Turns a PathRequest into a PathReply. Pure apart from the scenario it was built from."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.lo, self.hi = (np.array(b, float) for b in scenario.world.bounds)

    def answer(self, req: wire.PathRequest) -> wire.PathReply:
        t0 = time.perf_counter()
        status, waypoints = self._plan(req)
        waypoints = np.asarray(waypoints, float).reshape(-1, 3)
        times = _times_along(waypoints, req.max_speed_mps if req.max_speed_mps > 0 else 1.0)
        return wire.PathReply(request_id=req.request_id, status=status, waypoints_m=waypoints, times_s=times,
                              planning_ms=(time.perf_counter() - t0) * 1e3, algorithm="straight")

    def _plan(self, req: wire.PathRequest):
        for name, point in (("start", req.start_m), ("goal", req.goal_m)):
            if np.any(point < self.lo) or np.any(point > self.hi):
                return "out_of_bounds", np.zeros((0, 3))
        for ob in self.scenario.world.obstacles:
            if ob.contains(tuple(req.goal_m)):
                return "goal_in_obstacle", np.zeros((0, 3))
        return "ok", np.vstack([req.start_m, req.goal_m])


def _times_along(waypoints: np.ndarray, speed_mps: float) -> np.ndarray:
    if len(waypoints) == 0:
        return np.zeros(0)
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1))] / speed_mps


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="planner")
    parser.add_argument("--run-dir", required=True)
    parser.add_argument("--run-id", required=True)
    parser.add_argument("--connect", required=True)
    args = parser.parse_args(argv)
    setup_logging("planner")
    run_dir = RunDir(Path(args.run_dir))
    service = PlannerService(load_scenario(str(run_dir.scenario)))
    run_dir.register("planner")
    rejected = OncePerKind(log, "path request")
    stop = threading.Event()
    stop_on_signals(stop)

    def handle(_key: str, payload: bytes) -> bytes:
        try:
            req = wire.PathRequest.unpack(payload)
        except wire.WireError as err:
            rejected(err.kind, str(err))
            return wire.PathReply(request_id=0, status="bad_request", waypoints_m=np.zeros((0, 3)),
                                  times_s=np.zeros(0), planning_ms=0.0, algorithm="").pack()
        reply = service.answer(req)
        log.info("drone %d: %s, %d waypoints, %.2f ms", req.drone_id, reply.status, len(reply.waypoints_m),
                 reply.planning_ms)
        return reply.pack()

    def on_control(_key: str, payload: bytes) -> None:
        try:
            if wire.Control.unpack(payload).command == "shutdown":
                stop.set()
        except wire.WireError as err:
            rejected(err.kind, str(err))

    with Bus(BusConfig.client(args.connect), name="planner") as bus:
        bus.queryable(keys.planner(args.run_id), handle)
        bus.subscribe(keys.control(args.run_id), on_control)
        token = bus.token(keys.alive(args.run_id, "planner"))
        stop.wait()
        token.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
