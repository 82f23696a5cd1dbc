"""What one world tick does, in which order, under each clock; when a timed run ends; which contacts
are new. Pure: `world.node.WorldNode.run` carries these out, and the order is the determinism contract
(the same answers fly at the same tick every run), so it is written once here and unit-tested per clock.
"""

from __future__ import annotations

import enum
from collections.abc import Iterable

from swarm.core.choices import Clock, ContactKind

# a timed run ends at the first tick at or past its duration (ticks * dt is not exact in floating point)
DURATION_TOLERANCE_S = 1e-9


class Phase(enum.Enum):
    """One step of a world tick."""

    ADMIT = "admit"  # agents that joined since the last tick get their bodies
    COLLECT_PREVIOUS = "collect-previous"  # pipelined: the answers to the previous tick, solved meanwhile
    MARK_ASKED = "mark-asked"  # stepped clocks: this tick's question goes out now (answers are timed from it)
    PUBLISH_STATES = "publish-states"  # the states (and the relayed plans) of this tick
    COLLECT = "collect"  # lockstep: every live agent's answer to this tick
    WAIT_DUE = "wait-due"  # realtime: until the tick's wall time; then who answered late is judged
    APPLY = "apply"  # each drone flies its command, a hold, or a hover
    STEP_PHYSICS = "step-physics"  # one control period of physics steps
    CHECK_CONTACTS = "check-contacts"

    @property
    def waits(self) -> bool:
        """A phase that waits for others: a stop that came meanwhile ends the tick after it."""
        return self in (Phase.COLLECT_PREVIOUS, Phase.COLLECT, Phase.WAIT_DUE)


_AFTER_ANSWERS = (Phase.APPLY, Phase.STEP_PHYSICS, Phase.CHECK_CONTACTS)
_ORDERS = {
    Clock.LOCKSTEP: (Phase.ADMIT, Phase.MARK_ASKED, Phase.PUBLISH_STATES, Phase.COLLECT, *_AFTER_ANSWERS),
    # the previous tick's answers fly now and their trajectories go out with this tick's states
    Clock.PIPELINED: (Phase.ADMIT, Phase.COLLECT_PREVIOUS, Phase.MARK_ASKED, Phase.PUBLISH_STATES, *_AFTER_ANSWERS),
    Clock.REALTIME: (Phase.ADMIT, Phase.PUBLISH_STATES, Phase.WAIT_DUE, *_AFTER_ANSWERS),
}


def tick_phases(clock: Clock, tick: int) -> tuple[Phase, ...]:
    """The phases of world tick `tick` under `clock`, in order (a pipelined run's first tick has no
    previous answers to collect)."""
    phases = _ORDERS[clock]
    if clock is Clock.PIPELINED and tick == 0:
        return tuple(p for p in phases if p is not Phase.COLLECT_PREVIOUS)
    return phases


def duration_reached(ticks_done: int, control_dt_s: float, duration_s: float | None) -> bool:
    """Whether a run of duration_s (None: unbounded) is over after ticks_done ticks."""
    return duration_s is not None and ticks_done * control_dt_s >= duration_s - DURATION_TOLERANCE_S


Contact = tuple[ContactKind, int, int]  # (kind, drone id, the other drone's or obstacle's id; -1: the ground)


class ContactEdges:
    """Contacts as events: a pair that touches is reported once, when it begins to touch, and again
    only after it has let go."""

    def __init__(self) -> None:
        self._touching: set[Contact] = set()

    def update(self, touching_now: Iterable[Contact]) -> list[Contact]:
        """The contacts of touching_now that were not touching at the last update, in the given order."""
        now = list(touching_now)
        began = [c for c in dict.fromkeys(now) if c not in self._touching]
        self._touching = set(now)
        return began


def describe_contact(kind: ContactKind, drone_id: int, other_id: int) -> str:
    """One line for a contact's event."""
    what = {ContactKind.DRONE_OBSTACLE: f"obstacle {other_id}", ContactKind.DRONE_GROUND: "the ground"}.get(
        kind, f"drone {other_id}")
    return f"{kind}: drone {drone_id} touches {what}"
