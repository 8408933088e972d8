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


def test_a_torn_record_in_the_middle_costs_only_itself(tmp_path: Path) -> None:
    from kobo.common.persist import RecordLog, scan_log

    path = tmp_path / "demos.log"
    log = RecordLog(path)
    assert [log.append(b"r%d" % i) for i in range(3)] == [1, 2, 3]
    with path.open("ab") as f:
        f.write(b"\xabKR\x02\x00\x00\x00\x30torn")  # crash mid-append, then appends go on
    log = RecordLog(path)  # a restart
    assert log.append(b"after") == 4
    scan = scan_log(path)
    assert [p for _, p in scan.records] == [b"r0", b"r1", b"r2", b"after"]
    assert scan.damaged == 1 and scan.damaged_bytes == 12


def test_a_corrupt_length_prefix_or_flipped_bit_drops_one_record(tmp_path: Path) -> None:
    from kobo.common.persist import RecordLog, scan_log

    path = tmp_path / "demos.log"
    log = RecordLog(path)
    for i in range(135):
        log.append(b"demonstration %03d" % i)
    data = bytearray(path.read_bytes())
    first = data.index(b"\xabKR\x02")
    data[first + 4 : first + 8] = (0xFFFFFF).to_bytes(4, "big")  # the first length prefix
    flip = data.index(b"demonstration 100")
    data[flip] ^= 0x01  # a flipped payload bit: the CRC catches it
    path.write_bytes(bytes(data))
    scan = scan_log(path)
    assert len(scan.records) == 133 and scan.damaged == 2
    assert [s for s, _ in scan.records][:2] == [2, 3] and 101 not in [s for s, _ in scan.records]


def test_a_legacy_log_is_read_and_converted_on_append(tmp_path: Path) -> None:
    from kobo.common.persist import RecordLog, scan_log

    path = tmp_path / "old.log"
    path.write_bytes(b"".join(len(r).to_bytes(4, "big") + r for r in (b"a", b"bb")))
    assert read_records(path) == [b"a", b"bb"]
    assert RecordLog(path).append(b"ccc") == 3
    scan = scan_log(path)
    assert not scan.legacy and [p for _, p in scan.records] == [b"a", b"bb", b"ccc"]


def test_a_torn_header_starts_a_fresh_log(tmp_path: Path) -> None:
    from kobo.common.persist import RecordLog

    path = tmp_path / "new.log"
    path.write_bytes(b"KOBO")  # crash while the file was created
    assert read_records(path) == []
    RecordLog(path).append(b"x")
    assert read_records(path) == [b"x"]


def test_move_aside_never_overwrites(tmp_path: Path) -> None:
    from kobo.common.persist import move_aside

    first = tmp_path / "library.kobo"
    first.write_bytes(b"one")
    a = move_aside(first)
    first.write_bytes(b"two")
    b = move_aside(first)
    assert a != b and a.read_bytes() == b"one" and b.read_bytes() == b"two"
    assert not first.exists() and a.name.startswith("library.kobo.corrupt-")
