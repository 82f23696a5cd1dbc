"""How fast a realtime world ticks: at a fixed fraction of real time, or at the one the machine can hold.

Pure: no clock of its own (the world node passes monotonic seconds in), no bus, no physics. A realtime
tick is due control_dt_s / speed of wall time after the one before (`RealtimePace`). With `--speed auto`
(`SpeedGovernor`) the world first ticks paced by the answers, as lockstep does, for MEASURE_S of sim
time: every agent answers every tick, nothing is late, and the wall time those ticks take is the
swarm's sustained tick cost. It then flies at the fraction of real time that cost leaves HEADROOM
for, and lowers it again whenever more than MISS_LIMIT of the flown drones' ticks were missed over
MISS_WINDOW_S of sim time. It never raises it: a clock that speeds up again only to fall behind once
more would hold and release drones in turns. At any fixed speed the same first MEASURE_S (flown in
real time) judge whether the machine keeps up, and say so once when it does not (the admission line).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from swarm.core.scenario import MIN_SPEED, SPEED_AUTO

MEASURE_S = 2.0  # sim seconds over which the swarm's tick cost is measured (and a fixed speed judged)
HEADROOM = 1.25  # auto flies at period / (tick cost * this): the bus, the recorder and the jitter need it
MISS_LIMIT = 0.05  # more of the flown drones' ticks missed than this (over MISS_WINDOW_S) is falling behind
MISS_WINDOW_S = 2.0
SPEED_STEP = 0.05  # an auto speed is a multiple of this (a figure one can pass to --speed)
SLIP_AFTER = 0.25  # a tick starting later than this share of a period past its time slips the schedule


def step_down(speed: float) -> float:
    """speed rounded down to a multiple of SPEED_STEP, at least MIN_SPEED, at most 1."""
    return min(1.0, max(MIN_SPEED, math.floor(speed / SPEED_STEP + 1e-9) * SPEED_STEP))


class RealtimePace:
    """When each realtime tick is due (time.monotonic seconds) at a speed that may change during the run."""

    def __init__(self, control_dt_s: float, speed: float = 1.0):
        self.control_dt_s = control_dt_s
        self.speed = speed
        self._anchor_wall_s = 0.0
        self._anchor_tick = 0

    def start(self, wall_s: float, tick: int = 0) -> None:
        """Tick `tick` starts at wall_s: it is due one period later."""
        self._anchor_wall_s, self._anchor_tick = wall_s, tick

    def due_wall_s(self, tick: int) -> float:
        """By when tick `tick` must have been stepped."""
        return self._anchor_wall_s + (tick + 1 - self._anchor_tick) * self.control_dt_s / self.speed

    def begin(self, tick: int, wall_s: float) -> bool:
        """Tick `tick` starts at wall_s. A world more than SLIP_AFTER of a period behind its schedule
        slips it (the tick is due a full period from now) and says so: racing to catch up would fly
        ticks that give the agents no time to answer, turning the world's lateness into theirs."""
        period_s = self.control_dt_s / self.speed
        if wall_s - self.due_wall_s(tick - 1) <= SLIP_AFTER * period_s:
            return False
        self.start(wall_s, tick)
        return True

    def change(self, tick: int, speed: float, wall_s: float) -> None:
        """From tick `tick` on (starting at wall_s, or when the tick before was due if that is later),
        run at `speed`: a world that had fallen behind starts afresh instead of racing to catch up."""
        start_s = max(wall_s, self.due_wall_s(tick - 1))
        self.speed = speed
        self.start(start_s, tick)


@dataclass
class SpeedChange:
    """The clock changed speed at sim time t_s, and why."""

    t_s: float
    speed: float
    why: str

    def to_json(self) -> dict:
        return {"t_s": round(self.t_s, 4), "speed": round(self.speed, 3), "why": self.why}


@dataclass
class SpeedGovernor:
    """The realtime clock's speed over a run: fixed, or `auto` (measured, then only ever lowered)."""

    control_dt_s: float
    setting: float | str = 1.0  # [world] speed: a fraction of real time, or SPEED_AUTO
    drones: int = 0  # the scenario's count, for the admission line
    changes: list[SpeedChange] = field(default_factory=list)
    tick_cost_ms: float | None = None  # measured: auto's wall time of a tick paced by the answers
    admission: str = ""  # the start's one line when the machine cannot keep up ("" when it can)
    slipped_ticks: int = 0  # wall-paced ticks that started so late that the schedule slipped (RealtimePace.begin)

    def __post_init__(self) -> None:
        self.auto = self.setting == SPEED_AUTO
        self.speed = 1.0 if self.auto else float(self.setting)  # the speed flown now (auto: once measured)
        self.measure_ticks = max(1, round(MEASURE_S / self.control_dt_s))
        self.window_ticks = max(1, round(MISS_WINDOW_S / self.control_dt_s))
        self._tick_walls_s: list[float] = []
        self._missed = 0  # drone-ticks missed (and flown) since the window opened
        self._flown = 0
        self._window_from = 0  # the tick the miss window opened at
        self._wall_s = 0.0  # the wall time of the window's ticks

    def measuring(self, tick: int) -> bool:
        """Whether tick `tick` is paced by the answers (auto's first MEASURE_S) instead of the wall clock."""
        return self.auto and tick < self.measure_ticks

    def wire_speed(self, tick: int) -> float:
        """What the states of `tick` tell the agents (0: paced by the answers, no wall-clock budget)."""
        return 0.0 if self.measuring(tick) else self.speed

    def tick_done(self, tick: int, wall_s: float, flown: int, missed: int) -> str:
        """Tick `tick` took wall_s of wall time; of its `flown` drones, `missed` got no command in time.
        One line to tell when the speed changed or the machine does not keep up, else "" (`speed` is
        then the speed from the next tick on)."""
        if self.measuring(tick):
            self._tick_walls_s.append(wall_s)
            return self._measured(tick + 1) if tick == self.measure_ticks - 1 else ""
        self._flown += flown
        self._missed += missed
        self._wall_s += wall_s
        if tick + 1 - self._window_from < self.window_ticks:
            return ""
        flown_ticks, missed_ticks = self._flown, self._missed
        mean_wall_s = self._wall_s / (tick + 1 - self._window_from)
        self._window_from, self._flown, self._missed, self._wall_s = tick + 1, 0, 0, 0.0
        share = missed_ticks / flown_ticks if flown_ticks else 0.0
        if not self.auto:
            if tick + 1 != self.window_ticks:
                return ""  # said once, at the start
            period_s = self.control_dt_s / self.speed
            if share <= MISS_LIMIT and mean_wall_s <= period_s * (1.0 + MISS_LIMIT):
                return ""
            self.admission = self._cannot_keep_up(share, mean_wall_s)
            return self.admission
        if share <= MISS_LIMIT:
            return ""
        lowered = step_down(min(self.speed * (1.0 - share) / HEADROOM, self.speed - SPEED_STEP))
        if lowered >= self.speed:
            return ""  # already as slow as it goes
        return self._set(tick + 1, lowered, f"realtime: {100 * share:.0f} % of the flown drones' ticks missed over "
                                            f"{MISS_WINDOW_S:g} s at {self.speed:g}x: the clock slows to {lowered:g}x "
                                            "real time")

    def _measured(self, next_tick: int) -> str:
        """The end of auto's measuring: the speed the sustained tick cost leaves headroom for."""
        walls = np.asarray(self._tick_walls_s[len(self._tick_walls_s) // 2:])  # sustained: past the start-up
        cost_s = float(np.median(walls)) if len(walls) else self.control_dt_s
        self.tick_cost_ms = 1e3 * cost_s
        speed = step_down(self.control_dt_s / (cost_s * HEADROOM))
        period_ms = 1e3 * self.control_dt_s
        if speed < 1.0:
            self.admission = (f"this machine cannot fly {self.drones} drones at 1x real time: a tick costs "
                              f"{self.tick_cost_ms:.1f} ms of wall against a {period_ms:.1f} ms period; flying at "
                              f"{speed:g}x instead")
            return self._set(next_tick, speed, self.admission)
        return self._set(next_tick, speed, f"realtime speed auto: a tick costs {self.tick_cost_ms:.1f} ms of wall "
                                           f"against a {period_ms:.1f} ms period: flying at 1x real time")

    def _cannot_keep_up(self, share: float, mean_wall_s: float) -> str:
        """The admission line of a fixed speed the machine does not hold: its agents miss ticks, or the
        world's own ticks take longer than a period (it then slips its schedule, RealtimePace.begin)."""
        period_s = self.control_dt_s / self.speed
        answered = max(1.0 - share, 1e-3)
        cost_s = max(period_s / answered, mean_wall_s)  # each drone got a command in time once in 1/answered ticks
        self.tick_cost_ms = 1e3 * cost_s
        would = step_down(self.speed * period_s / (cost_s * HEADROOM))
        flown = self.speed * min(1.0, period_s / mean_wall_s) if mean_wall_s > 0 else self.speed
        return (f"this machine cannot fly {self.drones} drones at {self.speed:g}x real time: over the first "
                f"{MEASURE_S:g} s {100 * share:.0f} % of their ticks were missed and a tick took {1e3 * mean_wall_s:.0f} ms "
                f"of wall against a {1e3 * period_s:.1f} ms period (it flew {flown:.2g}x); flying on, the world "
                f"holding the drones whose agents fall behind (--speed auto would fly about {would:g}x)")

    def _set(self, next_tick: int, speed: float, why: str) -> str:
        self.speed = speed
        self._window_from, self._flown, self._missed, self._wall_s = next_tick, 0, 0, 0.0
        self.changes.append(SpeedChange(next_tick * self.control_dt_s, speed, why))
        return why

    def summary(self, sim_time_s: float, wall_time_s: float) -> dict:
        """The summary's `speed`: the setting, the speed at the end, the fraction of real time flown
        (sim over wall time, paced by the wall clock), the measured tick cost, the admission line, the
        ticks that slipped the schedule and the changes."""
        return {"setting": self.setting, "final": round(self.speed, 3),
                "flown": round(sim_time_s / wall_time_s, 3) if wall_time_s > 0 else None,
                "tick_cost_ms": None if self.tick_cost_ms is None else round(self.tick_cost_ms, 2),
                "admission": self.admission, "slipped_ticks": self.slipped_ticks,
                "changes": [c.to_json() for c in self.changes]}
