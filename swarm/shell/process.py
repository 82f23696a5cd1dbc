"""What every process main of a run does, in one place: its common flags, logging, registering in
the run directory, a stop on SIGTERM/SIGINT or the supervisor's `shutdown`, its liveliness token and
an optional cProfile of its loop (SWARM_PROFILE_DIR)."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from swarm.core.choices import ControlCommand
from swarm.protocol import access, auth, keys, wire
from swarm.protocol.bus import BATCH_BYTES, MAX_QUEUE_BATCHES, Bus, BusConfig
from swarm.shell.runtime import OncePerKind, RunDir, process_name, setup_logging, stop_on_signals

PROFILE_DIR_ENV = "SWARM_PROFILE_DIR"

# How long either end of an agent's link waits for the other before it drops the link (and with it the
# liveliness tokens: the world would take the agent as lost, the agent the world). Longer than
# zenoh's 10 s default, on the agent's side and the router's: a stopped or starved agent is judged by
# the world's own rule (held after 0.4 s of silence, given back when it answers again), and a hung
# world by the agent's (no states for 3 s), not by a lease that ran out. A killed process's link
# closes at once.
AGENT_LEASE_S = 30.0

# The world's states go out at real_time priority and are dropped, not waited for, on a link whose
# queue is full: a stopped agent's link fills and would otherwise hold up the world for everyone.
# Each link's queue holds about STATES_QUEUE_S of the run's states (states_queue_batches) for a link
# that is only slow, and no more: what waits there is stale by the time a stopped agent reads it. A
# put waits at most STATES_DROP_WAIT_US for a full one.
STATES_QUEUE_S = 1.0
# never fewer than the 4 batches every run had before the queue grew with the swarm (zenoh's default is 2)
STATES_QUEUE_MIN_BATCHES = 4
STATES_DROP_WAIT_US = 200


def states_message_bytes(n_drones: int, trajectory_stages: int) -> int:
    """The size of one states message of n_drones as the world sends it: every field it fills (each
    drone's relayed prediction of trajectory_stages points among them), and its attachment of one
    tag per drone plus the services' one. Measured by packing one, so it follows the wire layout."""
    zeros = lambda *shape: np.zeros(shape)  # noqa: E731
    ids = np.arange(n_drones, dtype=np.int32)
    payload = wire.DroneStates.pack_fields(
        tick=0, sim_time_s=0.0, ids=ids, position_m=zeros(n_drones, 3), quaternion_xyzw=zeros(n_drones, 4),
        euler_rad=zeros(n_drones, 3), velocity_mps=zeros(n_drones, 3), body_rates_radps=zeros(n_drones, 3),
        mode=np.zeros_like(ids), trajectories_m=zeros(n_drones, trajectory_stages, 3), trajectory_tick=ids,
        command_lag_ticks=ids, rpm_flown=zeros(n_drones, 4), setpoints_flown=zeros(n_drones, 4))
    return len(payload) + (n_drones + 1) * auth.TAG_BYTES


def states_queue_batches(n_drones: int, control_hz: float, trajectory_stages: int) -> int:
    """Batches of each link's real_time queue (router_config): STATES_QUEUE_S of states of n_drones at
    control_hz, within STATES_QUEUE_MIN_BATCHES and zenoh's MAX_QUEUE_BATCHES. A message larger than a
    batch is split over several: at 128 drones one is ~92 KB, and the cap holds 8 to 11 of them (under
    half a second at 24 Hz)."""
    queued_bytes = STATES_QUEUE_S * control_hz * states_message_bytes(n_drones, trajectory_stages)
    return min(MAX_QUEUE_BATCHES, max(STATES_QUEUE_MIN_BATCHES, math.ceil(queued_bytes / BATCH_BYTES)))


def service_parser(prog: str, *, hosts_router: bool = False) -> argparse.ArgumentParser:
    """--run-dir, --run-id and --connect (or --listen for the process that hosts the router)."""
    parser = argparse.ArgumentParser(prog=prog)
    parser.add_argument("--run-dir", required=True)
    parser.add_argument("--run-id", required=True)
    if hosts_router:
        parser.add_argument("--listen", default="tcp/127.0.0.1:7447")
    else:
        parser.add_argument("--connect", required=True)
    return parser


def control_handler(key_of: Callable[[], bytes | None], whose_tag: str, rejected: OncePerKind,
                    on_shutdown: Callable[[wire.Control], None]):
    """The one handler of a control key (every process has one): a `shutdown` tagged with key_of()'s key
    (swarm.protocol.auth) calls on_shutdown with it; an untagged message is counted as forged, another
    command as out of range. key_of is asked each time: an agent's key comes with its join."""

    def on_control(_key: str, payload: bytes, attachment: bytes | None = None) -> None:
        msg = rejected.unpack(wire.Control, payload)
        if msg is None:
            return
        if not auth.verify(key_of(), payload, attachment):
            rejected("forged", f"control {msg.command!r} without {whose_tag}")
            return
        if msg.command != ControlCommand.SHUTDOWN:
            rejected("range", f"unknown control command {msg.command!r}")
            return
        on_shutdown(msg)

    return on_control


@dataclass
class ProcessShell:
    """One process of a run: its name, run directory and stop event (set by signals or `shutdown`)."""

    role: str
    run_dir: RunDir
    run_id: str
    drone_id: int | None = None
    stop: threading.Event = field(default_factory=threading.Event)
    log: logging.Logger = field(init=False)

    def __post_init__(self) -> None:
        self.log = setup_logging(self.name)
        self.run_dir.register(self.role, self.drone_id)
        stop_on_signals(self.stop)

    @property
    def name(self) -> str:
        return process_name(self.role, self.drone_id)

    @classmethod
    def from_args(cls, role: str, args: argparse.Namespace) -> ProcessShell:
        return cls(role, RunDir(Path(args.run_dir)), args.run_id)

    def lower_priority(self, increment: int) -> int:
        """Raise this process's nice value by `increment` (best effort) and return the new one: for a
        process whose work can wait for a free core, so the control loop's processes get theirs first."""
        try:
            return os.nice(increment)
        except OSError as err:
            self.log.warning("could not lower the priority: %s", err)
            return os.nice(0)

    def client_bus(self, endpoint: str) -> Bus:
        """A session with the run's router, logged in as this process's role."""
        return Bus(login_config(self.run_dir, self.role, endpoint), name=self.name)

    def stop_on_shutdown(self, bus: Bus, rejected: OncePerKind, on_stop: Callable[[], None] | None = None) -> None:
        """Set `stop` when the supervisor's `shutdown` arrives on the run's control key, tagged with the
        run's service key (swarm.protocol.auth); anything else there is counted as forged."""

        service_key = self.run_dir.service_key()

        def stopped(_msg: wire.Control) -> None:
            self.stop.set()
            if on_stop is not None:
                on_stop()

        on_control = control_handler(lambda: service_key, "the run's tag", rejected, stopped)
        bus.subscribe_attached(keys.control(self.run_id), on_control)

    def serve_health(self, bus: Bus) -> None:
        """Answer the supervisor's watchdog on `health/<role>` (a process that cannot answer is hung)."""
        bus.queryable(keys.health(self.run_id, self.role), lambda _key, _payload: b"ok")

    def alive_token(self, bus: Bus):
        """This process's liveliness token (`alive/<role>[/<id>]`); close it before leaving."""
        return bus.token(keys.alive(self.run_id, self.role, self.drone_id))


def _tls_files(run_dir: RunDir) -> tuple[Path, Path, Path]:
    """The run's certificate authority, and its router's certificate and key (swarm.shell.certs)."""
    return run_dir.tls_dir / "ca.pem", run_dir.tls_dir / "router.pem", run_dir.tls_dir / "router.key"


def login_config(run_dir: RunDir, role: str, endpoint: str, **kwargs) -> BusConfig:
    """A client of the run's router at `endpoint`, logged in as `role` with the run's password for it
    (swarm.protocol.access), trusting the run's certificate authority on a tls/ endpoint."""
    user, password = run_dir.bus_login(role) or (None, None)
    ca = _tls_files(run_dir)[0]
    tls_root_ca = str(ca) if endpoint.startswith("tls/") and ca.exists() else None
    if role == access.AGENT:
        kwargs.setdefault("lease_s", AGENT_LEASE_S)
    return BusConfig.client(endpoint, user=user, password=password, tls_root_ca=tls_root_ca, **kwargs)


def router_config(run_dir: RunDir, run_id: str, listen: list[str],
                  states_batches: int = STATES_QUEUE_MIN_BATCHES) -> BusConfig:
    """The world's router: it accepts only the run's roles, each limited by swarm.protocol.access in
    what it may send and how often, drops a message larger than any the run sends, queues
    states_batches of real_time messages per link (states_queue_batches), and listens on TLS with
    the run's certificate for each tls/ endpoint (minted here if missing)."""
    run_dir.create()  # the secrets, if this world was started without `swarm up`
    tls = {}
    if any(endpoint.startswith("tls/") for endpoint in listen):
        from swarm.shell.certs import mint_run_certificates  # cryptography: only for TLS

        ca, cert, key = _tls_files(run_dir)
        if not cert.exists():
            mint_run_certificates(run_dir.tls_dir, run_id, ca, cert, key)
        tls = {"tls_certificate": str(cert), "tls_private_key": str(key)}
    return BusConfig.router(listen, users_file=str(run_dir.bus_users_file),
                            access_control=access.access_control(run_id),
                            downsampling=access.ingress_rate_limits(run_id),
                            max_message_bytes=wire.MAX_MESSAGE_BYTES,
                            realtime_queue_batches=states_batches, drop_wait_us=STATES_DROP_WAIT_US,
                            lease_s=AGENT_LEASE_S, **tls)


def write_agent_client(run_dir: RunDir, endpoint: str) -> Path:
    """run_dir.agent_client_file: a zenoh client configuration logged in as an agent of the run at
    `endpoint` (JSON, which is JSON5), owner-only: `swarm agent --zenoh-config FILE` on any host."""
    user, password = run_dir.bus_login(access.AGENT) or (None, None)
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [endpoint], "timeout_ms": 10000},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "transport": {"auth": {"usrpwd": {"user": user, "password": password}},
                      "link": {"tx": {"lease": int(AGENT_LEASE_S * 1000)}}},
    }
    if endpoint.startswith("tls/"):
        ca = _tls_files(run_dir)[0]
        # the authority's certificate is embedded: the file alone is enough on another host
        config["transport"]["link"]["tls"] = {"root_ca_certificate_base64": _base64(ca.read_bytes()),
                                              "verify_name_on_connect": False}
    path = run_dir.agent_client_file
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(json.dumps(config, indent=2) + "\n")
    return path


def _base64(data: bytes) -> str:
    import base64

    return base64.b64encode(data).decode()


def run_profiled(name: str, loop: Callable[[], Any]) -> Any:
    """loop(), under cProfile into $SWARM_PROFILE_DIR/<name>.prof when that is set (a developer aid)."""
    profile_dir = os.environ.get(PROFILE_DIR_ENV)
    if not profile_dir:
        return loop()
    import cProfile

    profiler = cProfile.Profile(time.thread_time)  # CPU of the loop, not its waits
    try:
        return profiler.runcall(loop)
    finally:
        profiler.dump_stats(str(Path(profile_dir) / f"{name}.prof"))
