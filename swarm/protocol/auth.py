"""Per-drone authority on the bus.

The world gives each agent it admits a secret key of its own, in the join reply (a query reply, which
zenoh delivers to the querier alone). From then on it takes from that drone's command key, and the
agent's own `ready` and `leave` events, only what carries the key's tag as its zenoh attachment: the
first TAG_BYTES bytes of HMAC-SHA256(key, payload). Anything else is rejected as `forged` and the
drone flies on. A replayed tag is one for a tick already answered, which the world ignores. A rejoin
gets a new key, so the agent a drone was taken from can no longer command it.

The other way, the world's states carry one tag per drone in the order of their `ids`, each with that
drone's key, and one more with the run's service key (RunDir.service_key, for the recorder and the
supervisor): each takes only states whose tag for it is right, and none can forge states another
would take. Those row tags are HMACs of the payload's SHA-256 digest, not of the payload: the world
hashes a states message once however many drones it tags it for (at 64 drones, 40 KB hashed 65 times
cost it ~6 ms per tick).

Pure stdlib: a tag of a command of ~1 KB costs about 5 microseconds.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

KEY_BYTES = 16
TAG_BYTES = 16
_NO_TAG = bytes(TAG_BYTES)


def new_key() -> bytes:
    """A fresh random drone key."""
    return secrets.token_bytes(KEY_BYTES)


def tag(key: bytes, payload: bytes) -> bytes:
    """The attachment a message sent with `key` carries."""
    return hmac.digest(key, payload, hashlib.sha256)[:TAG_BYTES]


def tags(keys: list[bytes], payload: bytes) -> bytes:
    """One tag per key, concatenated (zero bytes for a missing key): the attachment of a message
    for several recipients, each of which checks its own (`verify_row`). Row i is the first
    TAG_BYTES of HMAC-SHA256(key_i, SHA-256(payload)): the payload is hashed once for all."""
    digest = hashlib.sha256(payload).digest()
    return b"".join(tag(key, digest) if key else _NO_TAG for key in keys)


def verify_row(key: bytes | None, payload: bytes, attachment: bytes | None, row: int) -> bool:
    """Whether the row-th tag of a `tags` attachment is `key`'s tag of `payload`."""
    if not key or attachment is None or row < 0 or len(attachment) < (row + 1) * TAG_BYTES:
        return False
    return verify(key, hashlib.sha256(payload).digest(), attachment[row * TAG_BYTES : (row + 1) * TAG_BYTES])


def verify(key: bytes | None, payload: bytes, attachment: bytes | None) -> bool:
    """Whether `attachment` is `key`'s tag of `payload` (False without a key or a tag)."""
    if not key or attachment is None or len(attachment) != TAG_BYTES:
        return False
    return hmac.compare_digest(tag(key, payload), attachment)


__all__ = ["KEY_BYTES", "TAG_BYTES", "new_key", "tag", "tags", "verify", "verify_row"]
