"""swarm.protocol.auth: a drone key's tag, and what is not one."""

import hashlib
import hmac
import stat

from swarm.protocol import auth
from swarm.shell.runtime import RunDir


def test_a_tag_is_the_first_16_bytes_of_the_payloads_hmac_sha256_under_the_key():
    key, payload = auth.new_key(), b"\x85\xa1v\x01 a command"
    assert len(key) == auth.KEY_BYTES == 16 and auth.new_key() != key
    assert auth.tag(key, payload) == hmac.new(key, payload, hashlib.sha256).digest()[:16]  # what docs/protocol.md says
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


def test_a_message_for_several_recipients_carries_one_tag_each_and_each_checks_its_own():
    keys = [auth.new_key(), b"", auth.new_key()]  # the middle drone has no agent yet
    payload = b"drone_states of tick 7"
    attachment = auth.tags(keys, payload)
    assert len(attachment) == 3 * auth.TAG_BYTES and attachment[16:32] == bytes(16)
    assert auth.verify_row(keys[0], payload, attachment, 0) and auth.verify_row(keys[2], payload, attachment, 2)
    assert not auth.verify_row(keys[0], payload, attachment, 2)  # another drone's row
    assert not auth.verify_row(keys[2], payload, attachment, 3)  # past the end
    assert not auth.verify_row(keys[0], payload, None, 0)
    assert not auth.verify_row(keys[0], payload + b"!", attachment, 0)
    assert not auth.verify_row(b"", payload, attachment, 1)  # a zero tag is nobody's


def test_a_row_tag_is_the_hmac_of_the_payloads_sha256_so_the_payload_is_hashed_once_for_all_rows():
    key = auth.new_key()
    payload = bytes(range(256)) * 160  # a states message of 40 KB
    row = auth.tags([key], payload)
    assert row == hmac.new(key, hashlib.sha256(payload).digest(), hashlib.sha256).digest()[:16]  # what docs/protocol.md says
    assert row != auth.tag(key, payload)  # a single message's tag stays the HMAC of the payload itself


def test_a_run_directory_holds_one_service_key_only_its_owner_can_read(tmp_path):
    run_dir = RunDir(tmp_path / "run")
    assert run_dir.service_key() == b""  # none before the run is made
    key = run_dir.create().service_key()
    assert len(key) == auth.KEY_BYTES
    assert stat.S_IMODE(run_dir.service_key_file.stat().st_mode) == 0o600
    assert run_dir.create().service_key() == key  # made once: a restarted process reads the same
