"""swarm.protocol.bus against real zenoh sessions on 127.0.0.1 (multicast scouting off).

One router per module listens on a free port; every test uses its own run id, so
tests never see each other's traffic. All waits are on conditions with deadlines.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable

import numpy as np
import pytest

from swarm.protocol import keys, wire
from swarm.protocol.bus import Bus, BusConfig, BusError, free_tcp_endpoint
from swarm.protocol.bus.config import RUNTIME_THREADS
from tests.helpers import REPO_ROOT, wait_until

pytestmark = pytest.mark.timeout(60)


# --------------------------------------------------------------------------- helpers


class Inbox:
    """Thread-safe collector usable as any bus callback; wait on conditions."""

    def __init__(self) -> None:
        self.items: list[tuple] = []
        self._cond = threading.Condition()

    def __call__(self, *item) -> None:
        with self._cond:
            self.items.append(item)
            self._cond.notify_all()

    def wait_for(self, predicate: Callable[[list[tuple]], bool], timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate(self.items):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    # Summarise (payloads can be kilobytes of binary).
                    tail = [tuple(x if not isinstance(x, bytes) else f"<{len(x)} bytes>"
                                  for x in item) for item in self.items[-5:]]
                    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; "
                                         f"{len(self.items)} items, last: {tail}")
                self._cond.wait(remaining)
            return list(self.items)


POLL_S = 0.005  # bus events take milliseconds: poll these conditions finely


PROBE = b"probe"


def prime(pub, inbox: Inbox) -> None:
    """Publish probes until one arrives: the subscription is then routed end to end.

    ``has_subscribers`` (declaration seen) comes first but does not guarantee that the
    route is in place, so it is only the cheap first step.
    """
    wait_until(lambda: pub.has_subscribers, 5.0, "subscriber declaration to propagate", poll_s=POLL_S)
    wait_until(lambda: pub.put(PROBE) or any(p == PROBE for _, p in inbox.items), 5.0,
               "a probe to get through", poll_s=0.01)


def make_states(tick: int, n: int = 16) -> wire.DroneStates:
    return wire.DroneStates(
        tick=tick,
        sim_time_s=tick / 240.0,
        ids=np.arange(n),
        position_m=np.full((n, 3), float(tick)),
        quaternion_xyzw=np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)),
        euler_rad=np.zeros((n, 3)),
        velocity_mps=np.zeros((n, 3)),
        body_rates_radps=np.zeros((n, 3)),
        mode=np.zeros(n, dtype=int),
    )


@pytest.fixture(scope="module")
def router_endpoint():
    endpoint = free_tcp_endpoint()
    with Bus(BusConfig.router(endpoint), name="router"):
        yield endpoint


@pytest.fixture
def run_id() -> str:
    return f"t{uuid.uuid4().hex[:12]}"


@pytest.fixture
def open_bus(router_endpoint):
    """Factory opening sessions attached to the module router; all closed at teardown."""
    opened: list[Bus] = []

    def factory(mode: str = "client", name: str = "bus") -> Bus:
        if mode == "client":
            config = BusConfig.client(router_endpoint)
        else:
            config = BusConfig.peer(connect=[router_endpoint])
        bus = Bus(config, name=name)
        opened.append(bus)
        return bus

    yield factory
    for bus in opened:
        bus.close()


# --------------------------------------------------------------------------- config (no I/O)


def test_config_validation_and_translation():
    with pytest.raises(ValueError):
        BusConfig(mode="broker", connect=["tcp/127.0.0.1:1"])
    with pytest.raises(ValueError):
        BusConfig.router([])
    with pytest.raises(ValueError):
        BusConfig.client([])
    with pytest.raises(ValueError):
        BusConfig(mode="client", connect=["tcp/127.0.0.1:1"], listen=["tcp/127.0.0.1:2"])
    with pytest.raises(ValueError):
        BusConfig.client(["localhost:7447"])  # protocol missing
    cfg = BusConfig.client(["tcp/127.0.0.1:7447"])
    assert cfg.connect == ("tcp/127.0.0.1:7447",)
    zcfg = cfg.to_zenoh()
    assert zcfg.get_json("scouting/multicast/enabled") == "false"
    assert zcfg.get_json("mode") == '"client"'
    peer = BusConfig.peer(connect="tcp/127.0.0.1:7447").to_zenoh()
    assert peer.get_json("scouting/gossip/enabled") == "true"
    assert "127.0.0.1" in peer.get_json("listen/endpoints")  # loopback, not [::]
    assert free_tcp_endpoint().startswith("tcp/127.0.0.1:")


def test_client_without_router_fails_fast():
    started = time.monotonic()
    with pytest.raises(BusError):
        Bus(BusConfig.client(free_tcp_endpoint()))
    assert time.monotonic() - started < 2.0


# --------------------------------------------------------------------------- pub/sub


@pytest.mark.parametrize("mode", ["client", "peer"])
def test_pub_sub_delivers_in_order(open_bus, run_id, mode):
    world, agent = open_bus(mode, "world"), open_bus(mode, "agent")
    inbox = Inbox()
    agent.subscribe(keys.states(run_id), inbox)
    # A 200-message burst (0.5 MB in a few ms) can overflow zenoh's transmit queue
    # under CPU load; with the default DROP policy a run of samples is then lost.
    # BLOCK makes the burst lossless, which is what this test checks.
    pub = world.publisher(keys.states(run_id), block_when_congested=True)
    assert world.publisher(keys.states(run_id), block_when_congested=True) is pub  # reused
    assert world.publisher(keys.states(run_id)) is not pub  # other options: other publisher
    if mode == "peer":
        # Peers exchange data over direct links that gossip sets up after open;
        # samples sent while the route changes over can be lost.
        wait_until(lambda: agent.zid in world.connected_peers()
                   and world.zid in agent.connected_peers(), 5.0, "a direct peer link", poll_s=POLL_S)
    else:
        assert world.connected_peers() == [] and len(world.connected_routers()) == 1
    prime(pub, inbox)

    count = 200
    for tick in range(count):
        pub.put(make_states(tick).pack())
    items = inbox.wait_for(lambda xs: sum(p != PROBE for _, p in xs) >= count, 5.0,
                           f"{count} samples")
    items = [(key, payload) for key, payload in items if payload != PROBE]
    assert all(key == keys.states(run_id) for key, _ in items)
    ticks = [wire.DroneStates.unpack(payload).tick for _, payload in items]
    assert ticks == list(range(count))
    last = wire.decode(items[-1][1])
    assert last == make_states(count - 1)


def test_wildcard_subscription_and_agent_keys(open_bus, run_id):
    recorder, agent = open_bus(name="recorder"), open_bus(name="agent")
    plans, everything, other_run = Inbox(), Inbox(), Inbox()
    recorder.subscribe(keys.all_plans(run_id), plans)
    recorder.subscribe(keys.everything(run_id), everything)
    recorder.subscribe(keys.everything(run_id + "x"), other_run)
    pub_plan = agent.publisher(keys.plan(run_id, 3))
    pub_cmd = agent.publisher(keys.command(run_id, 3), express=True, priority="real_time")
    prime(pub_plan, plans)
    prime(pub_cmd, everything)
    command = wire.MotorCommand(drone_id=3, tick=1, rpm=[1.0, 2.0, 3.0, 4.0], seq=1)
    pub_cmd.put(command.pack())
    pub_plan.put(b"not a plan")  # the bus carries bytes; validation is the receiver's job

    def real(items):
        return [(key, payload) for key, payload in items if payload != PROBE]

    plans.wait_for(lambda xs: len(real(xs)) == 1, 5.0, "one plan")
    everything.wait_for(lambda xs: len(real(xs)) == 2, 5.0, "plan and command")
    assert real(plans.items) == [(keys.plan(run_id, 3), b"not a plan")]
    assert keys.parse_agent_key(real(plans.items)[0][0]) == 3
    received = dict(real(everything.items))
    assert set(received) == {keys.plan(run_id, 3), keys.command(run_id, 3)}
    assert wire.MotorCommand.unpack(received[keys.command(run_id, 3)]) == command
    assert other_run.items == []


def test_an_attachment_travels_with_its_sample_and_plain_subscribers_do_not_see_it(open_bus, run_id):
    world, agent = open_bus(name="world"), open_bus(name="agent")
    attached, plain = Inbox(), Inbox()
    world.subscribe_attached(keys.command(run_id, 3), attached)
    world.subscribe(keys.command(run_id, 3), plain)
    pub = agent.publisher(keys.command(run_id, 3))
    prime(pub, plain)
    pub.put(b"tagged", attachment=b"0123456789abcdef")
    pub.put(b"untagged")
    agent.put(keys.command(run_id, 3), b"one-off", attachment=b"t2")
    attached.wait_for(lambda xs: len([x for x in xs if x[1] != PROBE]) == 3, 5.0, "three samples")
    assert [x for x in attached.items if x[1] != PROBE] == [
        (keys.command(run_id, 3), b"tagged", b"0123456789abcdef"), (keys.command(run_id, 3), b"untagged", None),
        (keys.command(run_id, 3), b"one-off", b"t2")]
    plain.wait_for(lambda xs: len([x for x in xs if x[1] != PROBE]) == 3, 5.0, "three samples")
    assert all(len(x) == 2 for x in plain.items)


def test_raising_callback_does_not_stop_deliveries(open_bus, run_id, caplog):
    sender, receiver = open_bus(name="sender"), open_bus(name="receiver")
    good = Inbox()

    def flaky(key: str, payload: bytes) -> None:
        if payload == PROBE:
            good(key, payload)
            return
        value = int(payload)
        if value % 2:
            raise ValueError(f"odd {value}")
        if value == 4:
            raise KeyError("four")
        good(key, value)

    key = keys.events(run_id)
    receiver.subscribe(key, flaky)
    pub = sender.publisher(key)
    prime(pub, good)
    with caplog.at_level(logging.ERROR, logger="swarm.protocol.bus"):
        for i in range(20):
            pub.put(str(i).encode())
        evens = [0, 2, 6, 8, 10, 12, 14, 16, 18]  # 4 raises KeyError
        good.wait_for(lambda xs: [v for _, v in xs if v != PROBE] == evens, 5.0, "evens")
        wait_until(lambda: receiver.callback_error_count == 11, 5.0, "11 counted errors", poll_s=POLL_S)
    assert receiver.callback_errors == {f"{key}: ValueError": 10, f"{key}: KeyError": 1}
    logged = [r for r in caplog.records if r.name == "swarm.protocol.bus" and r.levelno == logging.ERROR]
    assert len(logged) == 2  # once per exception type, not once per failure
    assert any("ValueError" in r.getMessage() and "odd 1" in r.getMessage() for r in logged)


# --------------------------------------------------------------------------- query/reply


def test_queryable_answers(open_bus, run_id):
    world, agent = open_bus(name="world"), open_bus(name="agent")
    seen = Inbox()

    def on_join(key: str, payload: bytes) -> bytes:
        request = wire.JoinRequest.unpack(payload)
        seen(key, request.drone_id)
        return wire.JoinReply(
            ok=True, reason="", run_id=run_id, physics_hz=240.0, control_hz=48.0,
            clock="lockstep", tick=request.drone_id * 10,
        ).pack()

    world.queryable(keys.join(run_id), on_join)
    request = wire.JoinRequest(drone_id=5, start_m=[0, 0, 0], goal_m=[1, 1, 1], pid=os.getpid(),
                               host="localhost")
    # The queryable's declaration propagates asynchronously: ask until it answers.
    replies = wait_until(lambda: agent.query(keys.join(run_id), request.pack(), 0.5), 5.0,
                         "a join reply", poll_s=POLL_S)
    assert len(replies) == 1
    reply = wire.JoinReply.unpack(replies[0])
    assert reply.ok and reply.run_id == run_id and reply.tick == 50
    assert seen.items[-1] == (keys.join(run_id), 5)
    one = wire.JoinReply.unpack(agent.query_one(keys.join(run_id), request.pack(), 1.0))
    assert one == reply


def test_query_without_queryable_times_out_cleanly(open_bus, run_id):
    agent = open_bus(name="agent")
    started = time.monotonic()
    assert agent.query(keys.planner(run_id), b"x", timeout_s=0.3) == []
    with pytest.raises(TimeoutError):
        agent.query_one(keys.planner(run_id), b"x", timeout_s=0.3)
    assert time.monotonic() - started < 2.0


def test_slow_queryable_hits_the_timeout(open_bus, run_id):
    planner, agent = open_bus(name="planner"), open_bus(name="agent")
    release = threading.Event()

    def handler(key: str, payload: bytes) -> bytes:
        if payload == b"slow":
            release.wait(5.0)  # hold the query well past the querier's timeout
            return b"late"
        return b"pong"

    planner.queryable(keys.planner(run_id), handler)
    try:
        wait_until(lambda: agent.query(keys.planner(run_id), b"ping", 0.5) == [b"pong"], 5.0,
                   "the queryable to be reachable", poll_s=POLL_S)
        started = time.monotonic()
        with pytest.raises(TimeoutError):
            agent.query_one(keys.planner(run_id), b"slow", timeout_s=0.3)
        elapsed = time.monotonic() - started
        assert 0.25 < elapsed < 2.0, elapsed
    finally:
        release.set()


def test_raising_queryable_sends_error_reply_fast(open_bus, run_id):
    planner, agent = open_bus(name="planner"), open_bus(name="agent")

    def broken(key: str, payload: bytes) -> bytes:
        raise RuntimeError("planner bug")

    planner.queryable(keys.planner(run_id), broken)
    wait_until(lambda: agent.query(keys.planner(run_id), b"x", 0.5) == []
               and planner.callback_error_count > 0, 5.0, "the handler to be invoked", poll_s=POLL_S)
    started = time.monotonic()
    assert agent.query(keys.planner(run_id), b"x", timeout_s=5.0) == []
    assert time.monotonic() - started < 1.0  # the error reply finalizes the query early
    wait_until(lambda: planner.callback_errors.get(f"{keys.planner(run_id)}: RuntimeError", 0)
               >= 2, 5.0, "two counted handler errors", poll_s=POLL_S)


# --------------------------------------------------------------------------- liveliness


def test_liveliness_token_seen_and_lost_on_close(open_bus, run_id):
    watcher, agent = open_bus(name="watcher"), open_bus(name="agent")
    changes = Inbox()
    watcher.watch_alive(keys.alive_all(run_id), changes)
    key1, key2 = keys.alive(run_id, "agent", 1), keys.alive(run_id, "planner")
    token1 = agent.token(key1)
    agent.token(key2)
    changes.wait_for(lambda xs: {(key1, True), (key2, True)} <= set(xs), 5.0, "both tokens")
    assert watcher.alive_keys(keys.alive_all(run_id)) == sorted([key1, key2])
    assert keys.parse_alive(key1) == ("agent", 1)

    # A watcher declared later is told about existing tokens (history).
    late, agents_only = Inbox(), Inbox()
    late_bus = open_bus(name="late")
    late_bus.watch_alive(keys.alive(run_id, "agent", 1), late)
    late_bus.watch_alive(keys.alive_role(run_id, "agent"), agents_only)
    late.wait_for(lambda xs: (key1, True) in xs, 5.0, "history of token 1")
    agents_only.wait_for(lambda xs: (key1, True) in xs, 5.0, "history of agent tokens")
    assert late_bus.alive_keys(keys.alive_role(run_id, "agent")) == [key1]

    token1.close()  # explicit undeclare while the session lives on
    changes.wait_for(lambda xs: (key1, False) in xs, 5.0, "token 1 undeclared")
    assert (key2, False) not in changes.items
    agents_only.wait_for(lambda xs: (key1, False) in xs, 5.0, "token 1 gone for role watch")
    assert all(key == key1 for key, _ in agents_only.items)  # planner token never matched

    agent.close()  # closing the session drops its remaining tokens
    changes.wait_for(lambda xs: (key2, False) in xs, 5.0, "token 2 lost with its session")
    wait_until(lambda: watcher.alive_keys(keys.alive_all(run_id)) == [], 5.0, "no tokens", poll_s=POLL_S)


_CHILD = r"""
import sys
from swarm.protocol.bus import Bus, BusConfig
bus = Bus(BusConfig.client(sys.argv[1]), name="child")
bus.token(sys.argv[2])
print("ready", flush=True)
sys.stdin.read()  # block until killed
"""


@pytest.mark.slow  # a child process holds the token
def test_sigkilled_process_token_vanishes(open_bus, run_id, router_endpoint):
    watcher = open_bus(name="watcher")
    changes = Inbox()
    key = keys.alive(run_id, "agent", 7)
    watcher.watch_alive(keys.alive_all(run_id), changes)
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, router_endpoint, key],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env, cwd=REPO_ROOT,
    )
    try:
        changes.wait_for(lambda xs: (key, True) in xs, 15.0, "the child's token")
        started = time.monotonic()
        os.kill(child.pid, signal.SIGKILL)
        changes.wait_for(lambda xs: (key, False) in xs, 10.0, "the token to vanish")
        elapsed = time.monotonic() - started
    finally:
        if child.poll() is None:
            child.kill()
        child.wait(10.0)
        child.stdin.close()
        child.stdout.close()
    print(f"token of SIGKILLed process vanished after {elapsed * 1000:.1f} ms")
    assert elapsed < 2.0, f"token vanished only after {elapsed:.3f} s"
    assert child.returncode == -signal.SIGKILL


# --------------------------------------------------------------------------- lifecycle


def test_close_is_idempotent_and_final(open_bus, run_id):
    bus = open_bus(name="bus")
    pub = bus.publisher(keys.events(run_id))
    sub = bus.subscribe(keys.events(run_id), Inbox())
    token = bus.token(keys.alive(run_id, "world"))
    sub.close()
    sub.close()
    assert sub.closed and not token.closed
    bus.close()
    bus.close()
    assert bus.closed and pub.closed and token.closed
    with pytest.raises(BusError):
        pub.put(b"x")
    with pytest.raises(BusError):
        bus.subscribe(keys.events(run_id), Inbox())
    with pytest.raises(BusError):
        bus.query(keys.planner(run_id), b"", 0.1)


_THREADS_CHILD = r"""
import os, sys, time
from swarm.protocol.bus import Bus, BusConfig
bus = Bus(BusConfig.client(sys.argv[1]), name="child")
bus.subscribe("swarm/threads-probe/**", lambda *_: None)
time.sleep(0.5)
names = sorted(open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
print(os.environ.get("ZENOH_RUNTIME", ""), "|", " ".join(names), flush=True)
bus.close()
"""


@pytest.mark.slow  # a child process, for a runtime of its own
@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="thread names come from /proc")
@pytest.mark.parametrize("user_runtime", [None, "(app: (worker_threads: 2))"])
def test_a_session_hands_zenoh_s_receive_tasks_to_its_application_worker_unless_the_user_says(
        router_endpoint, user_runtime):
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("ZENOH_RUNTIME", None)
    if user_runtime is not None:
        env["ZENOH_RUNTIME"] = user_runtime
    out = subprocess.run([sys.executable, "-c", _THREADS_CHILD, router_endpoint], env=env, cwd=REPO_ROOT,
                         capture_output=True, text=True, timeout=30)
    runtime, _, threads = out.stdout.strip().partition(" | ")
    assert out.returncode == 0, out.stderr[-2000:]
    if user_runtime is None:
        assert runtime == RUNTIME_THREADS
        assert "app-0" in threads.split() and not any(name.startswith("rx-") for name in threads.split()), threads
    else:  # the user's own setting is kept: zenoh's receive workers run as it says
        assert runtime == user_runtime and any(name.startswith("rx-") for name in threads.split()), threads
