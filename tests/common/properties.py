"""Hypothesis strategies for Kobo's messages, built from the limits every type declares.

:func:`valid` gives any valid instance of a message type (every field within its declared
limits, arrays with consistent named dimensions); :func:`hostile_payload` gives what an
outside client might send on a key instead: garbage bytes, other types, NaN and huge
values, over-long strings and subjects, lying array shapes, deep nesting, unknown fields.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec
import msgspec.inspect as mi
import numpy as np
from hypothesis import strategies as st

from kobo.common import messages as m
from kobo.common.limits import CHUNK_PATTERN, DIMENSIONS, Shape

__all__ = ["MESSAGE_TYPES", "hostile_payload", "valid"]

MESSAGE_TYPES: tuple[type, ...] = tuple(m.Message.__args__)  # type: ignore[attr-defined]
# Small draws keep examples fast; the limits themselves are tested in test_limits.py.
_SMALL_DIMS = {"T": 12, "K": 4, "M": 6, "S": 5, "D": 4}


def _float(t: mi.FloatType) -> st.SearchStrategy[float]:
    lo = t.ge if t.ge is not None else (t.gt if t.gt is not None else -1e6)
    hi = t.le if t.le is not None else (t.lt if t.lt is not None else 1e6)
    return st.floats(
        float(lo),
        float(hi),
        allow_nan=False,
        allow_infinity=False,
        exclude_min=t.gt is not None,
        exclude_max=t.lt is not None,
    )


def _strategy(t: mi.Type, dims: dict[str, int]) -> st.SearchStrategy[Any]:
    if isinstance(t, mi.Metadata):
        spec = (t.extra or {}).get("shape")
        if isinstance(spec, Shape):
            return _array(spec, dims)
        return _strategy(t.type, dims)
    if isinstance(t, mi.FloatType):
        return _float(t)
    if isinstance(t, mi.IntType):
        lo = t.ge if t.ge is not None else -(2**31)
        hi = t.le if t.le is not None else 2**31
        return st.integers(max(int(lo), -(2**31)), min(int(hi), 2**31))
    if isinstance(t, mi.StrType):
        if t.pattern:
            optional = "?" in t.pattern.split("]")[-1] or t.pattern.startswith("^(?:")
            chunk = st.from_regex(rf"\A{CHUNK_PATTERN}\Z")
            return st.one_of(st.just(""), chunk) if optional else chunk
        return st.text(max_size=min(t.max_length or 20, 20))
    if isinstance(t, mi.BoolType):
        return st.booleans()
    if isinstance(t, mi.NoneType):
        return st.none()
    if isinstance(t, mi.LiteralType):
        return st.sampled_from(list(t.values))
    if isinstance(t, mi.TupleType):
        return st.tuples(*(_strategy(i, dims) for i in t.item_types))
    if isinstance(t, mi.VarTupleType):
        size = min(t.max_length or 8, 8)
        return st.lists(_strategy(t.item_type, dims), max_size=size).map(tuple)
    if isinstance(t, mi.DictType):
        return st.dictionaries(
            _strategy(t.key_type, dims), _strategy(t.value_type, dims), max_size=3
        )
    if isinstance(t, mi.UnionType):
        return st.one_of(*(_strategy(member, dims) for member in t.types))
    raise TypeError(f"no strategy for {t}")


def _array(spec: Shape, dims: dict[str, int]) -> st.SearchStrategy[m.NDArray]:
    shape = tuple(d if isinstance(d, int) else dims[d] for d in spec.dims)
    n = math.prod(shape)
    if spec.kind == "i":
        values = st.lists(st.integers(-1000, 1000), min_size=n, max_size=n)
        return values.map(lambda v: m.NDArray.of(np.array(v).reshape(shape), dtype=np.int64))
    values = st.lists(st.floats(-10.0, 10.0), min_size=n, max_size=n)
    return values.map(lambda v: m.NDArray.of(np.array(v, dtype=float).reshape(shape)))


@st.composite
def valid(draw: st.DrawFn, message_type: type) -> msgspec.Struct:
    """Any valid ``message_type``: every field within its declared limits."""
    info = mi.type_info(message_type)
    assert isinstance(info, mi.StructType)
    dims = {name: draw(st.integers(1, limit)) for name, limit in _SMALL_DIMS.items()}
    dims.update({f"D{s}": draw(st.integers(1, _SMALL_DIMS["D"])) for s in ("h", "r")})
    assert set(_SMALL_DIMS) == set(DIMENSIONS)
    fields = {}
    for f in info.fields:
        if f.required or draw(st.booleans()):
            fields[f.name] = draw(_strategy(f.type, dims))
    return message_type(**fields)  # type: ignore[no-any-return]


_JUNK = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.just(float("nan")),
    st.just(1e300),
    st.integers(min_value=-(2**63), max_value=2**64 - 1),
    st.text(min_size=0, max_size=300),
    st.just("a b"),
    st.just("x" * 300),
    st.binary(max_size=64),
    st.none(),
    st.lists(st.integers(-(2**63), 2**63 - 1), max_size=4),
)


@st.composite
def hostile_payload(draw: st.DrawFn) -> bytes:
    """What an outside client might put on any key."""
    kind = draw(st.sampled_from(["garbage", "field", "shape", "deep", "other", "unknown"]))
    if kind == "garbage":
        return draw(st.binary(max_size=256))
    base = draw(valid(draw(st.sampled_from(MESSAGE_TYPES))))
    fields: dict[str, Any] = msgspec.to_builtins(base)
    names = [k for k in fields if k != "type"]
    if kind == "field" and names:
        fields[draw(st.sampled_from(names))] = draw(_JUNK)
    elif kind == "shape":
        arrays = [k for k in names if isinstance(getattr(base, k), m.NDArray)]
        if arrays:
            name = draw(st.sampled_from(arrays))
            data, dtype, _ = fields[name]
            shape = draw(st.lists(st.integers(0, 2**40), min_size=0, max_size=5))
            fields[name] = [data, draw(st.sampled_from([dtype, "<f4", "|b1", "zz", "<M8"])), shape]
    elif kind == "deep":
        fields["junk"] = []
        return (
            msgspec.msgpack.encode(fields)[:-1] + b"\x91" * draw(st.integers(500, 3000)) + b"\xc0"
        )
    elif kind == "unknown":
        fields[draw(st.text(max_size=10))] = draw(_JUNK)
    elif kind == "other":
        fields["type"] = draw(st.sampled_from(["nope@1", "wrist_pose@2", ""]))
    return msgspec.msgpack.encode(fields)
