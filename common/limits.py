"""The limits every bus message declares, and the checks that enforce them on decode.

One validation boundary (issue 11): a payload that crosses the bus is checked once, when
:class:`~kobo.common.bus.Bus` decodes it, against what its type declares here. A message that
fails is counted as malformed, logged (rate-limited) and dropped: no consumer ever sees it.

What a field of a message in :mod:`kobo.common.messages` may be:

- a scalar alias below: :data:`Real` (finite, |x| <= 1e9), :data:`Stamp` (a clock reading,
  |t| <= 4e9 s so that int64 nanoseconds hold it), :data:`NonNegative`, :data:`Unit`
  ([0, 1]), :data:`Distance` (>= 0, ``inf`` allowed for "nothing near"), :data:`Int`,
  :data:`Count`, :data:`Index` (>= -1), :data:`Name` (<= 64 characters), :data:`Text`
  (<= 4096), :data:`Subject` (a key chunk, :data:`CHUNK_PATTERN`), :data:`OptionalSubject`
  (a chunk or ""); NaN fails every float bound, so a NaN never reaches a consumer;
- a fixed tuple of them (:data:`Vec3`, :data:`Quat`), or a bounded one (:data:`Joints`,
  :data:`Vector`, :data:`Names`, :data:`Ids`, :data:`Details`);
- ``bool`` or a ``Literal`` vocabulary;
- an array: ``Annotated[NDArray, shape("T", 3)]`` -- float64 (or ``kind="i"``), the given
  rank, each named dimension at most :data:`DIMENSIONS` [name] and the same length in every
  field of one message, integer dimensions exact, and finite values.

``tests/common/test_limits.py`` walks every message type and fails on a field that declares
no limits (a bare ``float``, ``str``, ``int``, unbounded tuple, or an array without a shape),
so a new type cannot be added without them.

Sizes: a payload larger than :data:`MAX_PAYLOAD_BYTES` is refused by zenoh itself
(``transport/link/rx/max_message_size`` in Kobo's defaults) and, should a user's zenoh config
raise that, by the bus before decoding. Depth: typed decoding follows the schema, but
msgspec skips unknown fields recursively, so a deeply nested unknown field raises
``RecursionError``; the bus counts it (and ``MemoryError``) as malformed like any other.
"""

from __future__ import annotations

import math
import re
import typing
from dataclasses import dataclass
from typing import Annotated, Any

import msgspec
import numpy as np

__all__ = [
    "CHUNK_PATTERN",
    "DIMENSIONS",
    "MAX_KEY_LENGTH",
    "MAX_PAYLOAD_BYTES",
    "Count",
    "Details",
    "Distance",
    "Ids",
    "Index",
    "Int",
    "Joints",
    "Name",
    "Names",
    "NonNegative",
    "OptionalSubject",
    "Quat",
    "Real",
    "Shape",
    "SignedDistance",
    "Stamp",
    "Subject",
    "Text",
    "Unit",
    "Vec3",
    "Vector",
    "check_arrays",
    "shape",
    "valid_key",
]

# A key chunk: a subject, a cell, a service name. The same pattern names files derived from
# subjects, so it must be a safe file name on every system: no separators, no spaces, no
# leading dot or dash, at most 64 characters.
CHUNK_PATTERN = r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}"
_KEY = re.compile(rf"{CHUNK_PATTERN}(?:/{CHUNK_PATTERN}){{0,15}}")
MAX_KEY_LENGTH = 512
# Largest payload the bus accepts. The biggest legitimate message is a long demonstration:
# 20 000 samples x (3 + 7) float64 = 1.6 MB; predictions are ~24 KB.
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024
# Upper bounds of the named array dimensions (the letters of the messages' docstrings).
DIMENSIONS: dict[str, int] = {
    "T": 20_000,  # samples of a trajectory or demonstration (133 s at 150 Hz)
    "K": 256,  # goals, skill components
    "M": 1_000,  # particles
    "S": 200,  # prediction steps
    "D": 32,  # dimensions of a sample (Dh human, Dr robot)
}

_MAX_REAL = 1e9
_MAX_STAMP_S = 4e9  # 4e18 ns: below int64's 9.2e18 (rerun's set_time, numpy datetimes)
_MAX_INT = 2**53  # exact in a float64 and in JSON

Real = Annotated[float, msgspec.Meta(ge=-_MAX_REAL, le=_MAX_REAL)]
Stamp = Annotated[float, msgspec.Meta(ge=-_MAX_STAMP_S, le=_MAX_STAMP_S)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0, le=_MAX_REAL)]
Unit = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
Distance = Annotated[float, msgspec.Meta(ge=0.0)]  # inf: nothing near; NaN refused
# A clearance between bodies: negative when they overlap (the depth), inf: nothing near
SignedDistance = Annotated[float, msgspec.Meta(ge=-_MAX_REAL)]
Int = Annotated[int, msgspec.Meta(ge=-_MAX_INT, le=_MAX_INT)]
Count = Annotated[int, msgspec.Meta(ge=0, le=_MAX_INT)]
Index = Annotated[int, msgspec.Meta(ge=-1, le=_MAX_INT)]
Name = Annotated[str, msgspec.Meta(max_length=64)]
Text = Annotated[str, msgspec.Meta(max_length=4096)]
Subject = Annotated[str, msgspec.Meta(pattern=rf"^{CHUNK_PATTERN}\Z")]
OptionalSubject = Annotated[str, msgspec.Meta(pattern=rf"^(?:{CHUNK_PATTERN})?\Z")]
Vec3 = tuple[Real, Real, Real]
Quat = tuple[Real, Real, Real, Real]
Joints = Annotated[tuple[Real, ...], msgspec.Meta(max_length=7)]  # (7,), () when absent
Vector = Annotated[tuple[Real, ...], msgspec.Meta(max_length=256)]  # (K,) or (actions,)
Ids = Annotated[tuple[Int, ...], msgspec.Meta(max_length=256)]
Names = Annotated[tuple[Name, ...], msgspec.Meta(max_length=256)]
Details = Annotated[dict[Name, Text], msgspec.Meta(max_length=32)]


@dataclass(frozen=True, slots=True)
class Shape:
    """What an array field may hold: ``dims`` names (bounded by :data:`DIMENSIONS` on their
    first letter) or exact lengths, and the dtype kind (``"f"`` float64, ``"i"`` int64)."""

    dims: tuple[str | int, ...]
    kind: str = "f"

    def __post_init__(self) -> None:
        for d in self.dims:
            if isinstance(d, str) and d[:1] not in DIMENSIONS:
                raise ValueError(f"dimension {d!r} has no bound in DIMENSIONS")
        if self.kind not in ("f", "i"):
            raise ValueError(f"array kind {self.kind!r} must be 'f' or 'i'")


def shape(*dims: str | int, kind: str = "f") -> msgspec.Meta:
    """The annotation of an array field: ``Annotated[NDArray, shape("T", 3)]``."""
    return msgspec.Meta(extra={"shape": Shape(tuple(dims), kind)})


_DTYPES = {"f": np.dtype(np.float64), "i": np.dtype(np.int64)}


def _unwrap_shape(annotation: Any) -> Shape | None:
    """The :class:`Shape` of an ``Annotated[NDArray, shape(...)] (| None)`` annotation."""
    for arg in getattr(annotation, "__args__", ()) or ():
        found = _unwrap_shape(arg)
        if found is not None:
            return found
    for meta in getattr(annotation, "__metadata__", ()):
        extra = getattr(meta, "extra", None)
        found = extra.get("shape") if isinstance(extra, dict) else None
        if isinstance(found, Shape):
            return found
    return None


_SPECS: dict[type, tuple[tuple[str, Shape], ...]] = {}


def _specs(cls: type) -> tuple[tuple[str, Shape], ...]:
    specs = _SPECS.get(cls)
    if specs is None:
        hints = typing.get_type_hints(cls, include_extras=True)
        found = ((name, _unwrap_shape(hints[name])) for name in cls.__struct_fields__)  # type: ignore[attr-defined]
        specs = _SPECS[cls] = tuple((name, s) for name, s in found if s is not None)
    return specs


def check_arrays(message: Any) -> None:
    """ValueError unless every array field of ``message`` fits its declared :class:`Shape`.

    Called by :func:`kobo.common.messages.decode` on every decoded message.
    """
    lengths: dict[str, int] = {}
    for name, spec in _specs(type(message)):
        array = getattr(message, name)
        if array is None:
            continue
        try:
            dtype = np.dtype(array.dtype)
        except TypeError as exc:
            raise ValueError(f"{name}: dtype {array.dtype!r} is not a numpy dtype") from exc
        want = _DTYPES[spec.kind]
        if dtype.kind != want.kind or dtype.itemsize != want.itemsize:
            raise ValueError(f"{name}: dtype {array.dtype!r} is not {want.name}")
        dims = tuple(array.shape)
        if len(dims) != len(spec.dims):
            raise ValueError(f"{name}: rank {len(dims)} is not {len(spec.dims)}")
        for axis, (size, bound) in enumerate(zip(dims, spec.dims, strict=True)):
            if isinstance(bound, int):
                if size != bound:
                    raise ValueError(f"{name}: axis {axis} has {size}, not {bound}")
                continue
            limit = DIMENSIONS[bound[0]]
            if size > limit:
                raise ValueError(f"{name}: {bound} = {size} exceeds {limit}")
            if lengths.setdefault(bound, size) != size:
                raise ValueError(f"{name}: {bound} = {size}, elsewhere {lengths[bound]}")
        if len(array.data) != math.prod(dims) * dtype.itemsize:
            raise ValueError(f"{name}: {len(array.data)} bytes do not fit shape {dims}")
        if spec.kind == "f" and not np.isfinite(np.frombuffer(array.data, dtype=dtype)).all():
            raise ValueError(f"{name}: values must be finite")


def valid_key(key: str) -> bool:
    """True when every chunk of ``key`` matches :data:`CHUNK_PATTERN` (and it is not long).

    Data keys are built by :class:`~kobo.common.keys.Keys` from valid chunks; a key from an
    outside client that is not (``mocap/a b/wrist``, a 300-character subject) is refused
    before anything derives state, file names or trackers from it.
    """
    return len(key) <= MAX_KEY_LENGTH and _KEY.fullmatch(key) is not None
