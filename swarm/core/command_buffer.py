"""The actuator end's rule, shared by the world and the in-process test link: which row of which
command is flown at a tick, and how late a command may be."""

from __future__ import annotations

import numpy as np

# Planning further ahead than this (62.5 ms at 48 Hz) is no longer compensation: a command later than
# that is not flown at all (the world holds the drone until one comes in time).
MAX_DELAY_TICKS = 3


class CommandBuffer:
    """The actuator end's rule (the world's, and the in-process test link's): which row of which
    command to fly at a tick.

    A command is (first tick, rows): rows[0] for its first tick, rows[k] for the k-th tick after. At a
    tick the newest command that starts at or before it is flown, at the row planned for that tick;
    its last row is held `last_row_ticks` ticks longer (by default one: a plain one-row command covers
    its tick and the next, so a command one tick late is still flown; an attitude loop's watchdog
    may keep a setpoint longer). Past that nothing covers the tick: the caller holds.
    """

    def __init__(self, kept: int = 3, last_row_ticks: int = 1):
        self.kept = kept
        self.last_row_ticks = last_row_ticks
        self._commands: list[tuple[int, np.ndarray]] = []

    def add(self, first_tick: int, rows: np.ndarray) -> None:
        """In the order the commands were computed (the world drops one older than what it has)."""
        self._commands.append((int(first_tick), rows))
        del self._commands[:-self.kept]

    def clear(self) -> None:
        self._commands.clear()

    def row_for(self, tick: int) -> tuple[np.ndarray | None, bool]:
        """(the row to fly at `tick` or None, whether a command aimed at this very tick)."""
        for first_tick, rows in reversed(self._commands):
            if first_tick <= tick:
                k = tick - first_tick
                if k > len(rows) - 1 + self.last_row_ticks:
                    return None, False
                return rows[min(k, len(rows) - 1)], k == 0
        return None, False
