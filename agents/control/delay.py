"""Command delay: how late this drone's commands reach the world, and the state they will act on.

Over a slow link (or on a busy machine) the motor speeds computed from the state of tick t are only
flown from tick t + d on. An MPC that plans from x(t) then acts on a state it never planned for; with
the fast attitude dynamics of a small quadrotor one tick (20.8 ms) of such delay already leaves it
rocking, and more makes it fall. The cure is the usual one for networked control: predict the state
at the tick the command will be flown, from the measured state and the inputs already on their way,
plan from there, and send the whole planned input sequence so that the actuator end (the world) can
fly the planned inputs of an older command while a newer one is late or lost.
"""

from __future__ import annotations

import numpy as np

from swarm.core.command_buffer import MAX_DELAY_TICKS
from swarm.core.vehicle import N_INPUTS, N_STATES, LinearModel


class LatencyEstimator:
    """The command delay d [ticks] to plan for, and the lateness left over that the plan cannot undo.

    A lag is the world tick at which a command arrived minus the state tick it answers (0: in time for
    its own tick). The largest recent lag rather than a mean: planning a tick too far ahead costs a
    little prediction error, a tick too short costs a command that misses the tick it was planned for.
    But an agent that skips states (its machine is too busy to answer every tick) has lags that are
    jitter, not a delay of the link: predicting across the largest of them made every plan start from
    a wrong guess and, measured with 8 agents on 2 cores, put drones on the ground. It then plans
    ahead by the smallest recent lag only, the lateness every one of its recent commands had.

    What the planned lead does not cover (`late_ticks`: the largest recent lag beyond it, or the most
    states skipped in a row) is lateness the pilot must be careful about instead (agents.control.pilot:
    wider planes, a slower reference).
    """

    def __init__(self, window_ticks: int = 24, max_ticks: int = MAX_DELAY_TICKS):
        if window_ticks < 1 or max_ticks < 0:
            raise ValueError("window_ticks must be >= 1 and max_ticks >= 0")
        self.max_ticks = max_ticks
        self.window_ticks = window_ticks
        self._lags = np.zeros(window_ticks, dtype=np.int64)
        self._next = 0
        self._skips = np.zeros(window_ticks, dtype=np.int64)  # the states skipped before each answer
        self._busy_for = 0  # observations left before skipped states are forgotten

    def observe(self, lag_ticks: int, skipped_ticks: int = 0) -> None:
        """One reported lag (negative: no command arrived yet, ignored) and how many state ticks this
        agent skipped before the one it is answering."""
        if skipped_ticks > 0:
            self._busy_for = self.window_ticks
        elif self._busy_for:
            self._busy_for -= 1
        if lag_ticks >= 0:
            self._lags[self._next] = min(int(lag_ticks), self.max_ticks)
            self._skips[self._next] = min(max(int(skipped_ticks), 0), self.max_ticks)
            self._next = (self._next + 1) % len(self._lags)

    @property
    def busy(self) -> bool:
        """Whether this agent skipped states within the last window."""
        return self._busy_for > 0

    @property
    def ticks(self) -> int:
        """The lead to plan for."""
        return int(self._lags.min()) if self._busy_for else int(self._lags.max())

    @property
    def late_ticks(self) -> int:
        """How many ticks later than planned for a command of this agent may reach the world, or how
        many ticks in a row the world recently had to fly without a fresh one (skipped states), if more."""
        return max(int(self._lags.max()) - self.ticks, int(self._skips.max()))

class InputSchedule:
    """The deviation inputs this agent expects the world to fly at each coming tick.

    Every solve stores its whole planned input sequence from the tick it aims at; a newer solve
    overwrites the ticks it covers, which is the world's rule too (it flies the newest command that
    covers a tick). A tick nothing covers reads as zero deviation (hover thrust).
    """

    def __init__(self, capacity_ticks: int):
        self._inputs = np.zeros((capacity_ticks, N_INPUTS))
        self._ticks = np.full(capacity_ticks, -1, dtype=np.int64)
        self._offsets = np.arange(capacity_ticks)
        self._covered = np.empty(capacity_ticks, dtype=np.int64)  # scratch: the ticks one store covers

    def store(self, aim_tick: int, du_sequence: np.ndarray) -> None:
        """Called every control tick (the index arrays are kept, not rebuilt)."""
        count = min(len(du_sequence), len(self._ticks))
        covered = np.add(self._offsets[:count], aim_tick, out=self._covered[:count])
        rows = covered % len(self._ticks)
        self._inputs[rows] = du_sequence[:count]
        self._ticks[rows] = covered

    def at(self, tick: int) -> np.ndarray:
        """(4,) the input expected at `tick` (a view; zero if nothing covers it)."""
        row = tick % len(self._ticks)
        if self._ticks[row] != tick:
            self._inputs[row] = 0.0
        return self._inputs[row]


def predict_ahead(model: LinearModel, state: np.ndarray, schedule: InputSchedule, tick: int, ticks_ahead: int,
                  step_term: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
    """(ticks_ahead + 1, 12) states from the measured state at `tick` (row 0) to tick + ticks_ahead, with
    the scheduled inputs and the estimated per-step disturbance (B_d d) if given."""
    out = np.empty((ticks_ahead + 1, N_STATES)) if out is None else out[: ticks_ahead + 1]
    out[0] = state
    for k in range(ticks_ahead):
        out[k + 1] = model.a @ out[k] + model.b @ schedule.at(tick + k)
        if step_term is not None:
            out[k + 1] += step_term
    return out


class SolveBudget:
    """The wall-clock budget of a realtime agent's solve: a share of the control period at the clock's
    speed (a clock at half speed gives twice the wall time; paced by the answers, none at all).

    Tried and dropped: stretching it by this agent's wall time per CPU time (its slice of a machine with
    more agents than cores). Fewer solves ran out of time (16-81 against ~290 in a realtime swap16), but
    the longer solves made the commands later, the late agents more careful and slower, and the misses
    grew three- to sevenfold: one run of two did not arrive in 30 s.
    """

    def __init__(self, base_s: float | None):
        self.base_s = base_s  # None: no budget (the stepped clocks)
        self.speed = 1.0

    def set_speed(self, speed: float) -> None:
        """The world's clock runs at `speed` of real time (0: paced by the answers)."""
        self.speed = speed

    @property
    def limit_s(self) -> float | None:
        return None if self.base_s is None or self.speed <= 0.0 else self.base_s / self.speed
