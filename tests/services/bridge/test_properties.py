"""Property tests: whatever a well-typed message holds, the bridge maps and logs it.

Issue 11 found the bridge exiting on valid messages with ``stamp_s=1e12``,
``sim_time_s=inf`` or NaN (Rerun's ``set_time`` raised): 34 exits in one fuzz run. Here
hypothesis builds every message type the bridge maps with arbitrary floats (NaN, inf, huge,
tiny), ints, strings and arrays (valid, empty, non-finite, or bytes that contradict the
shape), *without* the validation the bus does on decode -- the bridge must not rely on it.
Every message goes through the mapper and into a real recording stream, in both logging
modes, and the recording must read back.
"""

from __future__ import annotations

import types
import typing
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from kobo.common import messages as m
from kobo.common.keys import Keys
from kobo.services.bridge.mapping import RerunMapper, plausible_sim, plausible_wall
from kobo.services.bridge.recording import Recorder, entity_paths

KEYS = Keys()
NOW_S = 1_800_000_000.0
HOSTILE_FLOATS = (1e12, -1e12, 1e300, -1e300, 5e-324, 9.3e18, NOW_S, 0.0, -0.0)

floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from(HOSTILE_FLOATS),
)
arrays = st.one_of(
    hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=1, max_dims=3, min_side=0, max_side=5),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=64),
    ).map(m.NDArray.of),
    st.builds(
        m.NDArray,
        data=st.binary(max_size=64),
        dtype=st.sampled_from(["<f8", "<f4", "<i8", "|b1", "zz", "<U3", "O"]),
        shape=st.lists(st.integers(-2, 9), max_size=3).map(tuple),
    ),
)


def strategy(annotation: Any) -> st.SearchStrategy[Any]:
    """Any value of ``annotation``, ignoring msgspec's Meta constraints on purpose."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Annotated:
        return strategy(args[0])
    if annotation is float:
        return floats
    if annotation is bool:
        return st.booleans()
    if annotation is int:
        return st.integers(-(2**63), 2**63 - 1)
    if annotation is str:
        return st.text(max_size=12)
    if annotation is bytes:
        return st.binary(max_size=16)
    if annotation is m.NDArray:
        return arrays
    if origin is typing.Literal:
        return st.sampled_from(args)
    if origin in (typing.Union, types.UnionType):
        return st.one_of(*(strategy(a) for a in args))
    if annotation is type(None):
        return st.none()
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return st.lists(strategy(args[0]), max_size=9).map(tuple)
        return st.tuples(*(strategy(a) for a in args))
    if origin is dict:
        return st.dictionaries(strategy(args[0]), strategy(args[1]), max_size=3)
    raise TypeError(f"no strategy for {annotation!r}")


def message_strategy(cls: type[msgspec.Struct]) -> st.SearchStrategy[Any]:
    hints = typing.get_type_hints(cls, include_extras=True)
    fields = {name: strategy(hints[name]) for name in cls.__struct_fields__}
    return st.fixed_dictionaries(fields).map(lambda kwargs: cls(**kwargs))


MAPPED = sorted(
    (t for t in typing.get_args(m.Message) if t in RerunMapper()._handlers),
    key=lambda t: t.__name__,
)
any_message = st.one_of(*(message_strategy(t) for t in MAPPED))
any_key = st.sampled_from(
    [KEYS.robot_trajectory.key, KEYS.adaptation_plan.key, KEYS.sim_joint_state.key]
)


def check_mode(tmp_path: Path, batch_period_s: float) -> None:
    record = tmp_path / f"fuzz-{batch_period_s}.rrd"
    recorder = Recorder("kobo-test", record_path=record, batch_period_s=batch_period_s)
    mapper = RerunMapper()
    mapped = [0]

    @settings(
        max_examples=100,
        deadline=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )
    @given(message=any_message, key=any_key, received_s=st.sampled_from([NOW_S, NOW_S + 0.5]))
    def one(message: Any, key: str, received_s: float) -> None:
        frame = mapper.map(message, key, received_s)  # never raises
        if frame is None:
            return
        assert plausible_wall(frame.wall_time_s, received_s)
        assert frame.sim_time_s is None or plausible_sim(frame.sim_time_s)
        recorder.apply(frame)  # never raises: times are valid for Rerun
        recorder.tick()
        mapped[0] += 1

    one()
    assert recorder.close() == record
    assert mapped[0] > 30  # most examples were logged, not only rejected
    assert entity_paths(record)  # the recording reads back


def test_every_mapped_message_type_survives_hostile_values_batched(tmp_path: Path) -> None:
    check_mode(tmp_path, batch_period_s=0.0001)


def test_every_mapped_message_type_survives_hostile_values_per_message(tmp_path: Path) -> None:
    check_mode(tmp_path, batch_period_s=0.0)


def test_the_strategies_cover_every_mapped_type() -> None:
    # A new message type gets a strategy for free; one whose field types are new fails here.
    assert len(MAPPED) >= 25
    for cls in MAPPED:
        message_strategy(cls)
