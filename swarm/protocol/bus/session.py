"""Thin wrapper around one Eclipse Zenoh session (zenoh-python 1.x): :class:`Bus` and its handles.

Everything crossing it is raw ``bytes`` (encode/decode with :mod:`swarm.protocol.wire`) and plain
``str`` keys (build them with :mod:`swarm.protocol.keys`); the session's settings are a
:class:`swarm.protocol.bus.config.BusConfig`.

Threading
---------
zenoh-python runs every user callback on a Python thread owned by the subscriber
/ queryable (not the caller's thread), one delivery at a time per callback. So:

* callbacks of different subscriptions may run concurrently with each other and
  with the main thread: protect shared state (a lock, or hand over to a
  ``queue.Queue``);
* a slow callback delays only its own deliveries, but its backlog grows: keep
  callbacks short (decode, store the latest value, signal an event);
* do not call :meth:`Bus.query` from a callback: it stalls that subscription's
  deliveries for up to the query timeout.

:class:`Bus` methods themselves are thread-safe. Exceptions raised by user
callbacks are caught, counted (:attr:`Bus.callback_errors`) and logged with a
traceback the first time each (key expression, exception type) pair occurs; they
never reach zenoh and never stop later deliveries. After :meth:`Bus.close` starts,
pending deliveries are discarded instead of running user code.

Delivery
--------
* Declarations propagate asynchronously. A sample put before a remote subscriber's
  declaration has reached the publisher's side is lost; ``Publisher.has_subscribers``
  becoming True is a hint, not a guarantee that the route is complete. When the
  first samples matter, publish until the receiver acknowledges (or use a query).
* Publishers drop by default when zenoh's transmit queue is full (a burst of a few
  hundred kB under CPU load is enough). That suits periodic state; pass
  ``block_when_congested=True`` for streams that must not lose samples.
* Peers: while gossip sets up the direct link between two new peers, a few samples
  can be lost. Clients of one router do not have this switchover.
"""

from __future__ import annotations

import logging
import os
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from swarm.protocol.bus.config import RUNTIME_ENV, RUNTIME_THREADS, BusConfig, BusError

log = logging.getLogger("swarm.protocol.bus")  # the package's name, as before the split: log filters keep working

SubscriberCallback = Callable[[str, bytes], None]
AttachedCallback = Callable[[str, bytes, "bytes | None"], None]
QueryHandler = Callable[[str, bytes], "bytes | None"]
AliveCallback = Callable[[str, bool], None]


# --------------------------------------------------------------------------- handles


class Declared:
    """Handle of something declared on a :class:`Bus` (subscription, queryable, token,
    liveliness watch). ``close()`` undeclares it; idempotent; also done by ``Bus.close``."""

    def __init__(self, bus: Bus, kind: str, key: str, entity) -> None:
        self._bus, self.kind, self.key = bus, kind, key
        self._entity = entity
        self._closed = threading.Event()

    @property
    def closed(self) -> bool:
        return self._closed.is_set()

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self._bus._forget(self)
        try:
            self._entity.undeclare()
        except zenoh.ZError as exc:
            # Already gone with the session; nothing left to release.
            log.debug("undeclare %s %s: %s", self.kind, self.key, exc)

    # Alias matching zenoh's own vocabulary.
    undeclare = close

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return f"<{type(self).__name__} {self.kind} {self.key!r} {state}>"


class Publisher(Declared):
    """A declared publisher for one key; ``put(payload)`` from any thread."""

    def __init__(self, bus: Bus, kind: str, key: str, entity) -> None:
        super().__init__(bus, kind, key, entity)
        # zenoh refuses to undeclare a publisher while another thread is in its put ("Already
        # borrowed"): a close waits for the put in progress
        self._in_use = threading.Lock()

    def put(self, payload: bytes, attachment: bytes | None = None) -> None:
        """Publish ``payload`` (bytes), with zenoh's ``attachment`` when given (swarm.protocol.auth's
        tag). Raises BusError once closed."""
        with self._in_use:
            if self._closed.is_set():
                raise BusError(f"publisher {self.key!r} is closed")
            try:
                self._entity.put(payload, attachment=attachment)
            except zenoh.ZError as exc:
                raise BusError(f"put on {self.key!r} failed: {exc}") from None

    def close(self) -> None:
        with self._in_use:
            super().close()

    @property
    def has_subscribers(self) -> bool:
        """Whether some subscriber (anywhere on the bus) currently matches this key.

        Declarations propagate asynchronously: right after a remote ``subscribe`` this
        may still be False, and samples put meanwhile are not delivered to it.
        """
        if self._closed.is_set():
            return False
        try:
            return bool(self._entity.matching_status)
        except zenoh.ZError:
            return False


class _AliveWatch(Declared):
    """Liveliness subscription that also tracks which matching tokens are alive."""

    def __init__(self, bus: Bus, kind: str, key: str, entity) -> None:
        super().__init__(bus, kind, key, entity)
        self._alive: set[str] = set()
        self._alive_lock = threading.Lock()

    def track(self, key: str, alive: bool) -> None:
        with self._alive_lock:
            if alive:
                self._alive.add(key)
            else:
                self._alive.discard(key)

    def alive_now(self) -> set[str]:
        with self._alive_lock:
            return set(self._alive)

    def is_alive(self, key: str) -> bool:
        with self._alive_lock:
            return key in self._alive


_PRIORITIES = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}


# --------------------------------------------------------------------------- bus


@dataclass
class _ErrorStats:
    counts: dict[str, int] = field(default_factory=dict)
    logged: set[tuple[str, str]] = field(default_factory=set)
    lock: threading.Lock = field(default_factory=threading.Lock)


class Bus:
    """One zenoh session. Use as a context manager or call :meth:`close`.

    ``name`` only labels log lines. Opening raises BusError (e.g. nothing listens on a
    client's connect endpoint).
    """

    def __init__(self, config: BusConfig, name: str = "bus") -> None:
        self.config = config
        self.name = name
        self._lock = threading.Lock()
        self._declared: list[Declared] = []
        self._publishers: dict[tuple, Publisher] = {}
        self._errors = _ErrorStats()
        self._closing = threading.Event()
        os.environ.setdefault(RUNTIME_ENV, RUNTIME_THREADS)  # read when zenoh's runtimes first start
        try:
            self._session = zenoh.open(config.to_zenoh())
        except zenoh.ZError as exc:
            raise BusError(f"{name}: cannot open zenoh {config.mode} session: {exc}") from None
        log.debug("%s: opened %s session %s", name, config.mode, self.zid)

    # -- lifecycle ---------------------------------------------------------

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()

    @property
    def zid(self) -> str:
        """This session's zenoh id (hex string)."""
        return str(self._session.zid())

    @property
    def closed(self) -> bool:
        return self._closing.is_set()

    def connected_routers(self) -> list[str]:
        """Zenoh ids of the routers this session is directly connected to."""
        return sorted(str(z) for z in self._session.info.routers_zid())

    def connected_peers(self) -> list[str]:
        """Zenoh ids of the peers this session is directly connected to."""
        return sorted(str(z) for z in self._session.info.peers_zid())

    def close(self) -> None:
        """Undeclare everything (tokens vanish for watchers), then close the session.

        Idempotent. Deliveries still queued on zenoh's callback threads are dropped.
        """
        if self._closing.is_set():
            return
        self._closing.set()
        with self._lock:
            declared = list(self._declared)
        for item in reversed(declared):
            item.close()
        try:
            self._session.close()
        except zenoh.ZError as exc:
            log.warning("%s: closing session: %s", self.name, exc)
        log.debug("%s: closed", self.name)

    def _register(self, item: Declared) -> Declared:
        with self._lock:
            if self._closing.is_set():
                closing = True
            else:
                closing = False
                self._declared.append(item)
        if closing:
            item.close()
            raise BusError(f"{self.name}: bus is closed")
        return item

    def _forget(self, item: Declared) -> None:
        with self._lock:
            try:
                self._declared.remove(item)
            except ValueError:
                pass  # already removed by a concurrent close
            if isinstance(item, Publisher):
                for k, v in list(self._publishers.items()):
                    if v is item:
                        del self._publishers[k]

    def _check_open(self) -> None:
        if self._closing.is_set():
            raise BusError(f"{self.name}: bus is closed")

    # -- callback safety ---------------------------------------------------

    @property
    def callback_errors(self) -> dict[str, int]:
        """Exceptions raised by user callbacks, counted per ``"<key expr>: <ExcType>"``."""
        with self._errors.lock:
            return dict(self._errors.counts)

    @property
    def callback_error_count(self) -> int:
        with self._errors.lock:
            return sum(self._errors.counts.values())

    def _record_error(self, where: str, exc: BaseException) -> None:
        label = f"{where}: {type(exc).__name__}"
        with self._errors.lock:
            self._errors.counts[label] = self._errors.counts.get(label, 0) + 1
            first = (where, type(exc).__name__) not in self._errors.logged
            self._errors.logged.add((where, type(exc).__name__))
        if first:
            log.error(
                "%s: callback for %s raised %s (logged once per type, see callback_errors):\n%s",
                self.name,
                where,
                type(exc).__name__,
                "".join(traceback.format_exception(exc)),
            )

    # -- pub/sub -----------------------------------------------------------

    def publisher(
        self,
        key: str,
        *,
        express: bool = False,
        priority: str = "data",
        block_when_congested: bool = False,
    ) -> Publisher:
        """Declared publisher for ``key`` (concrete key, no wildcards); cached per key+options.

        Args:
            express: send at once instead of letting zenoh batch with other messages
                (lower latency for small, urgent messages such as motor commands).
            priority: one of "real_time", "interactive_high", "interactive_low",
                "data_high", "data", "data_low", "background".
            block_when_congested: block ``put`` when the transmit queue is full instead
                of dropping the message (zenoh default: drop). Dropping is right for
                periodic state; blocking suits rare messages that must arrive.
        """
        self._check_open()
        if priority not in _PRIORITIES:
            raise ValueError(f"priority must be one of {tuple(_PRIORITIES)}, got {priority!r}")
        cache_key = (key, express, priority, block_when_congested)
        with self._lock:
            existing = self._publishers.get(cache_key)
            if existing is not None:
                return existing
        congestion = (
            zenoh.CongestionControl.BLOCK if block_when_congested else zenoh.CongestionControl.DROP
        )
        try:
            entity = self._session.declare_publisher(
                key,
                express=express,
                priority=_PRIORITIES[priority],
                congestion_control=congestion,
            )
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: declare publisher {key!r}: {exc}") from None
        pub = Publisher(self, "publisher", key, entity)
        self._register(pub)
        with self._lock:
            # Another thread may have raced us; keep the first, drop ours.
            winner = self._publishers.setdefault(cache_key, pub)
        if winner is not pub:
            pub.close()
        return winner

    def put(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """One-off publication (declares nothing). Prefer :meth:`publisher` for streams."""
        self._check_open()
        try:
            self._session.put(key, payload, attachment=attachment)
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: put {key!r}: {exc}") from None

    def subscribe(self, key_expr: str, callback: SubscriberCallback) -> Declared:
        """Call ``callback(key, payload)`` for every sample matching ``key_expr``.

        ``key`` is the concrete key of the sample (str), ``payload`` its bytes. Runs on a
        zenoh-python callback thread (see module docstring). Samples published by this
        same session are delivered too. Keep the returned handle to undeclare early;
        the subscription otherwise lives until :meth:`close`.
        """
        return self._subscribe(key_expr, lambda sample: callback(str(sample.key_expr), sample.payload.to_bytes()))

    def subscribe_attached(self, key_expr: str, callback: AttachedCallback) -> Declared:
        """As :meth:`subscribe`, with each sample's attachment: ``callback(key, payload, attachment)``
        (attachment None when the sample has none)."""

        def deliver(sample: zenoh.Sample) -> None:
            attached = sample.attachment
            callback(str(sample.key_expr), sample.payload.to_bytes(), None if attached is None else attached.to_bytes())

        return self._subscribe(key_expr, deliver)

    def _subscribe(self, key_expr: str, deliver: Callable[[zenoh.Sample], None]) -> Declared:
        self._check_open()

        def on_sample(sample: zenoh.Sample) -> None:
            if self._closing.is_set():
                return
            try:
                deliver(sample)
            except Exception as exc:
                self._record_error(key_expr, exc)

        try:
            entity = self._session.declare_subscriber(key_expr, on_sample)
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: declare subscriber {key_expr!r}: {exc}") from None
        return self._register(Declared(self, "subscriber", key_expr, entity))

    # -- query/reply -------------------------------------------------------

    def queryable(self, key: str, handler: QueryHandler) -> Declared:
        """Answer queries on ``key`` with ``handler(key, payload) -> bytes | None``.

        ``payload`` is the query payload (b"" if none). Returning bytes sends one reply;
        returning None sends none (the querier then sees no answer from us). If the
        handler raises, the error is counted/logged and an error reply is sent so the
        querier fails fast instead of waiting for its timeout. The handler runs on a
        zenoh-python callback thread and should be quick.
        """
        self._check_open()

        def answer(query: zenoh.Query) -> None:
            request = query.payload.to_bytes() if query.payload is not None else b""
            try:
                reply = handler(str(query.key_expr), request)
            except Exception as exc:
                self._record_error(key, exc)
                query.reply_err(f"handler raised {type(exc).__name__}".encode())
                return
            if reply is None:
                return
            if not isinstance(reply, (bytes, bytearray, memoryview)):
                self._record_error(key, TypeError(f"handler returned {type(reply).__name__}"))
                query.reply_err(b"handler returned a non-bytes reply")
                return
            # Reply on the queryable's own key: the query's key may contain globs.
            query.reply(key, bytes(reply))

        def on_query(query: zenoh.Query) -> None:
            # `with query` finalizes it on exit so the querier does not hang until
            # its timeout (Python finalizers alone are not reliable for this).
            with query:
                if self._closing.is_set():
                    return
                try:
                    answer(query)
                except zenoh.ZError as exc:
                    # Replying fails if the querier or our session went away meanwhile.
                    log.warning("%s: replying on %s failed: %s", self.name, key, exc)

        try:
            entity = self._session.declare_queryable(key, on_query)
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: declare queryable {key!r}: {exc}") from None
        return self._register(Declared(self, "queryable", key, entity))

    def query(self, key_expr: str, payload: bytes = b"", timeout_s: float = 1.0) -> list[bytes]:
        """Send a query and return the payloads of all successful replies.

        Blocks until every matching queryable answered or ``timeout_s`` elapsed; with
        no matching queryable it returns [] almost at once. Error replies are logged at
        warning level and left out. Call from your own thread, not from a callback of
        the queryable that should answer.
        """
        self._check_open()
        replies: list[bytes] = []
        try:
            handler = self._session.get(key_expr, payload=payload, timeout=timeout_s)
            for reply in handler:
                if reply.ok is not None:
                    replies.append(reply.ok.payload.to_bytes())
                else:
                    log.warning(
                        "%s: error reply to %s: %s",
                        self.name,
                        key_expr,
                        reply.err.payload.to_bytes().decode("utf-8", "replace"),
                    )
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: query {key_expr!r}: {exc}") from None
        return replies

    def query_one(self, key_expr: str, payload: bytes = b"", timeout_s: float = 1.0) -> bytes:
        """First successful reply to a query; raises TimeoutError if none came in time."""
        started = time.monotonic()
        replies = self.query(key_expr, payload, timeout_s)
        if not replies:
            raise TimeoutError(
                f"no reply on {key_expr!r} after {time.monotonic() - started:.3f} s "
                f"(timeout {timeout_s} s)"
            )
        return replies[0]

    # -- liveliness --------------------------------------------------------

    def token(self, key: str) -> Declared:
        """Declare a liveliness token on ``key``; alive until closed or the session dies."""
        self._check_open()
        try:
            entity = self._session.liveliness().declare_token(key)
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: declare token {key!r}: {exc}") from None
        return self._register(Declared(self, "token", key, entity))

    def watch_alive(self, key_expr: str, on_change: AliveCallback) -> Declared:
        """Call ``on_change(key, alive)`` when tokens matching ``key_expr`` appear/vanish.

        Tokens alive at declaration are reported first (``alive=True``), so no separate
        snapshot is needed. A token vanishes when undeclared, when its session closes or
        when its process dies (TCP close: immediate; silent host: after the lease).
        """
        self._check_open()
        # Created before declaring: history samples may arrive before declare returns.
        watch = _AliveWatch(self, "alive_watch", key_expr, None)

        def on_sample(sample: zenoh.Sample) -> None:
            if self._closing.is_set():
                return
            key, alive = str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT
            watch.track(key, alive)
            try:
                on_change(key, alive)
            except Exception as exc:
                self._record_error(f"alive {key_expr}", exc)

        try:
            entity = self._session.liveliness().declare_subscriber(
                key_expr, on_sample, history=True
            )
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: watch liveliness {key_expr!r}: {exc}") from None
        watch._entity = entity
        return self._register(watch)

    def alive_keys(self, key_expr: str, timeout_s: float = 1.0) -> list[str]:
        """Sorted keys of the liveliness tokens currently alive matching ``key_expr``."""
        self._check_open()
        keys: set[str] = set()
        try:
            wanted = zenoh.KeyExpr(key_expr)
            for reply in self._session.liveliness().get(wanted, timeout=timeout_s):
                if reply.ok is not None:
                    keys.add(str(reply.ok.key_expr))
        except zenoh.ZError as exc:
            raise BusError(f"{self.name}: liveliness get {key_expr!r}: {exc}") from None
        # zenoh 1.10 quirk: for a few ms after a liveliness subscriber of this same
        # session received its history, a liveliness get may come back empty. Add
        # what this session's own watches know, so callers never see less than
        # their watch_alive callbacks already reported.
        with self._lock:
            watches = [d for d in self._declared if isinstance(d, _AliveWatch)]
        for watch in watches:
            keys.update(k for k in watch.alive_now() if wanted.intersects(zenoh.KeyExpr(k)))
        return sorted(keys)
