"""The live status table of `swarm up` (rich): per drone and for the whole swarm."""

from __future__ import annotations

import time

import numpy as np
from rich.live import Live
from rich.table import Table

_MODES = {0: "flown", 1: "HOVER-HOLD", 2: "waiting"}


class StatusTable:
    """The live table of `swarm up`: per drone and for the swarm, refreshed from the supervisor's live view."""

    def __init__(self, supervisor, console, refresh_hz: float = 4.0):
        self.sup = supervisor
        self.live = Live(self._render(), console=console, refresh_per_second=refresh_hz, transient=False)
        self.live.start()
        self._last = 0.0
        self._period = 1.0 / refresh_hz

    def refresh(self) -> None:
        now = time.monotonic()
        if now - self._last >= self._period:
            self._last = now
            self.live.update(self._render())

    def close(self) -> None:
        self.live.update(self._render())
        self.live.stop()

    def _render(self) -> Table:
        sup, view = self.sup, self.sup.view
        with view.lock:
            tick, sim_t = view.tick, view.sim_time_s
            positions, modes = dict(view.positions), dict(view.modes)
            solve, status, events = dict(view.solve_ms), dict(view.status), list(view.events)
        wall = time.monotonic() - sup.wall_start
        rtf = sim_t / wall if wall > 0 else 0.0
        min_sep = sup.metrics.min_separation_m
        title = (f"run {sup.run_id} · {sup.scenario.name} · tick {max(tick, 0)} · sim {sim_t:6.2f} s · "
                 f"RTF {rtf:4.1f}× · min separation {min_sep if np.isfinite(min_sep) else float('nan'):.3f} m")
        if tick < 0:  # the world waits for every agent before its first tick: say how far the start is
            title = f"run {sup.run_id} · {sup.scenario.name} · starting: {sup.agents_up()}/{len(sup.scenario.drones)} agents up"
        table = Table(title=title, caption="\n".join(events[-4:]) or None, expand=False)
        for col in ("drone", "position [m]", "to goal [m]", "solve [ms]", "status", "mode"):
            table.add_column(col, justify="right" if col not in ("status", "mode") else "left")
        for drone_id in sorted(positions):
            pos = positions[drone_id]
            track = sup.metrics.drones.get(drone_id)
            goal = None if track is None else track.goal_m
            dist = "" if goal is None else f"{np.linalg.norm(pos - goal):.3f}"
            table.add_row(str(drone_id), " ".join(f"{v:+.2f}" for v in pos), dist,
                          f"{solve.get(drone_id, float('nan')):.2f}", status.get(drone_id, "-"),
                          _MODES.get(modes.get(drone_id, -1), "?"))
        return table
