"""The validation boundary: every message type declares limits, and decoding enforces them."""

from __future__ import annotations

from typing import Any, get_args

import msgspec
import msgspec.inspect as mi
import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.bus import MalformedError, decode_sample
from kobo.common.keys import CHUNK_PATTERN, Keys
from kobo.common.limits import DIMENSIONS, MAX_PAYLOAD_BYTES, Shape, valid_key

KEY = Keys().wrist("alice").key


def _tagged_types() -> list[type]:
    found: list[type] = []
    todo: list[type] = [m._Msg]
    while todo:
        for sub in todo.pop().__subclasses__():
            found.append(sub)
            todo.append(sub)
    return found


def unbounded(t: mi.Type, where: str) -> list[str]:
    """Paths below ``where`` whose values have no declared limit."""
    if isinstance(t, mi.Metadata):
        extra = t.extra or {}
        if isinstance(t.type, mi.StructType) and t.type.cls is m.NDArray:
            return [] if isinstance(extra.get("shape"), Shape) else [f"{where}: array, no shape"]
        return unbounded(t.type, where)
    if isinstance(t, mi.FloatType):
        bounded = t.ge is not None or t.gt is not None or t.le is not None or t.lt is not None
        return [] if bounded else [f"{where}: float without bounds (NaN gets through)"]
    if isinstance(t, mi.IntType):
        both = (t.ge is not None or t.gt is not None) and (t.le is not None or t.lt is not None)
        return [] if both else [f"{where}: int without bounds"]
    if isinstance(t, mi.StrType):
        return [] if t.max_length is not None or t.pattern else [f"{where}: str, no length"]
    if isinstance(t, mi.BytesType):
        return [] if t.max_length is not None else [f"{where}: bytes, no length"]
    if isinstance(t, (mi.VarTupleType, mi.ListType)):
        own = [] if t.max_length is not None else [f"{where}: sequence, no length"]
        return own + unbounded(t.item_type, f"{where}[]")
    if isinstance(t, mi.DictType):
        own = [] if t.max_length is not None else [f"{where}: dict, no length"]
        return own + unbounded(t.key_type, f"{where}.key") + unbounded(t.value_type, where)
    if isinstance(t, mi.TupleType):
        return [p for i, item in enumerate(t.item_types) for p in unbounded(item, f"{where}[{i}]")]
    if isinstance(t, mi.UnionType):
        return [p for member in t.types for p in unbounded(member, where)]
    if isinstance(t, mi.StructType):
        if t.cls is m.NDArray:
            return [f"{where}: array, no shape"]
        return [p for f in t.fields for p in unbounded(f.type, f"{where}.{f.name}")]
    if isinstance(t, (mi.BoolType, mi.NoneType, mi.LiteralType)):
        return []
    return [f"{where}: {type(t).__name__} is not a kind the limits know"]


def test_every_message_type_is_a_member_of_message() -> None:
    assert set(_tagged_types()) == set(get_args(m.Message))


@pytest.mark.parametrize("message_type", get_args(m.Message), ids=lambda t: t.__name__)
def test_every_field_of_every_message_declares_limits(message_type: type) -> None:
    assert unbounded(mi.type_info(message_type), message_type.__name__) == []


def test_the_limit_walker_finds_unbounded_fields() -> None:
    class Loose(msgspec.Struct):
        x: float
        name: str
        values: tuple[float, ...]
        array: m.NDArray

    problems = unbounded(mi.type_info(Loose), "Loose")
    assert len(problems) == 5, problems  # the tuple twice: its length and its items


def test_every_array_dimension_has_a_bound() -> None:
    with pytest.raises(ValueError, match="no bound"):
        Shape(("Q",))
    assert all(v > 0 for v in DIMENSIONS.values())


def _wire(message: msgspec.Struct, **changes: Any) -> bytes:
    fields = msgspec.to_builtins(message)
    fields.update(changes)
    return msgspec.msgpack.encode(fields)


POSE = m.WristPose(subject="alice", stamp_s=1.0, position_m=(0.1, 0.2, 0.3))


@pytest.mark.parametrize(
    "changes",
    [
        {"subject": "a b"},
        {"subject": "x" * 300},
        {"subject": "../etc"},
        {"subject": "alice\n"},
        {"stamp_s": float("nan")},
        {"stamp_s": 1e12},
        {"stamp_s": float("inf")},
        {"position_m": [float("nan"), 0.0, 0.0]},
        {"seq": -1},
    ],
)
def test_values_outside_the_limits_are_malformed(changes: dict[str, Any]) -> None:
    with pytest.raises(MalformedError):
        decode_sample(KEY, _wire(POSE, **changes), m.WristPose)
    assert decode_sample(KEY, _wire(POSE), m.WristPose) == POSE


def test_bodies_that_overlap_are_a_negative_clearance_not_a_malformed_message() -> None:
    """What adaptation publishes while a person's arm is inside the robot's capsules."""
    adapted = m.AdaptedTrajectory(
        stamp_s=1.0,
        mode="combined",
        times_s=m.NDArray.of(np.zeros(1)),
        positions_m=m.NDArray.of(np.zeros((1, 3))),
        min_predicted_distance_m=-0.03,
        min_separation_m=-0.01,
    )
    key = Keys().adapted_trajectory.key
    assert decode_sample(key, m.encode(adapted), m.AdaptedTrajectory) == adapted
    with pytest.raises(MalformedError):
        decode_sample(key, _wire(adapted, min_separation_m=float("nan")), m.AdaptedTrajectory)


def _prediction(particles: np.ndarray, steps: int) -> m.HumanPrediction:
    return m.HumanPrediction(
        subject="alice",
        stamp_s=1.0,
        times_s=m.NDArray.of(np.arange(steps, dtype=float)),
        particles_m=m.NDArray.of(particles),
    )


@pytest.mark.parametrize(
    ("particles", "steps", "why"),
    [
        (np.zeros((5, 4, 3)), 3, "S = 4, elsewhere 3"),
        (np.zeros((5, 4)), 4, "rank 2"),
        (np.zeros((5, 4, 2)), 4, "axis 2"),
        (np.full((5, 4, 3), np.nan), 4, "finite"),
        (np.zeros((DIMENSIONS["M"] + 1, 1, 3)), 1, "exceeds"),
        (np.zeros((5, 4, 3), dtype=np.float32), 4, "not float64"),
    ],
)
def test_arrays_outside_their_shape_are_malformed(
    particles: np.ndarray, steps: int, why: str
) -> None:
    message = _prediction(particles, steps)
    if particles.dtype == np.float32:
        message = msgspec.structs.replace(
            message, particles_m=m.NDArray.of(particles, dtype=np.float32)
        )
    key = Keys().prediction("alice").key
    with pytest.raises(MalformedError, match=why):
        decode_sample(key, m.encode(message), m.HumanPrediction)


def test_a_huge_shape_with_few_bytes_is_malformed_without_allocating() -> None:
    lie = m.NDArray(data=b"\x00" * 24, dtype="<f8", shape=(1000, 200, 3))
    message = msgspec.structs.replace(_prediction(np.zeros((1, 1, 3)), 1), particles_m=lie)
    with pytest.raises(MalformedError, match="S = 200, elsewhere 1"):
        decode_sample(Keys().prediction("alice").key, m.encode(message), m.HumanPrediction)


def test_deep_nesting_and_huge_payloads_are_malformed_not_crashes() -> None:
    # msgspec skips an unknown field recursively: deep nesting there is a RecursionError
    head = m.encode(POSE)
    deep = bytes([head[0] + 1]) + head[1:] + b"\xa4junk" + b"\x91" * 200_000 + b"\x00"
    with pytest.raises(MalformedError, match="nested too deeply"):
        decode_sample(KEY, deep, m.WristPose)
    with pytest.raises(MalformedError, match="exceeds"):
        decode_sample(KEY, b"\x00" * (MAX_PAYLOAD_BYTES + 1), m.WristPose)


@pytest.mark.parametrize(
    "key",
    ["kobo/lab/mocap/a b/wrist", f"kobo/lab/mocap/{'x' * 300}/wrist", "kobo/lab/mocap/-x/wrist"],
)
def test_keys_with_chunks_outside_the_pattern_are_malformed(key: str) -> None:
    assert not valid_key(key)
    with pytest.raises(MalformedError, match="CHUNK_PATTERN"):
        decode_sample(key, m.encode(POSE), m.WristPose)


def test_every_kobo_key_is_valid() -> None:
    keys = Keys("lab")
    for key in (keys.wrist("alice"), keys.sim_command, keys.prediction("bob"), keys.goals("c")):
        assert valid_key(key.key)
    assert CHUNK_PATTERN.startswith("[A-Za-z0-9_]")


def test_counters_keep_a_bounded_number_of_keys() -> None:
    from kobo.common.bus import OTHER_KEYS, KeyCounter

    counter = KeyCounter(max_keys=3)
    for i in range(100):
        counter[f"kobo/lab/mocap/s{i}/wrist"] += 1
    assert len(counter) <= 4 and sum(counter.values()) == 100
    assert counter[OTHER_KEYS] == 97
