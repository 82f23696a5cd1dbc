"""The run's verdict: a pure function of what the world reported, the metrics' figures and what the
supervisor observed.

`judge()` says whether the run succeeded, the summary's `reason` (why it failed, else why it stopped),
the command line's exit status, and every fault with its detection latency (`detected_after_s`). It reads
no file and talks to no process: the supervisor gathers the records below (world_stats.json,
`RunMetrics.summary()`, kills.jsonl, its own bookkeeping) and passes them in.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from swarm.core.choices import ExitCode, StopReason
from swarm.core.records import FaultRecord

KILL_WINDOW_S = 10.0  # a kill record older than this before a detection is no start of its latency

# the world's own stop reasons that mean it stopped in order: its token vanishing then is no loss
WORLD_STOPPED_IN_ORDER = frozenset({StopReason.ALL_AT_GOAL, StopReason.DURATION, StopReason.SHUTDOWN,
                                    StopReason.INTERRUPTED, StopReason.SWARM_DOWN})
# a run without --until-done or a duration stopped by one of these: nobody asked for the goals
OPEN_ENDED_STOPS = frozenset({StopReason.INTERRUPTED, StopReason.SWARM_DOWN})


def parse_stop_reason(text: object) -> StopReason | None:
    """A stop reason as written in world_stats.json; None when missing, empty or none of ours."""
    if not isinstance(text, str):
        return None
    try:
        return StopReason(text)
    except ValueError:
        return None


@dataclass(frozen=True)
class WorldReport:
    """What the world wrote in world_stats.json, as far as the verdict is concerned."""

    stop_reason: StopReason | None = None  # None: it gave none (e.g. stopped by a signal)
    contacts: tuple[dict, ...] = ()  # every collision it saw
    faults: tuple[dict, ...] = ()  # the faults it detected (hold reasons), in its order

    @classmethod
    def from_stats(cls, stats: Mapping) -> WorldReport:
        return cls(stop_reason=parse_stop_reason(stats.get("stop_reason")),
                   contacts=tuple(stats.get("contacts", [])), faults=tuple(stats.get("faults", [])))


@dataclass(frozen=True)
class GoalFigures:
    """The metrics' figures the verdict needs: whether each drone ("0", "1", ...) holds its goal at the end."""

    reached_goal: Mapping[str, bool] = field(default_factory=dict)

    @classmethod
    def from_summary(cls, metrics_summary: Mapping) -> GoalFigures:
        return cls(reached_goal=dict(metrics_summary["reached_goal"]))


@dataclass(frozen=True)
class KillRecord:
    """A line of kills.jsonl: `swarm kill` (or a scenario fault) signalled this drone's agent at this time."""

    drone_id: int
    wall_unix_s: float

    @classmethod
    def parse_lines(cls, lines: Iterable[str]) -> list[KillRecord]:
        """The records of kills.jsonl's lines, in file order; lines that are no such record are skipped."""
        records = []
        for line in lines:
            try:
                kill = json.loads(line)
            except ValueError:
                continue
            if not isinstance(kill, dict):
                continue
            drone_id, wall = kill.get("id"), kill.get("wall_unix_s")
            if isinstance(drone_id, int) and isinstance(wall, int | float):
                records.append(cls(drone_id, float(wall)))
        return records


@dataclass(frozen=True)
class Observation:
    """What the supervisor saw of the run."""

    stop_reason: StopReason | None = None  # why it stopped the run (None: it never did)
    failure_reason: str = ""  # a failure it noticed itself (start-up, an agent that could not start, ...)
    world_lost: bool = False  # the world's liveliness token vanished (or the world process died)
    world_lost_fault: FaultRecord | None = None  # its fault record for that, kept when the world left no statistics
    open_ended: bool = False  # neither --until-done nor a duration: it runs until Ctrl-C or `swarm down`
    interrupted: bool = False  # a Ctrl-C or `swarm down` arrived
    faults: tuple[FaultRecord, ...] = ()  # the faults it detected (agents lost, planner/recorder restarted)
    kills: tuple[KillRecord, ...] = ()  # kills.jsonl, in file order


@dataclass(frozen=True)
class Verdict:
    """What `judge()` decides of a run: success, the summary's reason, the exit status and the faults."""

    success: bool
    reason: str  # the summary's `reason`: why it failed, else why it stopped
    exit_code: ExitCode  # of `swarm up`
    faults: list[dict]  # the world's then the supervisor's, each with `detected_after_s` where it was detected
    failure_reason: str = ""  # "" when nothing failed
    stop_reason: StopReason | None = None  # why it stopped, in the world's words where those are better


def detected_after_s(fault: Mapping, kills: Iterable[KillRecord], window_s: float = KILL_WINDOW_S) -> float | None:
    """The detection time of `fault` minus the latest kill record of its drone within `window_s` before it;
    None without one. (`swarm kill` writes its record after the signal, which may be after the detection.)"""
    detected = fault["detected_wall_unix_s"]
    for kill in reversed(list(kills)):
        if kill.drone_id == fault.get("id") and 0 <= detected - kill.wall_unix_s < window_s:
            return round(detected - kill.wall_unix_s, 4)
    return None


def judge(world: WorldReport | None, goals: GoalFigures, seen: Observation) -> Verdict:
    """The run's verdict. world: None when the world left no (readable) statistics."""
    failure = seen.failure_reason
    stop = seen.stop_reason
    if stop == StopReason.WORLD_STOPPED and world is not None and world.stop_reason == StopReason.DURATION:
        stop = StopReason.DURATION  # the world ended the run at its duration
    if seen.interrupted and not seen.open_ended and not failure:
        failure = str(stop or "")  # a run with a goal or a duration, cut short by Ctrl-C or `swarm down`
    if world is None:
        failure = failure or "the world left no statistics"
    elif seen.world_lost and stop == StopReason.WORLD_LOST and world.stop_reason is not None:
        stop = world.stop_reason  # it stopped by itself and wrote its statistics; its token vanished first
    if seen.world_lost and (world is None or world.stop_reason not in WORLD_STOPPED_IN_ORDER):
        failure = failure or "the world process was lost"
    contacts = world.contacts if world is not None else ()
    reached = goals.reached_goal
    success = not failure and not contacts and bool(reached) and all(reached.values())
    if not failure and not success:
        if contacts:
            failure = f"{len(contacts)} collision(s)"
        elif not all(reached.values()) and not (seen.open_ended and stop in OPEN_ENDED_STOPS):
            missed = [k for k, v in reached.items() if not v]
            failure = f"drone(s) {', '.join(missed)} did not reach their goal"
    faults = list(world.faults if world is not None else ()) + [f.to_json() for f in seen.faults]
    if seen.world_lost_fault is not None and world is None:
        faults.append(seen.world_lost_fault.to_json())
    faults = [{**f, "detected_after_s": detected_after_s(f, seen.kills)}
              if "detected_wall_unix_s" in f and "detected_after_s" not in f else dict(f) for f in faults]
    # an open-ended run that nothing failed (missing the goals is none when nobody asked for them) exits 0
    ok = success or (seen.open_ended and not failure)
    return Verdict(success=bool(success), reason=failure or str(stop or ""),
                   exit_code=ExitCode.OK if ok else ExitCode.FAILURE, faults=faults,
                   failure_reason=failure, stop_reason=stop)
