"""Wire format of every message on the swarm bus.

This is the only module of the project that imports msgpack. Each message is a
frozen dataclass with ``pack() -> bytes`` and ``Cls.unpack(bytes)``; ``decode(bytes)``
dispatches on the type tag.

Encoding
--------
A message is one msgpack map::

    {"v": SCHEMA_VERSION, "type": "<type name>", <field>: <value>, ...}

Scalars are plain msgpack ints / floats / bools / strings. numpy arrays are one
small map per field (never per-element lists or per-drone dicts)::

    {"dtype": "<f8" | "<i4", "shape": [d0, d1, ...], "data": <raw little-endian bytes>}

Validation
----------
Construction and ``unpack`` share one validation path: field types, dtypes,
shapes (``len(data) == prod(shape) * itemsize`` and consistency of shared
dimensions such as the drone count ``n``), size limits, finiteness of every float
and value ranges. Any problem raises :class:`WireError` whose ``kind`` is one of
:data:`ERROR_KINDS`, so receivers can count rejections per kind. ``unpack`` never
raises anything else for untrusted bytes. Unknown extra map keys are ignored
(forward compatibility within one schema version).

Arrays held by messages are read-only (messages are immutable values). Arrays from
``unpack`` are zero-copy views of the received bytes.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import msgpack
import numpy as np

from swarm.core.choices import Clock, ControlCommand, ControlInterface, DroneMode, EventKind, PathStatus

__all__ = [
    "ERROR_KINDS",
    "MAX_DRONES",
    "MAX_HORIZON",
    "MAX_MESSAGE_BYTES",
    "MAX_PLANES",
    "MAX_REFERENCE_POINTS",
    "MAX_TEXT_CHARS",
    "MAX_WAYPOINTS",
    "MESSAGE_TYPES",
    "PATH_STATUSES",
    "SCHEMA_VERSION",
    "Control",
    "DroneMode",
    "DroneStates",
    "Event",
    "JoinReply",
    "JoinRequest",
    "Message",
    "MotorCommand",
    "PathReply",
    "PathRequest",
    "Plan",
    "WireError",
    "decode",
    "raw_pack",
    "raw_unpack",
]

SCHEMA_VERSION = 1

# Stable rejection kinds (used as counter labels by receivers; do not rename).
ERROR_KINDS = (
    "decode",  # not msgpack / not a map / trailing bytes / oversize blob
    "version",  # missing or unsupported "v"
    "type",  # missing, unknown or unexpected "type" tag
    "field",  # missing required field or wrong Python/msgpack type
    "dtype",  # array dtype tag differs from the schema
    "shape",  # wrong ndim, wrong fixed dimension, byte length mismatch, inconsistent dims
    "nonfinite",  # NaN or inf in a float field
    "too_large",  # dimension or string beyond the limits below
    "range",  # value outside its allowed range (negative id, unknown mode, duplicate id, ...)
    "forged",  # well formed, but on the key of another drone (raised by receivers, not by unpack)
)

MAX_MESSAGE_BYTES = 4 * 1024 * 1024  # largest legit message (a 6400-plane Plan) is ~0.4 MB
MAX_DRONES = 1024
MAX_HORIZON = 400  # MPC steps N; a Plan carries N + 1 predicted stages
MAX_PLANES = MAX_HORIZON * 16
MAX_REFERENCE_POINTS = 4096
MAX_WAYPOINTS = 4096
MAX_TEXT_CHARS = 4096
MAX_SCENARIO_CHARS = 256 * 1024
PLANES_EVERY_TICKS = 4  # an agent publishes its plan (with planes) on ticks divisible by this
MAX_EARLIER_TICKS = 64  # a plan's `earlier_*` rows: the solver figures of the ticks since the last plan
# the columns of a plan's `earlier_stats`: one row per answered tick since the agent's previous plan
EARLIER_STATS_COLUMNS = ("solve_ms", "ok", "tracking_error_m", "slack_max_m", "lead_ticks")
MAX_LEAD_TICKS = 64  # how far past the answered tick a command may aim, and its planned rpm reach
_MAX_NAME_CHARS = 64  # short tags: status, algorithm, clock, run id, ...
_MAX_INT32 = 2**31 - 1
_MAX_INT64 = 2**63 - 1

PATH_STATUSES = tuple(PathStatus)


class WireError(ValueError):
    """A message could not be encoded or decoded.

    Attributes:
        kind: one of :data:`ERROR_KINDS` (short, stable; use it as a counter label).
        detail: human-readable explanation (field name, expected vs got).
    """

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class _Dim:
    """A named, bounded array dimension shared between fields of one message."""

    name: str
    lo: int
    hi: int


_N_DRONES = _Dim("n_drones", 0, MAX_DRONES)
_N_STAGES = _Dim("n_stages", 1, MAX_HORIZON + 1)
_N_PLANES = _Dim("n_planes", 0, MAX_PLANES)
_N_REFERENCE = _Dim("n_reference", 0, MAX_REFERENCE_POINTS)
_N_WAYPOINTS = _Dim("n_waypoints", 0, MAX_WAYPOINTS)
_N_TRAJECTORY = _Dim("n_trajectory", 0, MAX_HORIZON + 1)
_N_RELAYED = _Dim("n_relayed", 0, MAX_DRONES)
_N_LAGGED = _Dim("n_lagged", 0, MAX_DRONES)
_N_FLOWN = _Dim("n_flown", 0, MAX_DRONES)
_N_SETPOINTS_FLOWN = _Dim("n_setpoints_flown", 0, MAX_DRONES)
_N_AHEAD = _Dim("n_ahead", 0, MAX_LEAD_TICKS)
_N_EARLIER = _Dim("n_earlier", 0, MAX_EARLIER_TICKS)

_F64 = np.dtype("<f8")
_I32 = np.dtype("<i4")
_DTYPE_TAGS = {_F64: "<f8", _I32: "<i4"}


class _Spec:
    """How one field is validated, encoded and decoded."""

    def coerce(self, name: str, value: Any, dims: dict[str, int]) -> Any:
        raise NotImplementedError

    def encode(self, value: Any) -> Any:
        return value

    def decode(self, name: str, raw: Any) -> Any:
        return raw


class _Int(_Spec):
    def __init__(self, lo: int = -_MAX_INT64 - 1, hi: int = _MAX_INT64) -> None:
        self.lo, self.hi = lo, hi

    def coerce(self, name, value, dims):
        # bool is an int subclass; a bool where an int is expected is a sender bug.
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise WireError("field", f"{name}: expected int, got {type(value).__name__}")
        value = int(value)
        if not self.lo <= value <= self.hi:
            raise WireError("range", f"{name}={value} outside [{self.lo}, {self.hi}]")
        return value


class _Float(_Spec):
    def __init__(self, nonneg: bool = False) -> None:
        self.nonneg = nonneg

    def coerce(self, name, value, dims):
        if isinstance(value, (bool, np.bool_)) or not isinstance(
            value, (float, int, np.floating, np.integer)
        ):
            raise WireError("field", f"{name}: expected float, got {type(value).__name__}")
        value = float(value)
        if not math.isfinite(value):
            raise WireError("nonfinite", f"{name}={value}")
        if self.nonneg and value < 0.0:
            raise WireError("range", f"{name}={value} must be >= 0")
        return value


class _Bool(_Spec):
    def coerce(self, name, value, dims):
        if not isinstance(value, (bool, np.bool_)):
            raise WireError("field", f"{name}: expected bool, got {type(value).__name__}")
        return bool(value)


class _Str(_Spec):
    def __init__(self, max_chars: int = _MAX_NAME_CHARS, choices: tuple[str, ...] | None = None):
        self.max_chars, self.choices = max_chars, choices

    def coerce(self, name, value, dims):
        if not isinstance(value, str):
            raise WireError("field", f"{name}: expected str, got {type(value).__name__}")
        if len(value) > self.max_chars:
            raise WireError("too_large", f"{name}: {len(value)} chars > {self.max_chars}")
        if self.choices is not None and value not in self.choices:
            raise WireError("range", f"{name}={value!r} not one of {', '.join(self.choices)}")
        return value


class _Array(_Spec):
    """ndarray field of fixed dtype; shape entries are ints (fixed) or shared _Dims."""

    def __init__(
        self,
        dtype: np.dtype,
        shape: tuple[int | _Dim, ...],
        lo: float | None = None,
        hi: float | None = None,
    ) -> None:
        self.dtype, self.shape, self.lo, self.hi = dtype, shape, lo, hi

    def coerce(self, name, value, dims):
        if isinstance(value, np.ndarray) and value.dtype == self.dtype and not value.flags.writeable:
            # Already an immutable array of the right dtype (from unpack or another
            # message): share it instead of copying.
            arr = value
        else:
            try:
                src = np.asarray(value)
            except (ValueError, TypeError) as exc:
                raise WireError("field", f"{name}: not array-like ({exc})") from None
            if src.dtype.kind not in ("f", "i", "u"):
                raise WireError("dtype", f"{name}: expected real numeric array, got {src.dtype}")
            if self.dtype.kind == "i" and src.dtype.kind == "f":
                # Refuse silent truncation of floats into ids / stage indices.
                raise WireError("dtype", f"{name}: expected integer array, got {src.dtype}")
            if self.dtype.kind == "i" and src.size:
                lo, hi = int(src.min()), int(src.max())
                if lo < -_MAX_INT32 - 1 or hi > _MAX_INT32:
                    raise WireError("range", f"{name}: values exceed int32")
            arr = np.array(src, dtype=self.dtype, copy=True)
            arr.setflags(write=False)
        self._check_shape(name, arr.shape, dims)
        if self.dtype.kind == "f" and arr.size and not np.isfinite(arr).all():
            raise WireError("nonfinite", f"{name} contains NaN or inf")
        if arr.size:
            if self.lo is not None and arr.min() < self.lo:
                raise WireError("range", f"{name}: min {arr.min()} < {self.lo}")
            if self.hi is not None and arr.max() > self.hi:
                raise WireError("range", f"{name}: max {arr.max()} > {self.hi}")
        return arr

    def _check_shape(self, name: str, shape: tuple[int, ...], dims: dict[str, int]) -> None:
        if len(shape) != len(self.shape):
            raise WireError("shape", f"{name}: ndim {len(shape)} != {len(self.shape)}")
        for axis, (got, want) in enumerate(zip(shape, self.shape)):
            if isinstance(want, int):
                if got != want:
                    raise WireError("shape", f"{name}: axis {axis} is {got}, expected {want}")
                continue
            if got > want.hi:
                raise WireError("too_large", f"{name}: {want.name}={got} > {want.hi}")
            if got < want.lo:
                raise WireError("shape", f"{name}: {want.name}={got} < {want.lo}")
            bound = dims.setdefault(want.name, got)
            if bound != got:
                raise WireError("shape", f"{name}: {want.name}={got} but {bound} elsewhere")

    def encode(self, value: np.ndarray) -> dict[str, Any]:
        return {
            "dtype": _DTYPE_TAGS[self.dtype],
            "shape": list(value.shape),
            "data": value.tobytes(),
        }

    def decode(self, name, raw):
        if not isinstance(raw, dict):
            raise WireError("field", f"{name}: expected array map, got {type(raw).__name__}")
        try:
            tag, shape, data = raw["dtype"], raw["shape"], raw["data"]
        except KeyError as exc:
            raise WireError("field", f"{name}: array map lacks {exc.args[0]!r}") from None
        if tag != _DTYPE_TAGS[self.dtype]:
            raise WireError("dtype", f"{name}: dtype {tag!r}, expected {_DTYPE_TAGS[self.dtype]!r}")
        if not isinstance(shape, list) or not all(
            isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape
        ):
            raise WireError("shape", f"{name}: shape must be a list of non-negative ints")
        if not isinstance(data, bytes):
            raise WireError("field", f"{name}: data must be bytes, got {type(data).__name__}")
        if len(shape) != len(self.shape):
            raise WireError("shape", f"{name}: ndim {len(shape)} != {len(self.shape)}")
        # Limits before any arithmetic on attacker-chosen dims.
        for got, want in zip(shape, self.shape):
            limit = want if isinstance(want, int) else want.hi
            if got > limit:
                kind = "shape" if isinstance(want, int) else "too_large"
                raise WireError(kind, f"{name}: shape {shape} exceeds {limit}")
        expected = math.prod(shape) * self.dtype.itemsize
        if len(data) != expected:
            raise WireError("shape", f"{name}: {len(data)} bytes for shape {shape} needs {expected}")
        return np.frombuffer(data, dtype=self.dtype).reshape(shape)


def _wire(spec: _Spec, **kwargs: Any) -> Any:
    """A dataclass field carrying its wire spec in metadata."""
    return field(metadata={"wire": spec}, **kwargs)


def _empty(*shape: int, dtype=None):
    def make() -> np.ndarray:
        arr = np.zeros(shape, dtype=_F64 if dtype is None else dtype)
        arr.setflags(write=False)
        return arr

    return make


_DRONE_ID = _Int(0, _MAX_INT32)
_TICK = _Int(0, _MAX_INT64)
_TIME_S = _Float(nonneg=True)
_VEC3 = _Array(_F64, (3,))


# --------------------------------------------------------------------------- base


_MESSAGE_TYPES: dict[str, type[Message]] = {}


class Message:
    """Base class: pack/unpack, validation on construction and array-aware equality."""

    TYPE: ClassVar[str] = ""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if cls.TYPE:
            if cls.TYPE in _MESSAGE_TYPES:
                raise RuntimeError(f"duplicate message type {cls.TYPE!r}")
            _MESSAGE_TYPES[cls.TYPE] = cls

    @classmethod
    def _field_specs(cls) -> tuple[tuple[str, _Spec, bool], ...]:
        # Computed lazily: the dataclass decorator runs after __init_subclass__.
        specs = cls.__dict__.get("_specs_cache")
        if specs is None:
            specs = tuple(
                (
                    f.name,
                    f.metadata["wire"],
                    f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING,
                )
                for f in dataclasses.fields(cls)
            )
            cls._specs_cache = specs
        return specs

    def __post_init__(self) -> None:
        dims: dict[str, int] = {}
        for name, spec, _required in self._field_specs():
            object.__setattr__(self, name, spec.coerce(name, getattr(self, name), dims))
        self._check()

    def _check(self) -> None:
        """Cross-field checks of a subclass (raise WireError)."""

    def pack(self) -> bytes:
        """Encode as one msgpack map (see module docstring)."""
        body: dict[str, Any] = {"v": SCHEMA_VERSION, "type": self.TYPE}
        for name, spec, _required in self._field_specs():
            body[name] = spec.encode(getattr(self, name))
        return raw_pack(body)

    @classmethod
    def pack_fields(cls, **fields: Any) -> bytes:
        """Encode straight from field values, skipping construction-time validation.

        For a sender's hot path (an agent publishes three messages 48+ times a second) whose values
        come from its own computation; receivers still validate everything in `unpack`. Arrays are
        converted to the schema dtype; a missing required field is still an error.
        """
        body: dict[str, Any] = {"v": SCHEMA_VERSION, "type": cls.TYPE}
        for name, spec, required in cls._field_specs():
            if name not in fields:
                if required:
                    raise WireError("field", f"{cls.TYPE}: missing field {name!r}")
                continue
            value = fields[name]
            if isinstance(spec, _Array):
                value = np.ascontiguousarray(value, dtype=spec.dtype)
            body[name] = spec.encode(value)
        return raw_pack(body)

    @classmethod
    def unpack(cls, payload: bytes):
        """Decode and validate ``payload``; raises WireError (only) on any problem."""
        body = _decode_map(payload)
        tag = body.get("type")
        if tag != cls.TYPE:
            raise WireError("type", f"expected {cls.TYPE!r}, got {tag!r}")
        return cls._from_map(body)

    @classmethod
    def _from_map(cls, body: dict[Any, Any]):
        kwargs: dict[str, Any] = {}
        for name, spec, required in cls._field_specs():
            if name not in body:
                if required:
                    raise WireError("field", f"{cls.TYPE}: missing field {name!r}")
                continue
            kwargs[name] = spec.decode(name, body[name])
        return cls(**kwargs)

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for name, _spec, _required in self._field_specs():
            a, b = getattr(self, name), getattr(other, name)
            if isinstance(a, np.ndarray):
                if a.shape != b.shape or not np.array_equal(a, b):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]  # holds arrays: not hashable


def raw_pack(obj: Any) -> bytes:
    """msgpack-encode ``obj`` without any schema (tools and tests, e.g. crafting bad input)."""
    return msgpack.packb(obj, use_bin_type=True)


def raw_unpack(payload: bytes) -> Any:
    """msgpack-decode ``payload`` with the size limits of this schema but no schema checks.

    For tools (e.g. a recorder keeping messages of unknown type); raises WireError.
    """
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("decode", f"payload must be bytes, got {type(payload).__name__}")
    if len(payload) > MAX_MESSAGE_BYTES:
        raise WireError("too_large", f"{len(payload)} bytes > {MAX_MESSAGE_BYTES}")
    try:
        body = msgpack.unpackb(
            payload,
            raw=False,
            strict_map_key=True,
            max_ext_len=0,  # no extension types in this schema
            max_array_len=64,  # only shapes are lists
            max_map_len=64,
            # Per-field string limits are enforced by the schema (in characters);
            # here only the payload bound applies.
            max_str_len=MAX_MESSAGE_BYTES,
        )
    except (ValueError, TypeError, msgpack.UnpackException) as exc:
        # ValueError covers FormatError, StackError, ExtraData, limit and UTF-8 errors.
        raise WireError("decode", f"{type(exc).__name__}: {exc}") from None
    return body


def _decode_map(payload: bytes) -> dict[Any, Any]:
    body = raw_unpack(payload)
    if not isinstance(body, dict):
        raise WireError("decode", f"top level is {type(body).__name__}, not a map")
    version = body.get("v")
    if isinstance(version, bool) or not isinstance(version, int):
        raise WireError("version", f"missing or non-int version {version!r}")
    if version != SCHEMA_VERSION:
        raise WireError("version", f"schema version {version}, this build speaks {SCHEMA_VERSION}")
    return body


def decode(payload: bytes) -> Message:
    """Decode any message, dispatching on its ``"type"`` tag; raises WireError only."""
    body = _decode_map(payload)
    tag = body.get("type")
    cls = _MESSAGE_TYPES.get(tag) if isinstance(tag, str) else None
    if cls is None:
        raise WireError("type", f"unknown message type {tag!r}")
    return cls._from_map(body)


# --------------------------------------------------------------------------- messages


@dataclass(frozen=True, eq=False)
class DroneStates(Message):
    """States of all drones at one world tick (published on ``keys.states``).

    Row i of every array describes drone ``ids[i]``; ``n`` drones (0 <= n <= 1024).
    """

    TYPE: ClassVar[str] = "drone_states"

    tick: int = _wire(_TICK)  # physics tick counter
    sim_time_s: float = _wire(_TIME_S)
    ids: np.ndarray = _wire(_Array(_I32, (_N_DRONES,), lo=0))  # (n,) drone ids, unique
    position_m: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) world frame
    quaternion_xyzw: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 4)))  # (n,4) body->world
    euler_rad: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) Z-Y-X: roll, pitch, yaw
    velocity_mps: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) world frame
    body_rates_radps: np.ndarray = _wire(_Array(_F64, (_N_DRONES, 3)))  # (n,3) body frame p,q,r
    mode: np.ndarray = _wire(_Array(_I32, (_N_DRONES,), lo=0, hi=int(max(DroneMode))))  # (n,) DroneMode
    # The agents' predicted positions, relayed by the world: row i is drone ids[i]'s prediction made
    # at tick trajectory_tick[i] (stage 0 = that tick; -1: none). Either n rows or none at all.
    trajectories_m: np.ndarray = _wire(_Array(_F64, (_N_RELAYED, _N_TRAJECTORY, 3)),
                                       default_factory=_empty(0, 0, 3))  # (n, T, 3) world
    trajectory_tick: np.ndarray = _wire(_Array(_I32, (_N_RELAYED,), lo=-1),
                                        default_factory=_empty(0, dtype=_I32))  # (n,)
    # How late each drone's latest command arrived: the world tick it came in for minus the tick it
    # answers (0: in time for its own tick; -1: none yet). Agents plan this many ticks ahead.
    command_lag_ticks: np.ndarray = _wire(_Array(_I32, (_N_LAGGED,), lo=-1),
                                          default_factory=_empty(0, dtype=_I32))  # (n,) or none
    # (n, 4) or none: the motor speeds the world flew in the step that led to these states, rev/min
    # (the command's, a planned row, or the hover-hold's): what an agent's estimator should assume
    rpm_flown: np.ndarray = _wire(_Array(_F64, (_N_FLOWN, 4), lo=0.0), default_factory=_empty(0, 4))
    # (n, 4) or none: the setpoints [thrust_n, roll_rad, pitch_rad, yaw_rate_radps] each drone's
    # attitude loop flew in that step (an attitude_command's, or the hover-hold's); zeros for a drone
    # flown by motor_command
    setpoints_flown: np.ndarray = _wire(_Array(_F64, (_N_SETPOINTS_FLOWN, 4)), default_factory=_empty(0, 4))

    def _check(self) -> None:
        if self.trajectories_m.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "trajectories_m: needs one row per drone, or none")
        if self.command_lag_ticks.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "command_lag_ticks: needs one entry per drone, or none")
        if self.rpm_flown.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "rpm_flown: needs one row per drone, or none")
        if self.setpoints_flown.shape[0] not in (0, self.ids.shape[0]):
            raise WireError("shape", "setpoints_flown: needs one row per drone, or none")
        if len(np.unique(self.ids)) != len(self.ids):
            raise WireError("range", "ids: duplicate drone ids")

    @property
    def n_drones(self) -> int:
        return int(self.ids.shape[0])

    def __contains__(self, drone_id: int) -> bool:
        return bool((self.ids == drone_id).any())

    def index_of(self, drone_id: int) -> int:
        """Row of ``drone_id`` in every array; raises KeyError if absent."""
        rows = np.flatnonzero(self.ids == drone_id)
        if rows.size == 0:
            raise KeyError(drone_id)
        return int(rows[0])

    def state_vector(self, drone_id: int) -> np.ndarray:
        """(12,) float64 ``[position_m(3), velocity_mps(3), euler_rad(3), body_rates_radps(3)]``.

        Position/velocity in world frame, Euler Z-Y-X (roll, pitch, yaw), body rates in
        body frame. Returns a new writable array; raises KeyError if absent.
        """
        i = self.index_of(drone_id)
        return np.concatenate(
            (self.position_m[i], self.velocity_mps[i], self.euler_rad[i], self.body_rates_radps[i])
        )


class _AimedCommand:
    """What both command kinds share: the tick they answer and the tick they aim at."""

    tick: int
    aim_tick: int

    def _check(self) -> None:
        if self.aim_tick != -1 and not self.tick <= self.aim_tick <= self.tick + MAX_LEAD_TICKS:
            raise WireError("range", f"aim_tick={self.aim_tick} must be -1 or within {MAX_LEAD_TICKS} ticks "
                                     f"from tick={self.tick} on")

    @property
    def first_tick(self) -> int:
        """The tick at whose step the first row is flown."""
        return self.tick if self.aim_tick < 0 else self.aim_tick


@dataclass(frozen=True, eq=False)
class MotorCommand(_AimedCommand, Message):
    """Motor speeds from one agent (``keys.command``), answering state tick ``tick``."""

    TYPE: ClassVar[str] = "motor_command"
    INTERFACE: ClassVar[ControlInterface] = ControlInterface.MOTORS

    drone_id: int = _wire(_DRONE_ID)
    tick: int = _wire(_TICK)  # the DroneStates.tick this command answers
    rpm: np.ndarray = _wire(_Array(_F64, (4,), lo=0.0))  # (4,) motor speeds, rev/min
    seq: int = _wire(_Int(0))  # per-agent sequence number
    # (T, 3) the agent's predicted positions, stage 0 = tick; the world relays them to every agent
    trajectory_m: np.ndarray = _wire(_Array(_F64, (_N_TRAJECTORY, 3)), default_factory=_empty(0, 3))
    # The tick whose step rpm are for (-1: tick itself). An agent whose commands arrive d ticks late
    # aims at tick + d; the world never flies them before that tick.
    aim_tick: int = _wire(_Int(-1, _MAX_INT64), default=-1)
    # (K, 4) the planned motor speeds for the K ticks after the aimed one, rev/min: the world flies
    # them while the next command is late or lost
    rpm_ahead: np.ndarray = _wire(_Array(_F64, (_N_AHEAD, 4), lo=0.0), default_factory=_empty(0, 4))

    def rows(self) -> np.ndarray:
        """(1 + K, 4) rpm for the first tick and the K after it."""
        # (concatenate, not vstack: the world calls this for every command, and vstack's wrappers cost more)
        return np.concatenate((self.rpm[None, :], self.rpm_ahead)) if len(self.rpm_ahead) else self.rpm[None, :]


@dataclass(frozen=True, eq=False)
class AttitudeCommand(_AimedCommand, Message):
    """Setpoints for the drone's own attitude loop from one agent (``keys.command``), answering state
    tick ``tick``: collective thrust along body z, Z-Y-X roll and pitch, body yaw rate."""

    TYPE: ClassVar[str] = "attitude_command"
    INTERFACE: ClassVar[ControlInterface] = ControlInterface.ATTITUDE

    drone_id: int = _wire(_DRONE_ID)
    tick: int = _wire(_TICK)  # the DroneStates.tick this command answers
    thrust_n: float = _wire(_Float(nonneg=True))  # N
    roll_rad: float = _wire(_Float())
    pitch_rad: float = _wire(_Float())
    yaw_rate_radps: float = _wire(_Float())
    seq: int = _wire(_Int(0))  # per-agent sequence number
    # (T, 3) the agent's predicted positions, stage 0 = tick; the world relays them to every agent
    trajectory_m: np.ndarray = _wire(_Array(_F64, (_N_TRAJECTORY, 3)), default_factory=_empty(0, 3))
    # the tick whose step the setpoint is for (-1: tick itself), as in motor_command
    aim_tick: int = _wire(_Int(-1, _MAX_INT64), default=-1)
    # (K, 4) planned setpoints [thrust_n, roll_rad, pitch_rad, yaw_rate_radps] for the K ticks after
    # the aimed one: the world flies them while the next command is late or lost
    setpoints_ahead: np.ndarray = _wire(_Array(_F64, (_N_AHEAD, 4)), default_factory=_empty(0, 4))

    @property
    def setpoint(self) -> np.ndarray:
        """(4,) [thrust_n, roll_rad, pitch_rad, yaw_rate_radps]."""
        return np.array([self.thrust_n, self.roll_rad, self.pitch_rad, self.yaw_rate_radps])

    def rows(self) -> np.ndarray:
        """(1 + K, 4) setpoints for the first tick and the K after it."""
        first = self.setpoint[None, :]
        return np.concatenate((first, self.setpoints_ahead)) if len(self.setpoints_ahead) else first


COMMAND_TYPES: tuple[type[MotorCommand] | type[AttitudeCommand], ...] = (MotorCommand, AttitudeCommand)
"""What an agent may send on ``keys.command``."""


@dataclass(frozen=True, eq=False)
class Plan(Message):
    """An agent's MPC solution (``keys.plan``): prediction, separating planes, solver stats.

    ``N + 1`` predicted stages (N <= 400), ``M`` planes (M <= 6400), ``R`` reference points.
    Plane j constrains stage ``plane_stage[j]``: ``normal . p <= offset + slack`` against
    neighbour ``plane_neighbour[j]``.
    """

    TYPE: ClassVar[str] = "plan"

    drone_id: int = _wire(_DRONE_ID)
    tick: int = _wire(_TICK)  # state tick the plan was computed from
    sim_time_s: float = _wire(_TIME_S)
    dt_s: float = _wire(_Float())  # stage spacing, > 0
    positions_m: np.ndarray = _wire(_Array(_F64, (_N_STAGES, 3)))  # (N+1,3) world
    velocities_mps: np.ndarray = _wire(_Array(_F64, (_N_STAGES, 3)))  # (N+1,3) world
    plane_normals: np.ndarray = _wire(_Array(_F64, (_N_PLANES, 3)))  # (M,3) unit, world
    plane_offsets: np.ndarray = _wire(_Array(_F64, (_N_PLANES,)))  # (M,) m
    plane_stage: np.ndarray = _wire(_Array(_I32, (_N_PLANES,), lo=0))  # (M,) stage index
    plane_neighbour: np.ndarray = _wire(_Array(_I32, (_N_PLANES,), lo=0))  # (M,) drone id
    slack_m: np.ndarray = _wire(_Array(_F64, (_N_PLANES,), lo=0.0))  # (M,) m
    solve_ms: float = _wire(_Float(nonneg=True))
    qp_iterations: int = _wire(_Int(0))
    status: str = _wire(_Str())  # short solver status, e.g. "solved"
    goal_m: np.ndarray = _wire(_VEC3)  # (3,) world
    reference_m: np.ndarray = _wire(
        _Array(_F64, (_N_REFERENCE, 3)), default_factory=_empty(0, 3)
    )  # (R,3) world, may be empty
    # stage 0 of positions/velocities/reference is tick + lead_ticks: an agent whose commands arrive
    # late plans from the state it predicts for the tick they will be flown
    lead_ticks: int = _wire(_Int(0, MAX_LEAD_TICKS), default=0)
    # the solver figures of the ticks answered since the previous plan (which were not published):
    # earlier_stats row k (EARLIER_STATS_COLUMNS; tracking_error_m -1 when there was no reference)
    # belongs to tick earlier_ticks[k]
    earlier_ticks: np.ndarray = _wire(_Array(_I32, (_N_EARLIER,), lo=0), default_factory=_empty(0, dtype=_I32))
    earlier_stats: np.ndarray = _wire(_Array(_F64, (_N_EARLIER, len(EARLIER_STATS_COLUMNS))),
                                      default_factory=_empty(0, len(EARLIER_STATS_COLUMNS)))

    def _check(self) -> None:
        if self.dt_s <= 0.0:
            raise WireError("range", f"dt_s={self.dt_s} must be > 0")
        if self.plane_stage.size and self.plane_stage.max() >= self.positions_m.shape[0]:
            raise WireError("range", "plane_stage refers past the last predicted stage")

    @property
    def horizon(self) -> int:
        """N, the number of MPC steps (positions has N + 1 rows)."""
        return int(self.positions_m.shape[0]) - 1


@dataclass(frozen=True, eq=False)
class JoinRequest(Message):
    """Agent -> world query on ``keys.join``: spawn drone ``drone_id`` at ``start_m``."""

    TYPE: ClassVar[str] = "join_request"

    drone_id: int = _wire(_DRONE_ID)
    start_m: np.ndarray = _wire(_VEC3)  # (3,) world
    goal_m: np.ndarray = _wire(_VEC3)  # (3,) world
    pid: int = _wire(_Int(0))  # agent OS process id (diagnostics)
    host: str = _wire(_Str(255))


@dataclass(frozen=True, eq=False)
class JoinReply(Message):
    """World -> agent reply to a JoinRequest; ``reason`` explains a refusal."""

    TYPE: ClassVar[str] = "join_reply"

    ok: bool = _wire(_Bool())
    reason: str = _wire(_Str(MAX_TEXT_CHARS))
    run_id: str = _wire(_Str())
    physics_hz: float = _wire(_Float(nonneg=True))
    control_hz: float = _wire(_Float(nonneg=True))
    clock: str = _wire(_Str(choices=tuple(Clock)))  # the world's clock
    tick: int = _wire(_TICK)  # world tick at the time of the reply
    scenario_toml: str = _wire(_Str(MAX_SCENARIO_CHARS), default="")  # the run's resolved scenario
    # the agent's key, hex (swarm.protocol.auth): its commands and its ready and leave events carry
    # HMAC-SHA256(key, payload)[:16] as their zenoh attachment, or the world takes them as forged
    drone_key_hex: str = _wire(_Str(2 * 64), default="")


@dataclass(frozen=True, eq=False)
class PathRequest(Message):
    """Agent -> planner query on ``keys.planner``."""

    TYPE: ClassVar[str] = "path_request"

    drone_id: int = _wire(_DRONE_ID)
    start_m: np.ndarray = _wire(_VEC3)  # (3,) world
    goal_m: np.ndarray = _wire(_VEC3)  # (3,) world
    algorithm: str = _wire(_Str())  # e.g. "astar"
    max_speed_mps: float = _wire(_Float(nonneg=True))  # for timing the waypoints
    request_id: int = _wire(_Int(0))  # echoed in the reply


@dataclass(frozen=True, eq=False)
class PathReply(Message):
    """Planner -> agent reply: ``W`` timed waypoints (empty unless status == "ok")."""

    TYPE: ClassVar[str] = "path_reply"

    request_id: int = _wire(_Int(0))
    status: str = _wire(_Str(choices=PATH_STATUSES))
    waypoints_m: np.ndarray = _wire(_Array(_F64, (_N_WAYPOINTS, 3)))  # (W,3) world
    times_s: np.ndarray = _wire(_Array(_F64, (_N_WAYPOINTS,)))  # (W,) from start of the path
    planning_ms: float = _wire(_Float(nonneg=True))
    algorithm: str = _wire(_Str())


@dataclass(frozen=True, eq=False)
class Event(Message):
    """Something worth logging (``keys.events``): collision, join, shutdown, ..."""

    TYPE: ClassVar[str] = "event"

    sim_time_s: float = _wire(_TIME_S)
    tick: int = _wire(_TICK)
    kind: str = _wire(_Str(choices=tuple(EventKind)))  # swarm.core.choices.EventKind, e.g. "collision"
    drone_id: int = _wire(_Int(-1, _MAX_INT32))  # -1 when no drone is concerned
    text: str = _wire(_Str(MAX_TEXT_CHARS))


@dataclass(frozen=True, eq=False)
class Control(Message):
    """Run control on ``keys.control``; ``command`` is e.g. "shutdown"."""

    TYPE: ClassVar[str] = "control"

    command: str = _wire(_Str(choices=tuple(ControlCommand)))
    reason: str = _wire(_Str(MAX_TEXT_CHARS), default="")


MESSAGE_TYPES: dict[str, type[Message]] = _MESSAGE_TYPES
