"""Perception against hostile input: strange subjects, strangers filling the cap, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import structlog
from hypothesis import given
from hypothesis import strategies as st

from kobo.common.keys import CHUNK_PATTERN, EVENT
from kobo.common.messages import encode
from kobo.common.testing import client_bus, running, wait_until
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.names import file_stem, subject_of_stem
from kobo.services.perception.service import PerceptionService

from .test_service import handshake, pose

HERE = np.array([0.4, 0.1, 0.2])


@given(st.from_regex(rf"\A{CHUNK_PATTERN}\Z"))
def test_file_stems_are_safe_and_decode_back(subject: str) -> None:
    stem = file_stem(subject)
    assert len(stem) <= 192 and all(c.islower() or c.isdigit() or c in "-_" for c in stem)
    assert subject_of_stem(stem) == subject


def test_names_that_differ_in_case_get_different_files() -> None:
    assert file_stem("alice") == "alice"  # files of earlier versions load as they are
    assert file_stem("Alice") != file_stem("alice").upper()
    assert subject_of_stem("not a stem") is None and subject_of_stem("ALICE") is None


def test_subjects_that_cannot_name_a_file_do_not_crash_perception(
    router: str, tmp_path: Path
) -> None:
    cfg = PerceptionServiceConfig(state_dir=str(tmp_path))
    with running(PerceptionService(cfg), router) as svc, client_bus(router) as bus:
        handshake(bus, "alice", 10.0, HERE)
        for chunk in ("a b", "x" * 300, "..", "a\\b"):
            for i in range(30):
                bus.session.put(f"kobo/lab/mocap/{chunk}/wrist", encode(pose(10.0 + i, HERE)))
        assert svc.bus is not None
        assert wait_until(lambda: svc.bus is not None and svc.bus.stats.total_malformed() >= 120)
        handshake(bus, "bob", 20.0, HERE)  # still serving, and a new subject still gets in
        assert set(svc.subjects()) == {"alice", "bob"} and svc.frame_errors == 0
    assert {p.name for p in tmp_path.iterdir()} <= {
        "alice.perception.msgpack",
        "bob.perception.msgpack",
    }


def test_strangers_filling_the_cap_are_evicted_once_idle(router: str, tmp_path: Path) -> None:
    now = [0.0]
    cfg = PerceptionServiceConfig(state_dir=str(tmp_path), subject_idle_s=5.0)
    service = PerceptionService(cfg, clock=lambda: now[0])
    with running(service, router) as svc, client_bus(router) as bus:
        for i in range(cfg.max_subjects):  # one message each: they never come back
            bus.publish(
                bus.keys.wrist(f"fake{i}").with_delivery(EVENT), pose(1.0, HERE, f"fake{i}")
            )
        assert wait_until(lambda: len(svc.subjects()) == cfg.max_subjects)
        bus.publish(bus.keys.wrist("alice").with_delivery(EVENT), pose(2.0, HERE))
        assert wait_until(lambda: svc.ignored_subjects == 1)  # strangers are not idle yet
        now[0] = 6.0
        handshake(bus, "alice", 10.0, HERE)
        assert "alice" in svc.subjects() and svc.evicted_subjects == 1
        assert len(svc.subjects()) == cfg.max_subjects


def test_a_corrupt_state_file_is_moved_aside_with_one_error_naming_it(
    router: str, tmp_path: Path
) -> None:
    damaged = tmp_path / "alice.perception.msgpack"
    damaged.write_bytes(b"\x93\x01not a perception state")
    cfg = PerceptionServiceConfig(state_dir=str(tmp_path), persist_interval_s=0.0)
    with (
        structlog.testing.capture_logs() as logs,
        running(PerceptionService(cfg), router) as svc,
        client_bus(router) as bus,
    ):
        handshake(bus, "alice", 10.0, HERE)
        assert "alice" in svc.subjects()
    errors = [e for e in logs if e["log_level"] == "error"]
    assert [e["event"] for e in errors] == ["perception.state_corrupt"]
    assert str(damaged) in errors[0]["error"] and "\n" not in errors[0]["error"]
    aside = [p for p in tmp_path.iterdir() if ".corrupt-" in p.name]
    assert len(aside) == 1 and aside[0].read_bytes() == b"\x93\x01not a perception state"
    assert errors[0]["moved_to"] == str(aside[0])
