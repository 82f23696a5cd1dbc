"""Bus configuration: the settings of one zenoh session, and the zenoh.Config built from them.

:class:`BusConfig` checks its settings on construction; ``to_zenoh()`` turns them into a
``zenoh.Config`` (from scratch, or on top of a JSON5 file read by :func:`load_config_file`).
:func:`free_tcp_endpoint` picks an endpoint for tests and single-machine runs.

Topology
--------
Multicast scouting is always disabled: processes find each other only through the
explicit ``listen``/``connect`` endpoints of :class:`BusConfig`.

* ``router``: listens; forwards between its clients (and brokers peers).
* ``client``: connects to a router; all traffic goes through it. Simplest, and the
  recommended mode for every swarm process except the one hosting the router.
* ``peer``: connects to a router *and* to the other peers directly. Zenoh peers do
  not route through a router for each other: they must discover one another by
  gossip (enabled automatically for peer and router modes) and be reachable on a
  listen endpoint (default ``tcp/127.0.0.1:0``). With gossip off, peers attached
  to the same router silently receive nothing from each other.
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Iterable
from dataclasses import dataclass, field

import zenoh

_MODES = ("peer", "client", "router")
_PEER_DEFAULT_LISTEN = "tcp/127.0.0.1:0"
# zenoh's batch (transport/link/tx/batch_size, left at its default): a larger message is split over
# several; and the most batches it allows in one priority's queue of a link
BATCH_BYTES = 65_535
MAX_QUEUE_BATCHES = 16
# zenoh's own threads (its ZENOH_RUNTIME variable, RON; one set before a session opens wins, so a user's
# stays): the receive and accept tasks run on the one application worker instead of waking threads of
# their own for every message. A 16-drone bench (attitude@24, lockstep) ran at a median 1.08x the RTF
# of zenoh's defaults over 7 alternating pairs (1.00-1.12x), with the world's CPU per tick ~7 % lower;
# handing the send and network tasks over too was no better (0.86-1.08x).
RUNTIME_ENV = "ZENOH_RUNTIME"
RUNTIME_THREADS = "(rx: (handover: app), acc: (handover: app), app: (worker_threads: 1))"


class BusError(RuntimeError):
    """Opening the session or declaring an entity failed (wraps zenoh.ZError)."""


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """A ``tcp/<host>:<port>`` endpoint on a port that was free a moment ago.

    The port is released before returning, so another process could grab it
    first; good enough for tests and single-machine runs.
    """
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port = sock.getsockname()[1]
    return f"tcp/{host}:{port}"


def _check_endpoint(endpoint: str) -> str:
    if not isinstance(endpoint, str) or "/" not in endpoint or endpoint.startswith("/"):
        raise ValueError(f"endpoint must look like 'tcp/127.0.0.1:7447', got {endpoint!r}")
    return endpoint


@dataclass(frozen=True)
class BusConfig:
    """Session configuration.

    Attributes:
        mode: "router", "client" or "peer" (see module docstring).
        listen: endpoints to listen on, e.g. ``["tcp/127.0.0.1:7447"]``. Required for
            a router; peers default to ``tcp/127.0.0.1:0``; clients never listen.
        connect: endpoints to connect to. Required for a client.
        gossip: peer discovery through gossip. None = on for peer and router modes
            (peers need it to find each other), off for clients (useless there).
        connect_timeout_s: keep retrying ``connect`` for this long at open (useful when
            the router starts concurrently). None = zenoh default (fail at once).
        lease_s: link lease: how long a silent but connected link survives. None =
            zenoh default (10 s). A killed process is detected at once anyway when its
            TCP socket closes; the lease only matters for hung hosts or cables.
        config_file: a zenoh JSON5 configuration to start from (e.g. deploy/zenoh/*.json5:
            TLS, another transport, scouting). It decides everything but the mode and,
            when given here, the connect endpoints and the settings below; a client then
            needs no ``connect``.
        user, password: the user name and password a client logs in with (zenoh's usrpwd
            authentication; swarm.protocol.access names the roles).
        users_file: a router's dictionary of the users it accepts, one ``user:password`` a line.
            With it, a session that does not log in as one of them is refused.
        access_control: a router's zenoh ``access_control`` section (swarm.protocol.access).
        tls_root_ca: a client's certificate authority for ``tls/`` links: only a router whose
            certificate it signed is accepted. The host name is not checked against the
            certificate: the authority is the run's own, and signed one certificate.
        tls_certificate, tls_private_key: a router's certificate and key for ``tls/`` listeners.
        downsampling: a router's zenoh ``downsampling`` section: at most so many messages a
            second per session and key (swarm.protocol.access.ingress_rate_limits).
        max_message_bytes: a larger message is dropped by zenoh on arrival, before any decoding.
        realtime_queue_batches: batches (BATCH_BYTES each, allocated as needed; 1..MAX_QUEUE_BATCHES) of each link's
            queue for ``real_time`` messages; a ``put`` that would block on a full one drops instead
            after drop_wait_us (a link that reads nothing, e.g. a stopped process, fills it).
    """

    mode: str = "client"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    gossip: bool | None = None
    connect_timeout_s: float | None = None
    lease_s: float | None = None
    config_file: str | None = None
    user: str | None = None
    password: str | None = field(default=None, repr=False)  # never in a log line
    users_file: str | None = None
    access_control: dict | None = field(default=None, repr=False)
    tls_root_ca: str | None = None
    tls_certificate: str | None = None
    tls_private_key: str | None = None
    downsampling: list | None = field(default=None, repr=False)
    max_message_bytes: int | None = None
    realtime_queue_batches: int | None = None
    drop_wait_us: int | None = None

    def __post_init__(self) -> None:
        if self.mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {self.mode!r}")
        # Accept lists (the natural call-site spelling) but store immutable tuples.
        listen = (self.listen,) if isinstance(self.listen, str) else tuple(self.listen)
        connect = (self.connect,) if isinstance(self.connect, str) else tuple(self.connect)
        object.__setattr__(self, "listen", tuple(_check_endpoint(e) for e in listen))
        object.__setattr__(self, "connect", tuple(_check_endpoint(e) for e in connect))
        if self.mode == "router" and not self.listen:
            raise ValueError("a router needs at least one listen endpoint")
        if self.mode == "client":
            if not self.connect and self.config_file is None:
                raise ValueError("a client needs at least one connect endpoint")
            if self.listen:
                raise ValueError("a client cannot listen; use mode='peer' or 'router'")
        if (self.user is None) != (self.password is None):
            raise ValueError("give both a user and a password, or neither")
        if (self.tls_certificate is None) != (self.tls_private_key is None):
            raise ValueError("a TLS listener needs both its certificate and its private key")
        if self.realtime_queue_batches is not None and not 1 <= self.realtime_queue_batches <= MAX_QUEUE_BATCHES:
            raise ValueError(f"realtime_queue_batches must be 1..{MAX_QUEUE_BATCHES}, got {self.realtime_queue_batches}")

    @classmethod
    def router(cls, listen: str | Iterable[str], **kwargs) -> BusConfig:
        """Router listening on ``listen``."""
        return cls(mode="router", listen=listen, **kwargs)

    @classmethod
    def client(cls, connect: str | Iterable[str], **kwargs) -> BusConfig:
        """Client of the router(s) at ``connect``."""
        return cls(mode="client", connect=connect, **kwargs)

    @classmethod
    def peer(cls, connect: str | Iterable[str] = (), listen: str | Iterable[str] = (), **kwargs):
        """Peer connecting to ``connect`` and reachable on ``listen``."""
        return cls(mode="peer", connect=connect, listen=listen, **kwargs)

    def effective_gossip(self) -> bool:
        return self.gossip if self.gossip is not None else self.mode != "client"

    def _security_settings(self) -> list[tuple[str, object]]:
        settings: list[tuple[str, object]] = []
        if self.user is not None:
            settings += [("transport/auth/usrpwd/user", self.user), ("transport/auth/usrpwd/password", self.password)]
        if self.users_file is not None:
            settings.append(("transport/auth/usrpwd/dictionary_file", self.users_file))
        if self.access_control is not None:
            settings.append(("access_control", self.access_control))
        if self.tls_root_ca is not None:
            settings += [("transport/link/tls/root_ca_certificate", self.tls_root_ca),
                         ("transport/link/tls/verify_name_on_connect", False)]
        if self.tls_certificate is not None:
            settings += [("transport/link/tls/listen_certificate", self.tls_certificate),
                         ("transport/link/tls/listen_private_key", self.tls_private_key)]
        if self.downsampling is not None:
            settings.append(("downsampling", self.downsampling))
        if self.max_message_bytes is not None:
            settings.append(("transport/link/rx/max_message_size", int(self.max_message_bytes)))
        if self.realtime_queue_batches is not None:
            settings.append(("transport/link/tx/queue/size/real_time", int(self.realtime_queue_batches)))
        if self.drop_wait_us is not None:
            settings.append(("transport/link/tx/queue/congestion_control/drop/wait_before_drop", int(self.drop_wait_us)))
        return settings

    def to_zenoh(self) -> zenoh.Config:
        """The equivalent zenoh.Config."""
        if self.config_file is not None:
            config = load_config_file(self.config_file)
            overrides = [("mode", self.mode)] + ([("connect/endpoints", list(self.connect))] if self.connect else [])
            for key, value in overrides + self._security_settings():
                config.insert_json5(key, json.dumps(value))
            return config
        listen = list(self.listen)
        if self.mode == "peer" and not listen:
            # zenoh's own peer default is tcp/[::]:0 (all interfaces); stay on loopback.
            listen = [_PEER_DEFAULT_LISTEN]
        settings: list[tuple[str, object]] = [
            ("mode", self.mode),
            # Always set, even empty: otherwise zenoh falls back to its defaults
            # (a router would listen on tcp/[::]:7447).
            ("listen/endpoints", listen),
            ("connect/endpoints", list(self.connect)),
            ("scouting/multicast/enabled", False),
            ("scouting/gossip/enabled", self.effective_gossip()),
            ("scouting/gossip/multihop", False),
            # zenoh 1.x puts every message of 3 KB or more into a 16 MB shared-memory pool of its
            # sender, and every process that receives one maps that pool and keeps it mapped after
            # the sender has gone: +17 MB RSS in the world, recorder and supervisor per agent that
            # joined and left. Loopback TCP carries it all.
            ("transport/shared_memory/enabled", False),
        ]
        if self.mode != "peer":
            # The scouting delay (0.5 s) is spent waiting for scouted peers at open;
            # without multicast a router or client has nothing to wait for.
            settings.append(("scouting/delay", 0))
        if self.connect_timeout_s is not None:
            settings.append(("connect/timeout_ms", int(self.connect_timeout_s * 1000)))
        if self.lease_s is not None:
            settings.append(("transport/link/tx/lease", int(self.lease_s * 1000)))
        settings += self._security_settings()
        config = zenoh.Config()
        for key, value in settings:
            try:
                config.insert_json5(key, json.dumps(value))
            except zenoh.ZError as exc:
                raise BusError(f"bad zenoh setting {key}={value!r}: {exc}") from None
        return config


def load_config_file(path: str) -> zenoh.Config:
    """A zenoh JSON5 configuration file; BusError (one line) if it cannot be read or is not valid."""
    if not os.path.isfile(path):
        raise BusError(f"no zenoh configuration file {path}")
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        # zenoh's message spans lines (a source excerpt): keep the position and the reason
        lines = [line.strip() for line in str(exc).splitlines()]
        where = next((line[3:].strip() for line in lines if line.startswith("-->")), "")
        reason = next((line[1:].strip() for line in lines if line.startswith("=")), " ".join(lines))
        reason = reason.split(" at /")[0]  # drop the path into zenoh's own sources
        raise BusError(f"bad zenoh configuration {path}" + (f" at line:column {where}" if where else "")
                       + f": {reason or 'invalid'}") from None

