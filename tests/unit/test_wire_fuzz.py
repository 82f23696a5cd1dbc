"""Property-based fuzzing of every decoder: whatever bytes arrive on the bus, decoding either gives a
valid message or raises WireError (and so is counted and logged once per kind by the receivers) —
never another exception, never a hang."""

from __future__ import annotations

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from swarm.protocol import wire
from tests.unit.test_wire import all_messages

SETTINGS = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
GOOD = [m.pack() for m in all_messages()]
TYPES = sorted(wire.MESSAGE_TYPES)

scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2**63), 2**64 - 1), st.floats(allow_nan=True),
                    st.text(max_size=80), st.binary(max_size=64))
array_maps = st.fixed_dictionaries({
    "dtype": st.sampled_from(["<f8", "<i4", "<f4", ">f8", "|u1", 3]),
    "shape": st.one_of(st.lists(st.integers(-2, 70), max_size=4), st.integers(-(2**63), 2**64 - 1), st.none()),
    "data": st.one_of(st.binary(max_size=600), st.text(max_size=8)),
})
values = st.recursive(st.one_of(scalars, array_maps), lambda inner: st.one_of(
    st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=12), inner, max_size=4)), max_leaves=12)


def decodes_or_refuses(payload: bytes) -> None:
    try:
        msg = wire.decode(payload)
    except wire.WireError as err:
        assert err.kind in wire.ERROR_KINDS, err.kind
        return
    assert isinstance(msg, wire.Message)
    assert type(msg).unpack(msg.pack()) == msg  # what decodes is a valid message: it re-encodes


@SETTINGS
@given(st.binary(max_size=2000))
def test_random_bytes_are_refused_with_a_wire_error(payload):
    decodes_or_refuses(payload)


@SETTINGS
@given(st.sampled_from(TYPES), st.dictionaries(st.text(max_size=20), values, max_size=12))
def test_random_maps_of_every_type_are_refused_with_a_wire_error(type_tag, fields):
    decodes_or_refuses(msgpack.packb({"v": wire.SCHEMA_VERSION, "type": type_tag, **fields}, use_bin_type=True))


@SETTINGS
@given(st.sampled_from(range(len(GOOD))), st.data())
def test_one_field_of_a_good_message_replaced_by_anything(index, data):
    body = wire.raw_unpack(GOOD[index])
    name = data.draw(st.sampled_from(sorted(k for k in body if k not in ("v",))))
    body[name] = data.draw(values)
    decodes_or_refuses(msgpack.packb(body, use_bin_type=True))


@SETTINGS
@given(st.sampled_from(range(len(GOOD))), st.data())
def test_a_good_message_with_its_bytes_flipped_or_cut(index, data):
    payload = bytearray(GOOD[index])
    for _ in range(data.draw(st.integers(1, 4))):
        at = data.draw(st.integers(0, len(payload) - 1))
        payload[at] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(payload)))
    decodes_or_refuses(bytes(payload[:cut]))


@SETTINGS
@given(st.sampled_from(range(len(GOOD))), st.data())
def test_array_fields_with_wrong_shapes_or_values(index, data):
    body = wire.raw_unpack(GOOD[index])
    arrays = sorted(k for k, v in body.items() if isinstance(v, dict) and "dtype" in v)
    if not arrays:
        return
    name = data.draw(st.sampled_from(arrays))
    arr = np.frombuffer(body[name]["data"], dtype=body[name]["dtype"]).reshape(body[name]["shape"]).copy()
    if arr.size and arr.dtype.kind == "f":
        arr.flat[data.draw(st.integers(0, arr.size - 1))] = data.draw(st.floats(allow_nan=True, allow_infinity=True))
    shape = data.draw(st.one_of(st.just(list(arr.shape)), st.lists(st.integers(0, 70), max_size=4)))
    body[name] = {"dtype": body[name]["dtype"], "shape": shape, "data": arr.tobytes()}
    decodes_or_refuses(msgpack.packb(body, use_bin_type=True))
