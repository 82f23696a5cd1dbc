"""The recorder process: subscribes to everything of a run and writes recording.rrd (rerun).

`python -m swarm.services.recorder --run-dir DIR --run-id RUN --connect ENDPOINT [--viewer-url URL]`.
Bus callbacks only decode and queue; one thread owns the Recording (it is not thread-safe).
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
from typing import NamedTuple

import numpy as np

from swarm.core.choices import EventKind
from swarm.core.geometry import min_pairwise_distance
from swarm.core.scenario import Scenario, load_scenario
from swarm.protocol import keys, wire
from swarm.recording.writer import Recording
from swarm.shell.process import ProcessShell, service_parser
from swarm.shell.runtime import OncePerKind

log = logging.getLogger("recorder")
# messages waiting to be drawn: ~15 s of a 16-drone run (states, a plan in four); beyond that the
# recorder drops and counts them rather than growing without bound behind a slow disk
INBOX_MESSAGES = 4096

_LEVELS = {EventKind.COLLISION: "ERROR", EventKind.AGENT_LOST: "WARN", EventKind.AGENT_SILENT: "WARN",
           EventKind.AGENT_LATE: "WARN"}


class PathToDraw(NamedTuple):
    """A drone's followed global path (from `keys.path`), queued for the recording thread."""

    drone_id: int
    waypoints_m: np.ndarray  # (W, 3)


class RecorderNode:
    def __init__(self, recording: Recording, scenario: Scenario, plan_every: int = wire.PLANES_EVERY_TICKS):
        self.recording = recording
        self.plan_every = plan_every
        self.inbox: queue.Queue = queue.Queue(maxsize=INBOX_MESSAGES)
        self.rejected = OncePerKind(log, "message")
        self.solve_ms: dict[int, float] = {}
        self.dropped = 0
        w = scenario.world
        recording.log_static_world(np.array(w.bounds), w.obstacles)
        goals = [(d.id, d.goal) for d in scenario.drones]
        if goals:
            recording.log_goals([g[0] for g in goals], np.array([g[1] for g in goals]))

    def on_plan(self, key: str, payload: bytes) -> None:
        """Plans are drawn on every `plan_every`-th tick (those are the ones that carry planes)."""
        self.on_message(key, payload)

    def on_path(self, key: str, payload: bytes) -> None:
        """A PathReply an agent follows, on its own key (the reply itself names no drone)."""
        try:
            drone_id = keys.parse_agent_key(key)
            reply = wire.PathReply.unpack(payload)
        except wire.WireError as err:
            self.rejected(err.kind, f"{key}: {err}")
            return
        except ValueError as err:  # keys.KeyFormatError
            self.rejected("key", f"{key}: {err}")
            return
        try:
            self.inbox.put_nowait(PathToDraw(drone_id, reply.waypoints_m))
        except queue.Full:
            self.dropped += 1

    def on_message(self, key: str, payload: bytes) -> None:
        try:
            msg = wire.decode(payload)
        except wire.WireError as err:
            self.rejected(err.kind, f"{key}: {err}")
            return
        try:
            self.inbox.put_nowait(msg)
        except queue.Full:
            self.dropped += 1

    def drain(self, stop: threading.Event) -> None:
        while not (stop.is_set() and self.inbox.empty()):
            try:
                msg = self.inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            self.handle(msg)

    def handle(self, msg) -> None:
        rec = self.recording
        if isinstance(msg, wire.DroneStates):
            rec.log_states(msg.tick, msg.sim_time_s, msg.ids, msg.position_m, msg.quaternion_xyzw)
            rec.log_scalars(msg.tick, msg.sim_time_s, dict(self.solve_ms), min_pairwise_distance(msg.position_m))
            self.solve_ms.clear()
        elif isinstance(msg, wire.Plan):
            self.solve_ms[msg.drone_id] = msg.solve_ms
            if msg.tick % self.plan_every:
                return
            stages = msg.positions_m[np.minimum(msg.plane_stage, len(msg.positions_m) - 1)]
            # draw each plane through the point of the plan it constrains, projected onto it
            dist = np.einsum("ij,ij->i", msg.plane_normals, stages) - msg.plane_offsets
            points = stages - dist[:, None] * msg.plane_normals
            rec.log_plan(msg.tick, msg.sim_time_s, msg.drone_id, msg.positions_m, points, msg.plane_normals)
        elif isinstance(msg, PathToDraw):
            rec.log_path(msg.drone_id, msg.waypoints_m)
        elif isinstance(msg, wire.Event):
            rec.log_event(msg.tick, msg.sim_time_s, msg.kind, msg.text, _LEVELS.get(msg.kind, "INFO"))


def main(argv: list[str] | None = None) -> int:
    parser = service_parser("recorder")
    parser.add_argument("--viewer-url", default=None)
    parser.add_argument("--part", type=int, default=0, help="a restarted recorder continues in recording-<part>.rrd")
    args = parser.parse_args(argv)
    shell = ProcessShell.from_args("recorder", args)
    scenario = load_scenario(str(shell.run_dir.scenario), allow_no_drones=True)
    part = shell.run_dir.recording_part(args.part)
    with shell.client_bus(args.connect) as bus, \
            Recording(part, recording_id=args.run_id, viewer_url=args.viewer_url) as recording:
        node = RecorderNode(recording, scenario)
        bus.subscribe(keys.states(args.run_id), node.on_message)
        bus.subscribe(keys.events(args.run_id), node.on_message)
        bus.subscribe(keys.all_plans(args.run_id), node.on_plan)
        bus.subscribe(keys.all_paths(args.run_id), node.on_path)
        shell.stop_on_shutdown(bus, node.rejected)
        token = shell.alive_token(bus)
        node.drain(shell.stop)
        token.close()
    log.info("recording closed: %s (dropped %d, rejected %d)", part, node.dropped, node.rejected.total)
    return 0


if __name__ == "__main__":
    sys.exit(main())
