"""Message loss and delay on chosen drones' links, emulated by the world (scenario `[[faults]]` of kind
drop and delay).

The states go out as one message that every agent reads, so the world cannot lose one agent's copy.
It emulates each link at the end it owns instead, on the command that answers a states tick:

- "states": an agent that did not hear tick t cannot answer it, so the rpm and the trajectory that
  answer tick t are lost together; heard late, it answers late;
- "commands": the rpm of a command are lost (the previous command is flown one tick more, then the
  world follows the agent's predicted trajectory) or arrive late;
- "plans": the agent's predicted trajectory is not relayed (the others keep the older one, whose age
  grows their margins) or arrives late.

A delay is wall-clock time: the message is handled delay_ms after it came. In lockstep the world
waits for commands (sim time stands still), so delayed states and commands only slow the run down;
a delayed trajectory misses the next states and is relayed one tick older. In realtime a late
command misses its tick and the world bridges the gap (see world.node). A lost message never stalls
the world: it knows the agent did answer (lockstep goes on without it). Which messages
are lost is seeded by (fault, drone, tick): the same ones every run.
"""

from __future__ import annotations

import heapq
import itertools
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarm.core.choices import FaultLink
from swarm.core.scenario import FaultSpec, Scenario


def _empty_counts() -> dict[str, dict[str, int]]:
    return {key: {"messages": 0, "dropped": 0, "delayed": 0} for key in FaultLink}


@dataclass
class LinkFaults:
    """The drop/delay faults of a scenario; `counts` per link: messages under a fault, dropped, delayed."""

    faults: tuple[FaultSpec, ...]
    control_dt_s: float
    counts: dict[str, dict[str, int]] = field(default_factory=_empty_counts)

    @classmethod
    def from_scenario(cls, scenario: Scenario) -> LinkFaults:
        lossy = tuple(f for f in scenario.faults if f.kind in ("drop", "delay"))
        return cls(lossy, scenario.world.control_dt_s)

    def any_for(self, drone_id: int) -> bool:
        """Whether some fault ever touches this drone's links (if not, messages take the direct path)."""
        return any(f.applies_to(drone_id) for f in self.faults)

    def answer_delays_ms(self, drone_id: int, tick: int) -> tuple[float | None, float | None]:
        """Delay [ms] of (the rpm, the trajectory) of the command answering `tick`; None: lost."""
        heard_ms = self._fate("states", drone_id, tick)
        if heard_ms is None:
            return None, None
        rpm_ms = self._fate("commands", drone_id, tick)
        trajectory_ms = self._fate("plans", drone_id, tick)
        return (None if rpm_ms is None else heard_ms + rpm_ms), \
            (None if trajectory_ms is None else heard_ms + trajectory_ms)

    def _fate(self, key: str, drone_id: int, tick: int) -> float | None:
        """Delay [ms] (0: on time) of one message on one link, or None when it is lost."""
        sim_time_s = tick * self.control_dt_s
        delay_ms, touched = 0.0, False
        for index, fault in enumerate(self.faults):
            if fault.key != key or not fault.applies_to(drone_id) or not fault.active(sim_time_s):
                continue
            if not touched:
                self.counts[key]["messages"] += 1
                touched = True
            if fault.fraction is not None and self._draw(index, drone_id, tick) < fault.fraction:
                self.counts[key]["dropped"] += 1
                return None
            delay_ms = max(delay_ms, fault.delay_ms or 0.0)
        if delay_ms > 0:
            self.counts[key]["delayed"] += 1
        return delay_ms

    @staticmethod
    def _draw(fault_index: int, drone_id: int, tick: int) -> float:
        """A uniform number in [0, 1) that depends only on (fault, drone, tick)."""
        return float(np.random.default_rng((fault_index, drone_id, tick)).random())


class DelayLine:
    """Runs callbacks a wall-clock delay later, in due order, on one thread of its own."""

    def __init__(self, name: str = "delay-line"):
        self._queue: list[tuple[float, int, Callable, tuple]] = []
        self._order = itertools.count()
        self._changed = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def after(self, delay_s: float, callback: Callable, *args) -> None:
        with self._changed:
            heapq.heappush(self._queue, (time.monotonic() + delay_s, next(self._order), callback, args))
            self._changed.notify()

    def close(self) -> None:
        """Drop what is still in flight and stop the thread."""
        with self._changed:
            self._closed = True
            self._queue.clear()
            self._changed.notify()
        self._thread.join(timeout=1.0)

    def _run(self) -> None:
        while True:
            with self._changed:
                while not self._closed and (not self._queue or self._queue[0][0] > time.monotonic()):
                    timeout_s = self._queue[0][0] - time.monotonic() if self._queue else None
                    self._changed.wait(timeout=timeout_s)
                if self._closed:
                    return
                _, _, callback, args = heapq.heappop(self._queue)
            callback(*args)
