"""The swarm bus: one Eclipse Zenoh session per process, carrying raw bytes on plain string keys.

The parts: `config` (:class:`BusConfig`, the zenoh.Config built from it, endpoints) and `session`
(:class:`Bus`, its publishers, subscriptions, queries and liveliness), which opens a session from a
config. Only these two modules import zenoh.
"""

from swarm.protocol.bus.config import BATCH_BYTES, MAX_QUEUE_BATCHES, BusConfig, BusError, free_tcp_endpoint, load_config_file
from swarm.protocol.bus.session import (
    AliveCallback,
    AttachedCallback,
    Bus,
    Declared,
    Publisher,
    QueryHandler,
    SubscriberCallback,
)

__all__ = [
    "BATCH_BYTES",
    "MAX_QUEUE_BATCHES",
    "AliveCallback",
    "AttachedCallback",
    "Bus",
    "BusConfig",
    "BusError",
    "Declared",
    "Publisher",
    "QueryHandler",
    "SubscriberCallback",
    "free_tcp_endpoint",
    "load_config_file",
]
