"""Per-drone authority on the bus.

The world gives each agent it admits a secret key of its own, in the join reply (a query reply, which
zenoh delivers to the querier alone). From then on it takes from that drone's command key, and the
agent's own `ready` and `leave` events, only what carries the key's tag as its zenoh attachment: the
first TAG_BYTES bytes of HMAC-SHA256(key, payload). Anything else is rejected as `forged` and the
drone flies on. A replayed tag is one for a tick already answered, which the world ignores. A rejoin
gets a new key, so the agent a drone was taken from can no longer command it.

Pure stdlib: `hmac.digest` over a command of ~1 KB costs about a microsecond.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

KEY_BYTES = 16
TAG_BYTES = 16


def new_key() -> bytes:
    """A fresh random drone key."""
    return secrets.token_bytes(KEY_BYTES)


def tag(key: bytes, payload: bytes) -> bytes:
    """The attachment a message sent with `key` carries."""
    return hmac.digest(key, payload, hashlib.sha256)[:TAG_BYTES]


def verify(key: bytes | None, payload: bytes, attachment: bytes | None) -> bool:
    """Whether `attachment` is `key`'s tag of `payload` (False without a key or a tag)."""
    if not key or attachment is None or len(attachment) != TAG_BYTES:
        return False
    return hmac.compare_digest(tag(key, payload), attachment)


__all__ = ["KEY_BYTES", "TAG_BYTES", "new_key", "tag", "verify"]
