"""The world's router as a run configures it (swarm.shell.process.router_config): sessions that do not log
in are refused, and each role can send only what swarm.protocol.access allows it. Real zenoh sessions on
127.0.0.1; the router's own session stands in for the world (it is not checked, as the world is not)."""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from swarm.protocol import access, keys, wire
from swarm.protocol.bus import Bus, BusConfig, BusError, free_tcp_endpoint
from swarm.shell.process import login_config, router_config, write_agent_client
from swarm.shell.runtime import RunDir
from tests.helpers import wait_until

pytestmark = pytest.mark.timeout(90)


class Seen:
    def __init__(self) -> None:
        self.keys: list[str] = []
        self.lock = threading.Lock()

    def __call__(self, key: str, *_rest) -> None:
        with self.lock:
            self.keys.append(key)

    def has(self, key: str) -> bool:
        with self.lock:
            return key in self.keys


def put_until_seen(bus: Bus, key: str, seen: Seen, timeout_s: float = 5.0) -> None:
    """Put on `key` until `seen` has it (a put before the route is complete is lost): on one session's
    link what was put before has then arrived too, or never will."""
    wait_until(lambda: (bus.put(key, b"sentinel"), seen.has(key))[1], timeout_s, f"{key} through the router",
               poll_s=0.02)


@pytest.fixture
def run(tmp_path):
    run_id = f"acl{uuid.uuid4().hex[:8]}"
    rd = RunDir(tmp_path / run_id)
    endpoint = free_tcp_endpoint()
    with Bus(router_config(rd, run_id, [endpoint]), name="world") as world:
        seen = Seen()
        world.subscribe(keys.everything(run_id), seen)
        yield rd, run_id, endpoint, world, seen


def test_the_run_directory_holds_a_password_per_role_readable_by_the_owner_only(run):
    rd, *_ = run
    assert rd.bus_users_file.stat().st_mode & 0o777 == 0o600
    logins = {role: rd.bus_login(role) for role in access.ROLES}
    assert all(login is not None and login[0] == role for role, login in logins.items())
    assert len({password for _user, password in logins.values()}) == len(access.ROLES)
    assert rd.bus_login("world") is None


def test_a_session_without_the_run_s_login_is_refused(run):
    rd, _run_id, endpoint, *_ = run
    with pytest.raises(BusError):
        Bus(BusConfig.client(endpoint), name="anonymous")
    _user, password = rd.bus_login(access.AGENT)
    with pytest.raises(BusError):
        Bus(BusConfig.client(endpoint, user=access.SUPERVISOR, password=password), name="wrong-password")
    with pytest.raises(BusError):
        Bus(BusConfig.client(endpoint, user="world", password=password), name="no-such-user")
    with Bus(login_config(rd, access.AGENT, endpoint), name="agent") as agent:
        assert agent.connected_routers()


def test_an_agent_sends_what_an_agent_sends_and_nothing_else(run):
    rd, run_id, endpoint, world, seen = run
    world.queryable(keys.join(run_id), lambda _key, _payload: b"world")
    with Bus(login_config(rd, access.AGENT, endpoint), name="agent") as agent:
        received = Seen()
        agent.subscribe(keys.states(run_id), received)
        refused = [keys.control(run_id), keys.states(run_id), keys.agent_control(run_id, 3)]
        for key in refused:
            agent.put(key, b"x")
        for key in [keys.command(run_id, 3), keys.plan(run_id, 3), keys.path(run_id, 3), keys.events(run_id)]:
            put_until_seen(agent, key, seen)  # allowed, and after the refused ones on the same link
        assert [k for k in refused if seen.has(k)] == []
        put_until_seen(world, keys.states(run_id), received)  # an agent reads the run
        assert agent.query(keys.join(run_id), b"", timeout_s=2.0) == [b"world"]

        # an agent can neither answer as the planner nor pose as the world
        agent.queryable(keys.planner(run_id), lambda _key, _payload: b"forged path")
        token = agent.token(keys.alive(run_id, "world"))
        agent.token(keys.alive(run_id, "agent", 3))  # its own: declared after the forbidden ones
        alive = Seen()
        world.watch_alive(keys.alive_all(run_id), lambda key, is_alive: is_alive and alive(key))
        wait_until(lambda: alive.has(keys.alive(run_id, "agent", 3)), 5, "the agent's own token")
        assert not alive.has(keys.alive(run_id, "world")), "the world's own token is not watched here"
        assert world.query(keys.planner(run_id), b"", timeout_s=1.0) == []
        token.close()


def test_each_service_role_is_limited_to_its_part(run):
    rd, run_id, endpoint, world, seen = run
    with Bus(login_config(rd, access.PLANNER, endpoint), name="planner") as planner, \
            Bus(login_config(rd, access.RECORDER, endpoint), name="recorder") as recorder, \
            Bus(login_config(rd, access.SUPERVISOR, endpoint), name="supervisor") as supervisor, \
            Bus(login_config(rd, access.AGENT, endpoint), name="agent") as agent:
        planner.queryable(keys.planner(run_id), lambda _key, _payload: b"path")
        for role, bus in ((access.PLANNER, planner), (access.RECORDER, recorder)):
            bus.queryable(keys.health(run_id, role), lambda _key, _payload: b"healthy")
        watched = Seen()
        agent.watch_alive(keys.alive_all(run_id), lambda key, is_alive: is_alive and watched(key))
        planner.token(keys.alive(run_id, access.PLANNER))
        recorder.token(keys.alive(run_id, access.RECORDER))
        recorder.token(keys.alive(run_id, access.AGENT, 4))  # not the recorder's to declare
        wait_until(lambda: agent.query(keys.planner(run_id), b"", timeout_s=1.0) == [b"path"], 5, "the planner's answer")
        wait_until(lambda: watched.has(keys.alive(run_id, access.PLANNER)) and watched.has(keys.alive(run_id, access.RECORDER)),
                   5, "the services' tokens")
        assert not watched.has(keys.alive(run_id, access.AGENT, 4))
        for role, bus in ((access.PLANNER, planner), (access.RECORDER, recorder)):
            bus.put(keys.control(run_id), b"x")
            bus.put(keys.command(run_id, 1), b"x")
            # what each may send, after the refused ones on its link: when that has come, so has all before it
            wait_until(lambda role=role: world.query(keys.health(run_id, role), b"", timeout_s=1.0) == [b"healthy"],
                       5, f"the {role}'s health answer")
        assert not seen.has(keys.control(run_id)) and not seen.has(keys.command(run_id, 1))
        put_until_seen(supervisor, keys.control(run_id), seen)  # the supervisor controls its run


def test_the_agent_client_file_logs_in_as_an_agent(run):
    rd, run_id, endpoint, _world, seen = run
    path = write_agent_client(rd, endpoint)
    assert path.stat().st_mode & 0o777 == 0o600
    with Bus(BusConfig(mode="client", config_file=str(path)), name="outside") as outside:
        outside.put(keys.control(run_id), b"x")
        put_until_seen(outside, keys.command(run_id, 9), seen)
    assert not seen.has(keys.control(run_id))


def test_another_run_s_login_does_not_open_this_run(run, tmp_path):
    _rd, _run_id, endpoint, *_ = run
    other = RunDir(tmp_path / "other").create()
    with pytest.raises(BusError):
        Bus(login_config(other, access.AGENT, endpoint), name="other-run")


def test_a_tls_run_takes_its_own_clients_and_they_trust_only_its_router(tmp_path):
    run_id = f"tls{uuid.uuid4().hex[:8]}"
    rd = RunDir(tmp_path / run_id)
    endpoint = free_tcp_endpoint().replace("tcp/", "tls/")
    with Bus(router_config(rd, run_id, [endpoint]), name="world") as world:
        for name in ("ca.pem", "router.pem", "router.key"):
            assert (rd.tls_dir / name).stat().st_mode & 0o777 == 0o600
        seen = Seen()
        world.subscribe(keys.everything(run_id), seen)
        with Bus(login_config(rd, access.AGENT, endpoint), name="agent") as agent:
            put_until_seen(agent, keys.command(run_id, 1), seen)
        # the run's file for agents elsewhere embeds the authority: it is all another host needs
        client_file = write_agent_client(rd, endpoint)
        with Bus(BusConfig(mode="client", config_file=str(client_file)), name="elsewhere") as elsewhere:
            assert elsewhere.connected_routers()
        with pytest.raises(BusError):  # the right password, but no certificate authority: no TLS link
            user, password = rd.bus_login(access.AGENT)
            Bus(BusConfig.client(endpoint, user=user, password=password), name="no-ca")
        other = RunDir(tmp_path / "other")
        with Bus(router_config(other, "other", [free_tcp_endpoint().replace("tcp/", "tls/")]), name="other-world"):
            user, password = rd.bus_login(access.AGENT)
            with pytest.raises(BusError):  # another run's authority does not vouch for this router
                Bus(BusConfig.client(endpoint, user=user, password=password,
                                     tls_root_ca=str(other.tls_dir / "ca.pem")), name="wrong-ca")


def test_a_flood_from_one_session_is_cut_at_the_router_and_the_others_get_through(run):
    rd, run_id, endpoint, world, seen = run
    got: dict[str, int] = {}
    lock = threading.Lock()

    def count(key: str, payload: bytes) -> None:
        with lock:
            got[payload[:5].decode()] = got.get(payload[:5].decode(), 0) + 1

    world.subscribe(keys.all_commands(run_id), count)
    with Bus(login_config(rd, access.AGENT, endpoint), name="flooder") as flooder, \
            Bus(login_config(rd, access.AGENT, endpoint), name="agent") as agent:
        put_until_seen(flooder, keys.path(run_id, 0), seen)  # both routes complete
        put_until_seen(agent, keys.path(run_id, 1), seen)
        started = time.monotonic()
        for _ in range(20000):
            flooder.put(keys.command(run_id, 0), b"flood")
        flood_s = time.monotonic() - started
        # (the router's rate limit is timed at arrival: while it still delivers the flood, what arrives
        # comes in bursts; so the agent starts once the world has taken all of it)
        put_until_seen(flooder, keys.events(run_id), seen)
        last = [-1]

        def flood_taken() -> bool:
            with lock:
                now = got.get("flood", 0)
            done, last[0] = now == last[0], now
            return done

        wait_until(flood_taken, 10, "the world to take the flood", poll_s=0.2)
        for _ in range(50):  # a realtime agent's pace (24 Hz is 42 ms): a pace, not a wait
            agent.put(keys.command(run_id, 1), b"agent")
            time.sleep(0.02)
        wait_until(lambda: got.get("agent") == 50, 5, "every paced command")
        # a message larger than any the run sends is dropped on arrival, a large legit one is not
        flooder.put(keys.plan(run_id, 0), b"huge!" + bytes(wire.MAX_MESSAGE_BYTES))
        put_until_seen(flooder, keys.path(run_id, 2), seen)
        agent.put(keys.plan(run_id, 1), b"big!!" + bytes(500_000))
        wait_until(lambda: seen.has(keys.plan(run_id, 1)), 5, "the large legit plan")
    limit = access.INGRESS_RATE_PER_S["command"]
    with lock:
        assert 1 <= got.get("flood", 0) <= limit * flood_s + 2, (got, flood_s)
    assert not seen.has(keys.plan(run_id, 0))
