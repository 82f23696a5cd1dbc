"""swarm.protocol.auth: a drone key's tag, and what is not one."""

import hashlib
import hmac

from swarm.protocol import auth


def test_a_tag_is_the_first_16_bytes_of_the_payloads_hmac_sha256_under_the_key():
    key, payload = auth.new_key(), b"\x85\xa1v\x01 a command"
    assert len(key) == auth.KEY_BYTES == 16 and auth.new_key() != key
    assert auth.tag(key, payload) == hmac.new(key, payload, hashlib.sha256).digest()[:16]  # what the README says
    assert auth.verify(key, payload, auth.tag(key, payload))


def test_anything_but_the_keys_own_tag_of_that_payload_is_refused():
    key, payload = auth.new_key(), b"rpm 0 0 0 0"
    good = auth.tag(key, payload)
    assert not auth.verify(key, payload, None)  # untagged
    assert not auth.verify(key, payload, b"")
    assert not auth.verify(key, payload, good[:8])  # cut short
    assert not auth.verify(key, payload, good + b"x")
    assert not auth.verify(auth.new_key(), payload, good)  # another key
    assert not auth.verify(key, payload + b" ", good)  # another payload
    assert not auth.verify(b"", payload, auth.tag(b"", payload))  # no key: nothing is authentic
    assert not auth.verify(None, payload, good)
