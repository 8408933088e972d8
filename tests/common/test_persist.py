"""Atomic replacement and the append-only demonstration log."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from kobo.common.persist import append_record, atomic_write_bytes, read_records


def test_atomic_write_replaces_and_leaves_no_temporary(tmp_path: Path) -> None:
    target = tmp_path / "lib" / "library.msgpack"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert os.listdir(target.parent) == ["library.msgpack"]


def test_a_failed_write_keeps_the_old_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "library.msgpack"
    atomic_write_bytes(target, b"old")

    def refuse(_src: object, _dst: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(OSError, match="disk full"):
        atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["library.msgpack"]


def test_log_records_survive_a_torn_tail(tmp_path: Path) -> None:
    log = tmp_path / "demos.log"
    append_record(log, b"first")
    append_record(log, b"second")
    with log.open("ab") as f:
        f.write((100).to_bytes(4, "big") + b"partial")  # crash mid-append
    assert read_records(log) == [b"first", b"second"]
    assert read_records(tmp_path / "absent.log") == []
