"""The recorder process: subscribes to everything of a run and writes recording.rrd (rerun).

`python -m swarm.services.recorder --run-dir DIR --run-id RUN --connect ENDPOINT [--viewer-url URL]`.
Bus callbacks only decode and queue; one thread owns the Recording (it is not thread-safe).
"""

from __future__ import annotations

import logging
import queue
import sys
import threading
from pathlib import Path
from typing import NamedTuple

import numpy as np

from swarm.core.choices import EventKind, Role
from swarm.core.geometry import min_pairwise_distance
from swarm.core.scenario import Scenario, load_scenario
from swarm.protocol import auth, keys, wire
from swarm.recording.reader import repair_parts
from swarm.recording.writer import Recording
from swarm.shell.process import ProcessShell, service_parser
from swarm.shell.runtime import OncePerKind

log = logging.getLogger(Role.RECORDER)
# messages waiting to be drawn: ~15 s of a 16-drone run (states, a plan in four); beyond that the
# recorder drops and counts them rather than growing without bound behind a slow disk
INBOX_MESSAGES = 4096
RECORDER_NICENESS = 10  # added to the recorder's nice value
_NEW_AGENT_OR_GONE = frozenset({EventKind.JOIN, EventKind.REJOIN, EventKind.LEAVE})
PART_S = 60.0  # a new part of the recording every minute of simulated time

_LEVELS = {EventKind.COLLISION: "ERROR", EventKind.AGENT_LOST: "WARN", EventKind.AGENT_SILENT: "WARN",
           EventKind.AGENT_LATE: "WARN", EventKind.GROUND_GUARD: "WARN", EventKind.WATCHDOG: "WARN"}


def terminal_outlines(scenario: Scenario) -> list[np.ndarray]:
    """The outlines (each (P, 3), offsets from the goal, m) of the scenario's terminal set sliced in the
    x-y, x-z and y-z planes through the goal, hovering (agents.control.terminal_set; cached)."""
    from agents.control.config import pilot_config  # only for runs with the terminal set
    from agents.terminal_cache import cached_terminal_set

    tset = cached_terminal_set(pilot_config(scenario))
    outlines = []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        flat = tset.slice_outline(i, j)
        points = np.zeros((len(flat), 3))
        points[:, i], points[:, j] = flat[:, 0], flat[:, 1]
        outlines.append(points)
    return outlines


class PathToDraw(NamedTuple):
    """A drone's followed global path (from `keys.path`), queued for the recording thread."""

    drone_id: int
    waypoints_m: np.ndarray  # (W, 3)


class RecorderNode:
    """recording: the open part; next_part(recording): the part to roll over to from it, every
    part_ticks world ticks (same recording id: the viewer merges the parts)."""

    def __init__(self, recording: Recording, scenario: Scenario, plan_every: int = wire.PLANES_EVERY_TICKS,
                 next_part=None, part_ticks: int | None = None):
        self.recording = recording
        self.scenario = scenario
        self.next_part = next_part
        self.part_ticks = round(PART_S * scenario.world.control_hz) if part_ticks is None else part_ticks
        self._part_first_tick: int | None = None
        self._paths: dict[int, np.ndarray] = {}  # each drone's latest path, drawn again in a new part
        self.parts = 1
        self.plan_every = plan_every
        self.inbox: queue.Queue = queue.Queue(maxsize=INBOX_MESSAGES)
        self.rejected = OncePerKind(log, "message")
        self.solve_ms: dict[int, float] = {}
        self.dropped = 0
        self.terminal_outlines_m = terminal_outlines(scenario) if scenario.mpc.terminal_set else []
        self._log_static()

    def _log_static(self) -> None:
        """What a part needs to be viewed on its own: the world, the goals, the paths being flown."""
        w = self.scenario.world
        self.recording.log_static_world(np.array(w.bounds), w.obstacles)
        goals = [(d.id, d.goal) for d in self.scenario.drones]
        if goals:
            self.recording.log_goals([g[0] for g in goals], np.array([g[1] for g in goals]))
        if self.terminal_outlines_m:
            self.recording.log_terminal_sets({i: np.asarray(g, float) for i, g in goals}, self.terminal_outlines_m)
        for drone_id, waypoints in self._paths.items():
            self.recording.log_path(drone_id, waypoints)

    def _maybe_roll_over(self, tick: int) -> None:
        if self.next_part is None:
            return
        if self._part_first_tick is None:
            self._part_first_tick = tick
        if tick - self._part_first_tick < self.part_ticks:
            return
        self.recording = self.next_part(self.recording)
        self.parts += 1
        self._part_first_tick = tick
        self._log_static()
        log.info("recording rolled over to part %d at tick %d", self.parts, tick)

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

    def states_checker(self, service_key: bytes):
        """The callback for the states key: only states with the world's tag for the run's services
        are drawn (the others are counted as forged)."""

        def on_states(key: str, payload: bytes, attachment: bytes | None) -> None:
            try:
                msg = wire.DroneStates.unpack(payload)
            except wire.WireError as err:
                self.rejected(err.kind, f"{key}: {err}")
                return
            if not auth.verify_row(service_key, payload, attachment, len(msg.ids)):
                self.rejected("forged", f"{key}: states without the world's tag")
                return
            try:
                self.inbox.put_nowait(msg)
            except queue.Full:
                self.dropped += 1

        return on_states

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
        if isinstance(msg, wire.DroneStates):
            self._maybe_roll_over(int(msg.tick))
        rec = self.recording
        if isinstance(msg, wire.DroneStates):
            rec.log_states(msg.tick, msg.sim_time_s, msg.ids, msg.position_m, msg.quaternion_xyzw)
            rec.log_scalars(msg.tick, msg.sim_time_s, dict(self.solve_ms), min_pairwise_distance(msg.position_m))
            self.solve_ms.clear()
        elif isinstance(msg, wire.Plan):
            if not msg.coasted:  # (a coasted tick solved nothing)
                self.solve_ms[msg.drone_id] = msg.solve_ms
            if msg.tick % self.plan_every:
                return
            stages = msg.positions_m[np.minimum(msg.plane_stage, len(msg.positions_m) - 1)]
            # draw each plane through the point of the plan it constrains, projected onto it
            dist = np.einsum("ij,ij->i", msg.plane_normals, stages) - msg.plane_offsets
            points = stages - dist[:, None] * msg.plane_normals
            rec.log_plan(msg.tick, msg.sim_time_s, msg.drone_id, msg.positions_m, points, msg.plane_normals)
        elif isinstance(msg, PathToDraw):
            self._paths[msg.drone_id] = msg.waypoints_m
            rec.log_path(msg.drone_id, msg.waypoints_m)
        elif isinstance(msg, wire.Event):
            rec.log_event(msg.tick, msg.sim_time_s, msg.kind, msg.text, _LEVELS.get(msg.kind, "INFO"))
            if msg.kind in _NEW_AGENT_OR_GONE and msg.drone_id >= 0:
                # what the recorder keeps of a drone is its agent's: a leave, or a new agent, ends it
                self._paths.pop(msg.drone_id, None)
                rec.forget_drone(msg.drone_id)


def main(argv: list[str] | None = None) -> int:
    parser = service_parser(Role.RECORDER)
    parser.add_argument("--viewer-url", default=None)
    parser.add_argument("--part", type=int, default=0, help="a restarted recorder continues in recording-<part>.rrd")
    args = parser.parse_args(argv)
    shell = ProcessShell.from_args(Role.RECORDER, args)
    # its work waits in the inbox for a free core: in a realtime swap16 at full load, agents answered
    # late about half as often when the recorder yielded to them
    shell.lower_priority(RECORDER_NICENESS)
    scenario = load_scenario(str(shell.run_dir.scenario), allow_no_drones=True)
    run_dir = shell.run_dir
    if args.part > 0:  # restarted: the dead recorder's parts lack their footer; none is written now
        for path, repaired, text in repair_parts(run_dir.recording_part, args.part - 1):
            (log.info if repaired else log.warning)("recording part %s: %s", path.name, text.strip()[-300:])

    def part_path() -> Path:
        return run_dir.recording_part(run_dir.next_recording_part(args.part))

    with shell.client_bus(args.connect) as bus:
        first = Recording(part_path(), recording_id=args.run_id, viewer_url=args.viewer_url, send_default_blueprint=False)
        first.send_blueprint(Recording.default_blueprint(drone_count=len(scenario.drones)))
        node = RecorderNode(first, scenario, next_part=lambda recording: recording.next_part(part_path()))
        bus.subscribe_attached(keys.states(args.run_id), node.states_checker(run_dir.service_key()))
        bus.subscribe(keys.events(args.run_id), node.on_message)
        bus.subscribe(keys.all_plans(args.run_id), node.on_plan)
        bus.subscribe(keys.all_paths(args.run_id), node.on_path)
        shell.stop_on_shutdown(bus, node.rejected)
        shell.serve_health(bus)
        token = shell.alive_token(bus)
        try:
            node.drain(shell.stop)
        finally:
            node.recording.close()
        token.close()
    log.info("recording closed: %d part(s) (dropped %d, rejected %d)", node.parts, node.dropped, node.rejected.total)
    return 0


if __name__ == "__main__":
    sys.exit(main())
