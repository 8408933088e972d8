"""Property tests: every message type, valid and hostile, through the boundary and into
every consumer (the services, running against one in-process router)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kobo.common import messages as m
from kobo.common.bus import Bus, MalformedError, decode_sample
from kobo.common.keys import EVENT, Keys, Topic
from kobo.common.testing import client_bus, running, wait_for_subscriber
from kobo.services.adaptation.config import AdaptationConfig
from kobo.services.adaptation.service import AdaptationService
from kobo.services.bridge.config import BridgeConfig
from kobo.services.bridge.service import BridgeService
from kobo.services.learner.config import LearnerConfig
from kobo.services.learner.service import LearnerService
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.service import PerceptionService
from kobo.services.sim.service import SimService
from kobo.services.skills.config import SkillsConfig
from kobo.services.skills.service import SkillsService

from .properties import MESSAGE_TYPES, hostile_payload, valid

KEYS = Keys()
KEY = KEYS.wrist("alice").key


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.data())
def test_every_valid_message_survives_the_boundary(data: st.DataObject) -> None:
    message_type = data.draw(st.sampled_from(MESSAGE_TYPES))
    message = data.draw(valid(message_type))
    assert decode_sample(KEY, m.encode(message), message_type) == message
    assert decode_sample(KEY, m.encode(message), m.Message) == message


@settings(max_examples=300, deadline=None, derandomize=True)
@given(hostile_payload(), st.sampled_from([*MESSAGE_TYPES, m.Message, m.SimCommand]))
def test_hostile_payloads_are_refused_or_valid_never_anything_else(
    payload: bytes, message_type: Any
) -> None:
    try:
        message = decode_sample(KEY, payload, message_type)
    except MalformedError:
        return
    # what got through is a message within its limits (it decodes again to itself)
    assert decode_sample(KEY, m.encode(message), type(message)) == message


# --- into every consumer -----------------------------------------------------------------------
def _inputs() -> list[Topic[Any]]:
    """Every key a service consumes, each with a delivery that loses nothing."""
    k = KEYS
    topics: list[Topic[Any]] = [
        k.wrist("alice"),
        k.wrist("x" * 64),
        k.sim_command,
        k.sim_joint_state,
        k.adaptation_plan,
        k.prediction("alice"),
        k.demonstrations,
        k.learner_input,
        k.sim_events,
    ]
    return [t.with_delivery(EVENT) for t in topics]


INPUTS = _inputs()
STRANGE_KEYS = ["kobo/lab/mocap/a b/wrist", f"kobo/lab/mocap/{'y' * 300}/wrist", "kobo/lab/x/-"]


def _payload() -> st.SearchStrategy[bytes]:
    any_valid = st.sampled_from(MESSAGE_TYPES).flatmap(valid).map(m.encode)
    return st.one_of(any_valid, hostile_payload())


@pytest.fixture
def services(router: str, tmp_path: Path) -> Iterator[dict[str, Any]]:
    made: dict[str, Any] = {
        "sim": SimService(),
        "perception": PerceptionService(PerceptionServiceConfig(state_dir=str(tmp_path / "p"))),
        "skills": SkillsService(
            SkillsConfig(
                library_path=str(tmp_path / "lib.kobo"),
                demo_log_path=str(tmp_path / "demos.log"),
                calibration_dir=str(tmp_path / "cal"),
            )
        ),
        "adaptation": AdaptationService(AdaptationConfig()),
        "learner": LearnerService(
            LearnerConfig(
                task="sorting", headless=True, repeat_s=0.2, state_path=str(tmp_path / "l.npz")
            )
        ),
        "bridge": BridgeService(BridgeConfig(record_path=str(tmp_path / "kobo.rrd"))),
    }
    with ExitStack() as stack:
        for service in made.values():
            stack.enter_context(running(service, router))
        yield made


def _bus_of(service: Any) -> Bus:
    bus = getattr(service, "bus", None) or getattr(service, "_bus", None)
    assert isinstance(bus, Bus)
    return bus


def _still_serving(bus: Bus) -> None:
    k = bus.keys
    bus.query(k.sim_status, m.SimStatusRequest(), timeout_s=10.0)
    bus.query(k.adaptation_mode, m.AdaptationModeRequest(), timeout_s=10.0)
    bus.query(k.skills_library, m.LibraryRequest(), timeout_s=10.0)
    proposals = bus.latest(k.learner_proposal)
    assert proposals.wait(10.0) is not None, "the learner stopped proposing"
    beliefs = bus.latest(k.belief("bob"))
    deadline = time.monotonic() + 10.0
    while beliefs.get() is None and time.monotonic() < deadline:
        pose = m.WristPose(subject="bob", stamp_s=time.time(), position_m=(0.4, 0.0, 0.2))
        bus.publish(k.wrist("bob").with_delivery(EVENT), pose)
        beliefs.wait(0.2)
    assert beliefs.get() is not None, "perception stopped answering"


def test_every_message_type_and_hostile_traffic_into_every_consumer(
    router: str, services: dict[str, Any]
) -> None:
    with client_bus(router, "fuzzer") as bus:
        for topic in INPUTS[:3]:
            assert wait_for_subscriber(bus, topic)
        sent = [0]
        lock = threading.Lock()

        @settings(
            max_examples=60,
            deadline=None,
            derandomize=True,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
        )
        @given(
            st.lists(
                st.tuples(st.sampled_from([t.key for t in INPUTS] + STRANGE_KEYS), _payload()),
                min_size=1,
                max_size=10,
            )
        )
        def drive(batch: list[tuple[str, bytes]]) -> None:
            for key, payload in batch:
                bus.session.put(key, payload)
                with lock:
                    sent[0] += 1

        drive()
        _still_serving(bus)
        assert sent[0] > 0
        buses = {name: _bus_of(svc) for name, svc in services.items()}
        malformed = sum(b.stats.total_malformed() for b in buses.values())
        assert malformed > 0  # the hostile half was refused at the boundary
        errors = {n: dict(b.stats.callback_errors) for n, b in buses.items()}
        assert all(not e for e in errors.values()), errors
