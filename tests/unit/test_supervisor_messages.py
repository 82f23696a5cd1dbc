"""The supervisor's message handlers, fed packed and tagged messages directly (no bus, no processes)."""

from __future__ import annotations

import numpy as np

from swarm.core.choices import EventKind, StopReason
from swarm.core.scenario import circle_swap
from swarm.protocol import auth, wire
from swarm.services.supervisor import Supervisor
from swarm.shell.runtime import RunDir

KEY = b"k" * 32


def _supervisor(tmp_path) -> Supervisor:
    scenario = circle_swap(2)
    sup = Supervisor(scenario, RunDir(tmp_path), "r1", duration_s=10.0)
    sup._service_key = KEY  # what start() reads from the run directory
    return sup


def _states(tick: int) -> tuple[bytes, bytes]:
    n = 2
    msg = wire.DroneStates(tick=tick, sim_time_s=tick / 24, ids=np.arange(n, dtype=np.int32),
                           position_m=np.ones((n, 3)), quaternion_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
                           euler_rad=np.zeros((n, 3)), velocity_mps=np.zeros((n, 3)),
                           body_rates_radps=np.zeros((n, 3)), mode=np.zeros(n, dtype=np.int32))
    payload = msg.pack()
    return payload, auth.tags([b""] * n + [KEY], payload)  # the drones' rows, then the services'


def _world_stopped(tick: int) -> tuple[bytes, bytes]:
    payload = wire.Event(sim_time_s=tick / 24, tick=tick, kind=str(EventKind.WORLD_STOPPED), drone_id=-1,
                         text=f"world stopped at tick {tick}: duration").pack()
    return payload, auth.tag(KEY, payload)


def test_the_world_s_last_states_count_even_when_its_world_stopped_event_overtakes_them(tmp_path):
    """States and events travel on different keys: the event of a world that stopped after tick 95
    may come before that tick's states (a pipelined run's record came out 2 ticks short)."""
    sup = _supervisor(tmp_path)
    for tick in range(94):
        sup._on_states("states", *_states(tick))
    sup._on_event("events", *_world_stopped(96))
    assert sup.stop.is_set()
    for tick in (94, 95, 96):  # (96 was never published: a stray one is not taken)
        sup._on_states("states", *_states(tick))
    assert sup.metrics.last_tick == 95


def test_states_after_a_stop_of_the_supervisor_s_own_are_not_the_run_s(tmp_path):
    sup = _supervisor(tmp_path)
    sup._on_states("states", *_states(0))
    sup.finish(StopReason.INTERRUPTED)
    sup._on_event("events", *_world_stopped(3))  # the world stopping because it was told to
    sup._on_states("states", *_states(1))
    assert sup.metrics.last_tick == 0
