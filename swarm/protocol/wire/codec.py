"""The wire codec: how every message on the swarm bus is encoded, validated and decoded.

This is the only module of the project that imports msgpack. Each message (the classes in
swarm.protocol.wire.messages) is a frozen dataclass over :class:`Message` with ``pack() -> bytes``
and ``Cls.unpack(bytes)``; ``decode(bytes)`` dispatches on the type tag.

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
_MAX_NAME_CHARS = 64  # short tags: status, algorithm, clock, run id, ...
_MAX_INT32 = 2**31 - 1
_MAX_INT64 = 2**63 - 1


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
