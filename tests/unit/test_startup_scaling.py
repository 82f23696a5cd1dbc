"""Start-up that scales with the swarm: the join timeout's rule and its failure line, the states queue
sized for the run's drones, and the bench's drone cap (pure parts; no processes)."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from swarm.core.choices import EventKind, ExitCode, StopReason
from swarm.core.scenario import circle_swap
from swarm.protocol import auth, wire
from swarm.protocol.bus import BATCH_BYTES, MAX_QUEUE_BATCHES, BusConfig
from swarm.services.supervisor import (
    JOIN_BASE_S,
    JOIN_TIMEOUT_ENV,
    Child,
    Supervisor,
    join_failure,
    join_timeout_rule_s,
)
from swarm.shell.process import STATES_QUEUE_MIN_BATCHES, states_message_bytes, states_queue_batches
from swarm.shell.runtime import RunDir, UsageError
from world.node import WorldNode

STAGES = 21  # the default horizon's prediction (20 steps and the start)


def _world_states(n: int, stages: int, rng: np.random.Generator) -> bytes:
    """A states message as the world packs one, with random values."""
    return wire.DroneStates.pack_fields(
        tick=int(rng.integers(1 << 30)), sim_time_s=float(rng.random() * 1e4), ids=rng.permutation(n).astype(np.int32),
        position_m=rng.random((n, 3)), quaternion_xyzw=rng.random((n, 4)), euler_rad=rng.random((n, 3)),
        velocity_mps=rng.random((n, 3)), body_rates_radps=rng.random((n, 3)), mode=np.zeros(n, np.int32),
        trajectories_m=rng.random((n, stages, 3)), trajectory_tick=np.full(n, -1, np.int32),
        command_lag_ticks=np.zeros(n, np.int32), rpm_flown=rng.random((n, 4)), setpoints_flown=rng.random((n, 4)))


@pytest.mark.parametrize("n", [1, 16, 64, 128])
def test_the_states_message_size_is_that_of_what_the_world_sends_whatever_the_values(n):
    rng = np.random.default_rng(n)
    sent = len(_world_states(n, STAGES, rng)) + (n + 1) * auth.TAG_BYTES  # and a tag per drone, and the services'
    assert abs(states_message_bytes(n, STAGES) - sent) <= 16  # (the tick and time's own encodings vary)


def test_at_128_drones_a_states_message_is_more_than_one_batch():
    assert states_message_bytes(16, STAGES) < BATCH_BYTES < states_message_bytes(128, STAGES)
    assert 85_000 < states_message_bytes(128, STAGES) < 100_000


def test_the_states_queue_holds_a_second_of_states_within_zenoh_s_range():
    # a small swarm keeps the 4 batches runs always had; it grows with the drones up to zenoh's 16
    assert states_queue_batches(1, 24, STAGES) == states_queue_batches(4, 24, STAGES) == STATES_QUEUE_MIN_BATCHES
    assert states_queue_batches(16, 24, STAGES) == 5  # 24 messages of 12 KB
    assert states_queue_batches(32, 24, STAGES) == 9
    assert states_queue_batches(64, 24, STAGES) == states_queue_batches(128, 24, STAGES) == MAX_QUEUE_BATCHES
    counts = [states_queue_batches(n, hz, stages) for n in (1, 8, 16, 32, 128, 1024) for hz in (1, 24, 48, 500)
              for stages in (2, 21, 401)]
    assert all(STATES_QUEUE_MIN_BATCHES <= c <= MAX_QUEUE_BATCHES for c in counts)
    assert states_queue_batches(16, 48, STAGES) > states_queue_batches(16, 24, STAGES)  # faster: more per second


def test_the_bus_config_refuses_a_real_time_queue_zenoh_does_not_allow():
    BusConfig.router("tcp/127.0.0.1:7447", realtime_queue_batches=MAX_QUEUE_BATCHES)
    for batches in (0, MAX_QUEUE_BATCHES + 1):
        with pytest.raises(ValueError, match="realtime_queue_batches"):
            BusConfig.router("tcp/127.0.0.1:7447", realtime_queue_batches=batches)


def test_the_join_timeout_grows_with_the_agents_per_core():
    assert join_timeout_rule_s(0, 2) == JOIN_BASE_S
    assert join_timeout_rule_s(128, 2) > join_timeout_rule_s(32, 2) > join_timeout_rule_s(4, 2) >= JOIN_BASE_S
    assert join_timeout_rule_s(128, 4) < join_timeout_rule_s(128, 2)
    # 128 agents on 2 cores take ~0.6 s of CPU each to start: ~40 s; the rule allows several times that
    assert join_timeout_rule_s(128, 2) > 4 * 128 * 0.6 / 2


def test_the_join_failure_is_one_line_with_the_counts_and_what_to_do():
    line = join_failure(ready=97, connected=120, expected=128, waited_s=252.4)
    assert "\n" not in line
    assert line.startswith("only 97 of 128 agents joined within 252.4 s (120 had connected)")
    assert f"{JOIN_TIMEOUT_ENV}=SECONDS" in line and "fewer drones" in line


def _supervisor(tmp_path, **kwargs) -> Supervisor:
    return Supervisor(circle_swap(3), RunDir(tmp_path), "r1", duration_s=10.0, **kwargs)


def _ready(drone_id: int) -> bytes:
    return wire.Event(sim_time_s=0.0, tick=0, kind=EventKind.READY, drone_id=drone_id, text="ready").pack()


def test_the_run_fails_to_start_with_the_join_counts_when_the_agents_take_too_long(tmp_path):
    sup = _supervisor(tmp_path, join_timeout_s=0.0)
    sup._on_event("events", _ready(1))
    sup._on_event("events", _ready(7))  # not one of the scenario's: not counted
    sup._check_join()
    assert sup.stop_reason is StopReason.STARTUP_FAILED
    assert sup.failure_reason.startswith("only 1 of 3 agents joined within 0.0 s (0 had connected)")


def test_an_agent_that_exited_before_it_joined_fails_the_start_at_once(tmp_path):
    sup = _supervisor(tmp_path, join_timeout_s=3600.0)
    for drone_id, code in ((0, None), (1, 1)):  # agent 0 is still starting; agent 1 crashed
        sup.children.append(Child(f"agent-{drone_id}", SimpleNamespace(poll=lambda code=code: code),
                                  tmp_path / f"agent-{drone_id}.log", drone_id=drone_id))
    sup._check_join()
    assert sup.stop_reason is StopReason.STARTUP_FAILED
    assert sup.failure_reason == f"agent-1 exited before time started (exit status 1); see {tmp_path / 'agent-1.log'}"


def test_no_join_failure_before_the_timeout_nor_once_time_started(tmp_path):
    sup = _supervisor(tmp_path, join_timeout_s=3600.0)
    sup._check_join()
    assert sup.stop_reason is None
    late = _supervisor(tmp_path, join_timeout_s=0.0)
    late._first_states = (0.0, 0.0)  # the world's first tick came
    late._check_join()
    assert late.stop_reason is None and late.failure_reason == ""


def test_the_join_timeout_comes_from_the_rule_or_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv(JOIN_TIMEOUT_ENV, raising=False)
    assert _supervisor(tmp_path).join_timeout_s >= JOIN_BASE_S
    monkeypatch.setenv(JOIN_TIMEOUT_ENV, "12.5")
    assert _supervisor(tmp_path).join_timeout_s == 12.5
    assert _supervisor(tmp_path, join_timeout_s=3.0).join_timeout_s == 3.0
    for bad in ("soon", "0", "-1", "nan"):
        monkeypatch.setenv(JOIN_TIMEOUT_ENV, bad)
        with pytest.raises(UsageError, match=JOIN_TIMEOUT_ENV) as err:
            _supervisor(tmp_path)
        assert "\n" not in str(err.value)


def test_bench_swarm_takes_128_drones_and_says_why_not_129(monkeypatch, capsys):
    from swarm.analysis import bench_swarm
    from swarm.cli import parser

    flown = []
    monkeypatch.setattr(bench_swarm, "run", lambda counts, *args, **kwargs: flown.append(counts) or {"results": []})
    assert parser.main(["bench", "swarm", "--drones", "1,128", "--json"]) == 0
    assert flown == [[1, 128]]
    capsys.readouterr()
    assert parser.main(["bench", "swarm", "--drones", "4,129"]) == ExitCode.USAGE
    err = capsys.readouterr().err.strip()
    assert err == "swarm bench swarm: --drones: counts must be 1..128, got '4,129'"


class _Arbiter:
    def __init__(self, ready: int):
        self.ready = ready

    def ready_count(self) -> int:
        return self.ready


def _waiting_world(ready: int, wait_for: int, join_timeout_s: float | None, stopped: bool = False):
    """What WorldNode._wait_for_agents reads of its world, without a bus or PyBullet."""
    lock = threading.Lock()
    stop = threading.Event()
    if stopped:
        stop.set()
    return SimpleNamespace(lock=lock, commands_changed=threading.Condition(lock), stop=stop, arbiter=_Arbiter(ready),
                           wait_for=wait_for, join_timeout_s=join_timeout_s, stop_reason="", failed_to_start=False)


def test_the_world_starts_time_only_with_every_agent_and_else_fails_to_start():
    everyone = _waiting_world(ready=3, wait_for=3, join_timeout_s=None)
    assert WorldNode._wait_for_agents(everyone) is True and not everyone.failed_to_start
    partial = _waiting_world(ready=2, wait_for=3, join_timeout_s=0.1)
    assert WorldNode._wait_for_agents(partial) is False  # never a partial swarm
    assert partial.failed_to_start and partial.stop_reason == StopReason.STARTUP_FAILED
    told = _waiting_world(ready=2, wait_for=3, join_timeout_s=None, stopped=True)  # `swarm up` gave up first
    assert WorldNode._wait_for_agents(told) is False and not told.failed_to_start
