"""swarm.protocol.wire: round trips, validation and fuzzing (no sockets)."""

from __future__ import annotations

import dataclasses
import math
import random

import numpy as np
import pytest

from swarm.protocol import wire
from swarm.protocol.wire import WireError

RNG = np.random.default_rng(1234)


def make_states(n: int = 16) -> wire.DroneStates:
    quat = RNG.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return wire.DroneStates(
        tick=1234,
        sim_time_s=5.14,
        ids=np.arange(n)[::-1] + 10,
        position_m=RNG.normal(size=(n, 3)),
        quaternion_xyzw=quat,
        euler_rad=RNG.normal(size=(n, 3)),
        velocity_mps=RNG.normal(size=(n, 3)),
        body_rates_radps=RNG.normal(size=(n, 3)),
        mode=np.arange(n) % 3,
    )


def make_plan(horizon: int = 20, planes: int = 30, reference: int = 7) -> wire.Plan:
    return wire.Plan(
        drone_id=3,
        tick=99,
        sim_time_s=0.4125,
        dt_s=0.05,
        positions_m=RNG.normal(size=(horizon + 1, 3)),
        velocities_mps=RNG.normal(size=(horizon + 1, 3)),
        plane_normals=RNG.normal(size=(planes, 3)),
        plane_offsets=RNG.normal(size=planes),
        plane_stage=np.arange(planes) % (horizon + 1),
        plane_neighbour=np.arange(planes) % 5,
        slack_m=np.abs(RNG.normal(size=planes)),
        solve_ms=1.7,
        qp_iterations=25,
        status="solved",
        goal_m=[1.0, 2.0, 1.5],
        reference_m=RNG.normal(size=(reference, 3)),
    )


def all_messages() -> list[wire.Message]:
    return [
        make_states(16),
        make_states(0),
        dataclasses.replace(make_states(3), trajectories_m=RNG.normal(size=(3, 21, 3)), trajectory_tick=[1233, -1, 1230]),
        wire.MotorCommand(drone_id=4, tick=10, rpm=[15000.0, 15100.0, 14900.5, 15000.0], seq=7),
        make_plan(),
        make_plan(horizon=0, planes=0, reference=0),
        wire.MotorCommand(drone_id=4, tick=11, rpm=[15000.0] * 4, seq=8, trajectory_m=RNG.normal(size=(21, 3))),
        wire.MotorCommand(drone_id=4, tick=12, rpm=[15000.0] * 4, seq=9, aim_tick=14,
                          rpm_ahead=np.abs(RNG.normal(size=(4, 4))) * 1e4),
        dataclasses.replace(make_states(3), command_lag_ticks=[0, 2, -1]),
        dataclasses.replace(make_states(2), rpm_flown=np.full((2, 4), 15000.0),
                            setpoints_flown=[[0.26, 0.1, -0.1, 0.0], [0.0, 0.0, 0.0, 0.0]]),
        wire.AttitudeCommand(drone_id=4, tick=10, thrust_n=0.27, roll_rad=0.1, pitch_rad=-0.2, yaw_rate_radps=0.5,
                             seq=7),
        wire.AttitudeCommand(drone_id=4, tick=12, thrust_n=0.27, roll_rad=0.0, pitch_rad=0.0, yaw_rate_radps=0.0,
                             seq=9, aim_tick=13, trajectory_m=RNG.normal(size=(21, 3)),
                             setpoints_ahead=RNG.normal(size=(3, 4))),
        dataclasses.replace(make_plan(), lead_ticks=2),
        wire.JoinRequest(drone_id=2, start_m=[0, 0, 0.1], goal_m=[3, 4, 1], pid=4242, host="h1"),
        wire.JoinReply(
            ok=True, reason="", run_id="run-1", physics_hz=240.0, control_hz=48.0,
            clock="lockstep", tick=0,
        ),
        wire.JoinReply(
            ok=False, reason="id taken", run_id="run-1", physics_hz=240, control_hz=48,
            clock="realtime", tick=5,
        ),
        wire.PathRequest(
            drone_id=1, start_m=[0, 0, 1], goal_m=[5, 5, 1], algorithm="astar",
            max_speed_mps=2.0, request_id=17,
        ),
        wire.PathReply(
            request_id=17, status="ok", waypoints_m=RNG.normal(size=(6, 3)),
            times_s=np.linspace(0, 5, 6), planning_ms=3.2, algorithm="astar",
        ),
        wire.PathReply(
            request_id=18, status="no_path", waypoints_m=np.zeros((0, 3)), times_s=[],
            planning_ms=0.0, algorithm="rrt",
        ),
        wire.Event(sim_time_s=1.0, tick=240, kind="collision", drone_id=-1, text="ünïcode ok"),
        wire.Control(command="shutdown", reason="test"),
    ]


def assert_same(a: wire.Message, b: wire.Message) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, f.name
            np.testing.assert_array_equal(x, y, err_msg=f.name)
        else:
            assert type(x) is type(y) and x == y, f.name
    assert a == b


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: m.TYPE)
def test_round_trip(msg):
    payload = msg.pack()
    assert isinstance(payload, bytes)
    assert_same(type(msg).unpack(payload), msg)
    assert_same(wire.decode(payload), msg)
    head = wire.raw_unpack(payload)
    assert head["v"] == wire.SCHEMA_VERSION == 1
    assert head["type"] == msg.TYPE


def test_every_message_type_covered():
    assert {m.TYPE for m in all_messages()} == set(wire.MESSAGE_TYPES)


def test_arrays_are_raw_bytes_not_lists():
    states = make_states(16)
    raw = wire.raw_unpack(states.pack())
    pos = raw["position_m"]
    assert pos["dtype"] == "<f8" and pos["shape"] == [16, 3]
    assert isinstance(pos["data"], bytes) and len(pos["data"]) == 16 * 3 * 8
    assert raw["ids"]["dtype"] == "<i4" and len(raw["ids"]["data"]) == 16 * 4
    # Compact: one array header per field, not per drone.
    assert len(states.pack()) < 16 * 19 * 8 + 400


def test_drone_states_helpers():
    states = make_states(4)
    assert states.n_drones == 4
    i = states.index_of(11)
    assert states.ids[i] == 11 and 11 in states and 99 not in states
    vec = states.state_vector(11)
    assert vec.shape == (12,) and vec.dtype == np.float64
    np.testing.assert_array_equal(vec[0:3], states.position_m[i])
    np.testing.assert_array_equal(vec[3:6], states.velocity_mps[i])
    np.testing.assert_array_equal(vec[6:9], states.euler_rad[i])
    np.testing.assert_array_equal(vec[9:12], states.body_rates_radps[i])
    vec[:] = 0.0  # a copy: must not touch the message
    assert states.state_vector(11)[0] == states.position_m[i, 0]
    with pytest.raises(KeyError):
        states.index_of(99)
    with pytest.raises(KeyError):
        states.state_vector(99)


def test_messages_are_immutable_and_do_not_alias_inputs():
    pos = np.zeros((2, 3))
    states = wire.DroneStates(
        tick=0, sim_time_s=0.0, ids=[0, 1], position_m=pos, quaternion_xyzw=np.zeros((2, 4)),
        euler_rad=np.zeros((2, 3)), velocity_mps=np.zeros((2, 3)),
        body_rates_radps=np.zeros((2, 3)), mode=[2, 2],
    )
    pos[0, 0] = 5.0
    assert states.position_m[0, 0] == 0.0
    assert pos.flags.writeable  # the caller's array is untouched
    with pytest.raises(ValueError):
        states.position_m[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        states.tick = 3
    decoded = wire.DroneStates.unpack(states.pack())
    assert not decoded.position_m.flags.writeable


def test_plan_defaults_and_horizon():
    plan = make_plan(horizon=10, planes=0, reference=0)
    assert plan.horizon == 10
    no_ref = dataclasses.replace(plan)
    kwargs = {f.name: getattr(plan, f.name) for f in dataclasses.fields(plan)}
    del kwargs["reference_m"]
    assert wire.Plan(**kwargs).reference_m.shape == (0, 3)
    assert no_ref == plan


# --------------------------------------------------------------------------- construction checks


@pytest.mark.parametrize(
    "kwargs, kind",
    [
        (dict(rpm=[1.0, 2.0, math.nan, 4.0]), "nonfinite"),
        (dict(rpm=[1.0, 2.0, 3.0]), "shape"),
        (dict(rpm=[[1.0, 2.0, 3.0, 4.0]]), "shape"),
        (dict(rpm=[-1.0, 2.0, 3.0, 4.0]), "range"),
        (dict(rpm=["a", "b", "c", "d"]), "dtype"),
        (dict(rpm=[True, False, True, False]), "dtype"),
        (dict(drone_id=-3), "range"),
        (dict(drone_id=True), "field"),
        (dict(drone_id=1.0), "field"),
        (dict(tick="5"), "field"),
        (dict(seq=None), "field"),
    ],
)
def test_construction_validates(kwargs, kind):
    base = dict(drone_id=1, tick=2, rpm=[1.0, 2.0, 3.0, 4.0], seq=0)
    base.update(kwargs)
    with pytest.raises(WireError) as info:
        wire.MotorCommand(**base)
    assert info.value.kind == kind, info.value


def test_construction_cross_field_checks():
    states = make_states(3)
    with pytest.raises(WireError) as info:
        dataclasses.replace(states, ids=[1, 1, 2])
    assert info.value.kind == "range"
    with pytest.raises(WireError) as info:
        dataclasses.replace(states, position_m=np.zeros((4, 3)))
    assert info.value.kind == "shape"
    with pytest.raises(WireError) as info:
        dataclasses.replace(states, mode=[0, 1, 3])
    assert info.value.kind == "range"
    with pytest.raises(WireError) as info:
        dataclasses.replace(states, ids=[0.5, 1.0, 2.0])  # no silent float -> id truncation
    assert info.value.kind == "dtype"
    plan = make_plan(horizon=5, planes=2)
    with pytest.raises(WireError) as info:
        dataclasses.replace(plan, plane_stage=[0, 6])
    assert info.value.kind == "range"
    with pytest.raises(WireError) as info:
        dataclasses.replace(plan, dt_s=0.0)
    assert info.value.kind == "range"
    with pytest.raises(WireError) as info:
        dataclasses.replace(plan, positions_m=np.zeros((wire.MAX_HORIZON + 2, 3)),
                            velocities_mps=np.zeros((wire.MAX_HORIZON + 2, 3)))
    assert info.value.kind == "too_large"
    with pytest.raises(WireError) as info:
        make_states(wire.MAX_DRONES + 1)
    assert info.value.kind == "too_large"
    with pytest.raises(WireError) as info:
        wire.PathReply(request_id=1, status="maybe", waypoints_m=np.zeros((0, 3)), times_s=[],
                       planning_ms=0.0, algorithm="a")
    assert info.value.kind == "range"
    with pytest.raises(WireError) as info:
        wire.Event(sim_time_s=0.0, tick=0, kind="collision", drone_id=-1, text="x" * 5000)
    assert info.value.kind == "too_large"


def test_long_multibyte_strings_round_trip():
    text = "é✓" * (wire.MAX_TEXT_CHARS // 2)  # 4096 chars, 10 kB of UTF-8
    event = wire.Event(sim_time_s=0.0, tick=0, kind="join", drone_id=-1, text=text)
    assert wire.decode(event.pack()).text == text
    scenario = "[swarm]\n" + "# ✓ comment\n" * 20_000  # ~300 kB: far above MAX_TEXT_CHARS
    reply = wire.JoinReply(ok=True, reason="", run_id="r", physics_hz=240.0, control_hz=48.0,
                           clock="lockstep", tick=0, scenario_toml=scenario[:wire.MAX_SCENARIO_CHARS])
    assert wire.decode(reply.pack()) == reply


def test_limits_are_accepted_at_the_edge():
    assert make_states(wire.MAX_DRONES).n_drones == wire.MAX_DRONES
    plan = make_plan(horizon=wire.MAX_HORIZON, planes=wire.MAX_PLANES, reference=10)
    assert wire.decode(plan.pack()) == plan
    assert len(plan.pack()) < wire.MAX_MESSAGE_BYTES


# --------------------------------------------------------------------------- hostile input


def raw_of(msg: wire.Message) -> dict:
    return wire.raw_unpack(msg.pack())


def expect(payload, kind: str | tuple[str, ...], cls=None) -> WireError:
    kinds = (kind,) if isinstance(kind, str) else kind
    with pytest.raises(WireError) as info:
        (cls.unpack if cls else wire.decode)(payload)
    err = info.value
    assert err.kind in kinds, f"expected {kinds}, got {err!r}"
    assert err.kind in wire.ERROR_KINDS
    assert err.detail
    return err


def test_not_bytes_and_not_msgpack():
    expect(None, "decode")
    expect("a string", "decode")
    expect(b"", "decode")
    expect(b"\xc1", "decode")  # reserved msgpack byte
    expect(make_states(2).pack() + b"\x00", "decode")  # trailing bytes
    expect(b"\x91" * 100_000, ("decode", "too_large"))  # deeply nested lists
    expect(wire.raw_pack([1, 2, 3]), "decode")
    expect(wire.raw_pack(5), "decode")
    expect(b"\x00" * (wire.MAX_MESSAGE_BYTES + 1), "too_large")


def test_version_and_type_tags():
    good = raw_of(make_states(2))
    for version in [2, 0, -1, "1", 1.0, True, None]:
        expect(wire.raw_pack({**good, "v": version}), "version")
    no_v = dict(good)
    del no_v["v"]
    expect(wire.raw_pack(no_v), "version")
    for tag in ["nope", "", 5, None, [1], "Drone_States"]:
        expect(wire.raw_pack({**good, "type": tag}), "type")
    no_type = dict(good)
    del no_type["type"]
    expect(wire.raw_pack(no_type), "type")
    # A valid message of another type given to a specific class.
    expect(make_states(2).pack(), "type", cls=wire.MotorCommand)
    expect(wire.Control(command="shutdown").pack(), "type", cls=wire.Plan)


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: m.TYPE)
def test_missing_fields(msg):
    good = raw_of(msg)
    for f in dataclasses.fields(msg):
        body = dict(good)
        del body[f.name]
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            expect(wire.raw_pack(body), "field")
        else:
            try:
                assert wire.decode(wire.raw_pack(body)) is not None
            except wire.WireError as err:  # optional fields that come in pairs (relayed trajectories)
                assert err.kind == "shape" and f.name in ("trajectories_m", "trajectory_tick"), err


GARBAGE = [None, True, "text", b"bytes", [], [1, 2], {}, {"a": 1}, 1.5, -1, 2**63, -(2**63),
           math.nan, math.inf, -math.inf]


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: m.TYPE)
def test_every_field_with_garbage(msg):
    """Every value in every field either decodes to a valid message or raises WireError."""
    good = raw_of(msg)
    rejected = 0
    for f in dataclasses.fields(msg):
        for value in GARBAGE:
            payload = wire.raw_pack({**good, f.name: value})
            try:
                decoded = wire.decode(payload)
            except WireError as err:
                assert err.kind in wire.ERROR_KINDS
                rejected += 1
                if isinstance(value, float) and not math.isfinite(value):
                    assert err.kind in ("nonfinite", "field"), (f.name, err)
            else:
                assert type(decoded) is type(msg)
    assert rejected > 0


def array_fields(msg):
    return [f.name for f in dataclasses.fields(msg) if isinstance(getattr(msg, f.name), np.ndarray)]


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: m.TYPE)
def test_bad_arrays(msg):
    good = raw_of(msg)
    for name in array_fields(msg):
        arr = good[name]
        data, shape = arr["data"], arr["shape"]
        other = "<i4" if arr["dtype"] == "<f8" else "<f8"

        def with_arr(**changes):
            return wire.raw_pack({**good, name: {**arr, **changes}})

        expect(with_arr(dtype=other), "dtype")
        expect(with_arr(dtype=">f8"), "dtype")
        expect(with_arr(dtype=None), "dtype")
        expect(with_arr(data=data + b"\x00"), "shape")
        if data:
            expect(with_arr(data=data[:-1]), "shape")
        expect(with_arr(shape=shape + [1]), "shape")
        expect(with_arr(shape=shape[:-1]), "shape")
        expect(with_arr(shape=[-1] + shape[1:]), "shape")
        expect(with_arr(shape=[True] + shape[1:]), "shape")
        expect(with_arr(shape="3"), "shape")
        expect(with_arr(data="not bytes"), "field")
        # Per-element lists are refused (by the msgpack list limit for long arrays).
        expect(with_arr(data=list(data)), ("field", "decode"))
        # Absurd dims are refused before any allocation.
        expect(with_arr(shape=[10**12] * len(shape)), ("too_large", "shape"))
        for key in ("dtype", "shape", "data"):
            partial = dict(arr)
            del partial[key]
            expect(wire.raw_pack({**good, name: partial}), "field")
        expect(wire.raw_pack({**good, name: data}), "field")
        if arr["dtype"] == "<f8" and data:
            for bad in (math.nan, math.inf, -math.inf):
                values = np.frombuffer(data, dtype="<f8").copy()
                values[len(values) // 2] = bad
                expect(with_arr(data=values.tobytes()), "nonfinite")


def test_huge_but_consistent_arrays_are_too_large():
    n = wire.MAX_DRONES + 1
    good = raw_of(make_states(2))
    body = dict(good)
    for name in array_fields(make_states(2)):
        arr = good[name]
        cols = arr["shape"][1:]
        dtype = np.dtype(arr["dtype"])
        body[name] = {"dtype": arr["dtype"], "shape": [n] + cols,
                      "data": np.zeros([n] + cols, dtype=dtype).tobytes()}
    body["ids"] = {"dtype": "<i4", "shape": [n], "data": np.arange(n, dtype="<i4").tobytes()}
    expect(wire.raw_pack(body), "too_large")
    plan = raw_of(make_plan(horizon=2, planes=0))
    rows = wire.MAX_HORIZON + 2
    big = {"dtype": "<f8", "shape": [rows, 3], "data": bytes(rows * 24)}
    expect(wire.raw_pack({**plan, "positions_m": big, "velocities_mps": big}), "too_large")
    ev = raw_of(wire.Event(sim_time_s=0, tick=0, kind="leave", drone_id=1, text=""))
    expect(wire.raw_pack({**ev, "text": "x" * (wire.MAX_TEXT_CHARS + 1)}), "too_large")


def test_semantic_ranges_on_the_wire():
    good = raw_of(make_states(3))
    expect(wire.raw_pack({**good, "ids": {"dtype": "<i4", "shape": [3],
                                          "data": np.array([1, 1, 2], "<i4").tobytes()}}), "range")
    expect(wire.raw_pack({**good, "mode": {"dtype": "<i4", "shape": [3],
                                           "data": np.array([0, 7, 2], "<i4").tobytes()}}), "range")
    expect(wire.raw_pack({**good, "tick": -5}), "range")
    expect(wire.raw_pack({**good, "sim_time_s": -0.5}), "range")
    expect(wire.raw_pack({**good, "position_m": raw_of(make_states(4))["position_m"]}), "shape")


def test_random_bytes_never_raise_anything_but_wire_error():
    rnd = random.Random(99)
    for _ in range(3000):
        payload = bytes(rnd.getrandbits(8) for _ in range(rnd.randint(0, 64)))
        try:
            wire.decode(payload)
        except WireError as err:
            assert err.kind in wire.ERROR_KINDS


def test_mutated_valid_messages_never_raise_anything_but_wire_error():
    rnd = random.Random(7)
    seeds = [m.pack() for m in all_messages()]
    outcomes = {"ok": 0}
    for _ in range(4000):
        payload = bytearray(rnd.choice(seeds))
        op = rnd.random()
        if op < 0.4:
            for _ in range(rnd.randint(1, 4)):
                payload[rnd.randrange(len(payload))] = rnd.getrandbits(8)
        elif op < 0.7:
            del payload[rnd.randrange(len(payload)):]
        else:
            pos = rnd.randrange(len(payload))
            payload[pos:pos] = bytes(rnd.getrandbits(8) for _ in range(rnd.randint(1, 8)))
        try:
            msg = wire.decode(bytes(payload))
        except WireError as err:
            assert err.kind in wire.ERROR_KINDS
            outcomes[err.kind] = outcomes.get(err.kind, 0) + 1
        else:
            outcomes["ok"] += 1
            assert isinstance(msg, wire.Message)
            assert_same(wire.decode(msg.pack()), msg)  # whatever decodes is valid and re-encodes
    # The mutations exercise several validation paths, not only the msgpack parser.
    assert len(outcomes) >= 4, outcomes


def test_wire_error_is_a_value_error_with_kind():
    err = WireError("shape", "x: bad")
    assert isinstance(err, ValueError)
    assert (err.kind, err.detail) == ("shape", "x: bad")
    assert "shape" in str(err)


def test_pack_fields_matches_pack_and_is_validated_by_the_receiver():
    plan = make_plan()
    fields = {f.name: getattr(plan, f.name) for f in dataclasses.fields(plan)}
    assert_same(wire.Plan.unpack(wire.Plan.pack_fields(**fields)), plan)
    fields["positions_m"] = np.full((21, 3), np.nan)
    with pytest.raises(wire.WireError) as err:
        wire.Plan.unpack(wire.Plan.pack_fields(**fields))  # the sender skips checks, the receiver does not
    assert err.value.kind == "nonfinite"
    fields.pop("tick")
    with pytest.raises(wire.WireError):
        wire.Plan.pack_fields(**fields)


def test_relayed_trajectories_need_one_row_per_drone():
    with pytest.raises(wire.WireError) as err:
        dataclasses.replace(make_states(3), trajectories_m=np.zeros((2, 21, 3)), trajectory_tick=[0, 0])
    assert err.value.kind == "shape"


def test_commands_aim_at_their_own_tick_or_a_bounded_lead():
    base = dict(drone_id=1, tick=100, rpm=[1.0] * 4, seq=1)
    assert wire.MotorCommand(**base).first_tick == 100  # no aim: the answered tick itself
    assert wire.MotorCommand(**base, aim_tick=103).first_tick == 103
    assert wire.MotorCommand(**base, aim_tick=100 + wire.MAX_LEAD_TICKS).first_tick == 164
    for aim in (99, 0, 100 + wire.MAX_LEAD_TICKS + 1, -2):
        with pytest.raises(wire.WireError) as err:
            wire.MotorCommand.unpack(wire.MotorCommand.pack_fields(**base, aim_tick=aim))
        assert err.value.kind in ("range",), aim
    with pytest.raises(wire.WireError) as err:  # planned speeds are speeds: never negative
        wire.MotorCommand(**base, rpm_ahead=[[1.0, 1.0, -1.0, 1.0]])
    assert err.value.kind == "range"
    with pytest.raises(wire.WireError) as err:
        wire.MotorCommand(**base, rpm_ahead=np.ones((wire.MAX_LEAD_TICKS + 1, 4)))
    assert err.value.kind == "too_large"


def test_an_attitude_command_is_a_command_with_rows_and_a_bounded_lead():
    base = dict(drone_id=1, tick=100, thrust_n=0.26, roll_rad=0.1, pitch_rad=0.2, yaw_rate_radps=0.3, seq=1)
    cmd = wire.AttitudeCommand(**base, aim_tick=102, setpoints_ahead=[[0.3, 0.0, 0.0, 0.0]])
    assert isinstance(cmd, wire.COMMAND_TYPES) and cmd.first_tick == 102
    np.testing.assert_array_equal(cmd.rows(), [[0.26, 0.1, 0.2, 0.3], [0.3, 0.0, 0.0, 0.0]])
    assert wire.decode(cmd.pack()) == cmd
    for bad, kind in ((dict(thrust_n=-0.1), "range"), (dict(roll_rad=float("nan")), "nonfinite"),
                      (dict(aim_tick=100 + wire.MAX_LEAD_TICKS + 1), "range")):
        with pytest.raises(wire.WireError) as err:
            wire.AttitudeCommand.unpack(wire.AttitudeCommand.pack_fields(**{**base, **bad}))
        assert err.value.kind == kind, bad
    with pytest.raises(wire.WireError) as err:
        wire.AttitudeCommand(**base, setpoints_ahead=[[0.3, 0.0, float("inf"), 0.0]])
    assert err.value.kind == "nonfinite"
    with pytest.raises(wire.WireError) as err:
        dataclasses.replace(make_states(3), setpoints_flown=np.zeros((2, 4)))
    assert err.value.kind == "shape"


def test_command_lags_need_one_entry_per_drone_and_plans_a_bounded_lead():
    with pytest.raises(wire.WireError) as err:
        dataclasses.replace(make_states(3), command_lag_ticks=[0, 1])
    assert err.value.kind == "shape"
    with pytest.raises(wire.WireError) as err:
        dataclasses.replace(make_states(3), command_lag_ticks=[0, 1, -2])
    assert err.value.kind == "range"
    for lead in (-1, wire.MAX_LEAD_TICKS + 1):
        with pytest.raises(wire.WireError) as err:
            dataclasses.replace(make_plan(), lead_ticks=lead)
        assert err.value.kind == "range"


def test_plans_carry_the_solver_figures_of_the_ticks_in_between():
    earlier = np.array([[0.5, 1.0, 0.02, 0.0, 0.0, 0.0], [0.7, 0.0, -1.0, 0.01, 1.0, 0.0], [0.02, 1.0, 0.03, 0.0, 0.0, 1.0]])
    plan = dataclasses.replace(make_plan(), earlier_ticks=np.array([96, 97, 98], np.int32), earlier_stats=earlier)
    back = wire.Plan.unpack(plan.pack())
    np.testing.assert_array_equal(back.earlier_ticks, [96, 97, 98])
    np.testing.assert_array_equal(back.earlier_stats, earlier)
    assert wire.Plan.unpack(make_plan().pack()).earlier_stats.shape == (0, len(wire.EARLIER_STATS_COLUMNS))
    with pytest.raises(wire.WireError) as info:  # one row per earlier tick, and every row whole
        dataclasses.replace(make_plan(), earlier_ticks=np.array([96, 97], np.int32), earlier_stats=earlier)
    assert info.value.kind == "shape"
    with pytest.raises(wire.WireError):
        dataclasses.replace(make_plan(), earlier_ticks=np.array([96], np.int32), earlier_stats=np.zeros((1, 5)))


def test_a_plan_says_which_fallback_it_flies_as_a_field_of_its_own():
    solved = make_plan()
    assert solved.fallback == "" and wire.Plan.unpack(solved.pack()).fallback == ""
    held = dataclasses.replace(solved, status="maximum iterations reached", fallback="hold")
    back = wire.Plan.unpack(held.pack())
    assert back.fallback == "hold" and back.status == "maximum iterations reached"
    with pytest.raises(wire.WireError, match="fallback"):
        dataclasses.replace(solved, fallback="pray")
