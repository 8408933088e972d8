"""Durable files: atomic replacement, append-only logs with checksums, moving damaged files aside.

An atomic write goes to a temporary file in the same directory, is fsynced, then renamed
over the target (POSIX rename is atomic), and the directory is fsynced so the rename
survives a crash. A reader sees the old file or the new one, never half of either.

Record log (a write-ahead log): a file header ``KOBOLOG2\\n``, then records of

    magic b"\\xabKR\\x02" | length (u32 BE) | sequence number (u64 BE) | CRC-32 (u32 BE) | payload

where the CRC covers the length, the sequence number and the payload. A reader accepts a
record only when its magic, length and CRC agree; anywhere else (a torn append from a
crash, a flipped bit, a corrupt length prefix) it counts the damage and resynchronises at
the next magic, so one bad record costs that record only. Sequence numbers count up from 1
in the order of appending; a consumer remembers the last one it has applied (never a record
index, which damage would shift). Files written before the header existed (plain
``u32 length | payload`` records) are read as such and converted on the next append.
"""

from __future__ import annotations

import os
import struct
import tempfile
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "LogScan",
    "RecordLog",
    "append_record",
    "atomic_write_bytes",
    "atomic_write_text",
    "keep_earlier",
    "move_aside",
    "read_records",
    "scan_log",
]

LOG_HEADER = b"KOBOLOG2\n"
_MAGIC = b"\xabKR\x02"
_HEAD = struct.Struct(">4sIQI")  # magic, length, sequence, crc
_MAX_RECORD = 1 << 30  # a length beyond this is damage, not a record


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically, creating parent directories."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as tmp:
            tmp.write(data)
            tmp.flush()
            os.fsync(tmp.fileno())
        os.replace(tmp_name, target)
    except BaseException:
        Path(tmp_name).unlink(missing_ok=True)
        raise
    _fsync_dir(target.parent)


def atomic_write_text(path: Path | str, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def _crc(length: int, seq: int, payload: bytes) -> int:
    return zlib.crc32(payload, zlib.crc32(struct.pack(">IQ", length, seq)))


def _encode(seq: int, payload: bytes) -> bytes:
    return _HEAD.pack(_MAGIC, len(payload), seq, _crc(len(payload), seq, payload)) + payload


@dataclass
class LogScan:
    """What a log holds: ``records`` as ``(sequence, payload)`` in file order, and damage."""

    records: list[tuple[int, bytes]] = field(default_factory=list)
    damaged: int = 0  # stretches of bytes that were no valid record (each resynchronised)
    damaged_bytes: int = 0
    legacy: bool = False  # a header-less file of plain length-prefixed records
    torn_header: bool = False  # a crash while the file was created: no record in it

    @property
    def last_sequence(self) -> int:
        return max((s for s, _ in self.records), default=0)


def _scan_legacy(data: bytes) -> LogScan:
    out = LogScan(legacy=True)
    offset = 0
    while offset + 4 <= len(data):
        size = int.from_bytes(data[offset : offset + 4], "big")
        end = offset + 4 + size
        if end > len(data):
            break
        out.records.append((len(out.records) + 1, data[offset + 4 : end]))
        offset = end
    if offset < len(data):  # no checksums to resynchronise on: the rest is lost, say so
        out.damaged, out.damaged_bytes = 1, len(data) - offset
    return out


def scan_log(path: Path | str) -> LogScan:
    """Read every valid record of a log (see the module doc); a missing file is empty."""
    target = Path(path)
    if not target.exists():
        return LogScan()
    data = target.read_bytes()
    if not data.startswith(LOG_HEADER):
        if LOG_HEADER.startswith(data):  # a header torn on creation: nothing was logged
            return LogScan(damaged=1, damaged_bytes=len(data), torn_header=True)
        return _scan_legacy(data)
    out = LogScan()
    offset = len(LOG_HEADER)
    bad_from: int | None = None
    while offset < len(data):
        ok = False
        if data.startswith(_MAGIC, offset) and offset + _HEAD.size <= len(data):
            _, size, seq, crc = _HEAD.unpack_from(data, offset)
            end = offset + _HEAD.size + size
            if size <= _MAX_RECORD and end <= len(data):
                payload = data[offset + _HEAD.size : end]
                ok = _crc(size, seq, payload) == crc
        if ok:
            if bad_from is not None:
                out.damaged += 1
                out.damaged_bytes += offset - bad_from
                bad_from = None
            out.records.append((seq, payload))
            offset = end
            continue
        if bad_from is None:
            bad_from = offset
        nxt = data.find(_MAGIC, offset + 1)
        offset = len(data) if nxt < 0 else nxt
    if bad_from is not None:
        out.damaged += 1
        out.damaged_bytes += len(data) - bad_from
    return out


class RecordLog:
    """An append-only, checksummed log; :meth:`append` returns once the record is durable.

    Thread-safe. Opening scans the file for the last sequence number (and converts a legacy
    file on the first append).
    """

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        scan = scan_log(self.path)
        self._next = scan.last_sequence + 1
        self._legacy = scan.legacy
        self._restart = scan.torn_header

    @property
    def next_sequence(self) -> int:
        return self._next

    def scan(self) -> LogScan:
        with self._lock:
            return scan_log(self.path)

    def append(self, payload: bytes) -> int:
        """Append one record, fsync it, return its sequence number."""
        with self._lock:
            if self._legacy:
                self._convert()
            self.path.parent.mkdir(parents=True, exist_ok=True)
            seq = self._next
            with self.path.open("wb" if self._restart else "ab") as log:
                if log.tell() == 0:
                    log.write(LOG_HEADER)
                log.write(_encode(seq, payload))
                log.flush()
                os.fsync(log.fileno())
            self._next += 1
            self._restart = False
            return seq

    def _convert(self) -> None:
        scan = scan_log(self.path)
        body = b"".join(_encode(seq, payload) for seq, payload in scan.records)
        atomic_write_bytes(self.path, LOG_HEADER + body)
        self._legacy = False


def append_record(path: Path | str, record: bytes) -> int:
    """Append one record to the log at ``path`` durably; its sequence number.

    Opens (and scans) the log on every call: for repeated appends keep a :class:`RecordLog`.
    """
    return RecordLog(path).append(record)


def read_records(path: Path | str) -> list[bytes]:
    """The payloads of every valid record (damaged stretches are skipped, see ``scan_log``)."""
    return [payload for _, payload in scan_log(path).records]


def move_aside(path: Path | str, reason: str = "corrupt") -> Path:
    """Rename a damaged state file to ``<name>.<reason>-<UTC time>`` and return the new path.

    A file that cannot be loaded is never overwritten: a person can still inspect or repair
    it, and the service starts afresh (or rebuilds from its log) beside it.
    """
    target = Path(path)
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    aside = target.with_name(f"{target.name}.{reason}-{stamp}")
    n = 1
    while aside.exists():
        aside = target.with_name(f"{target.name}.{reason}-{stamp}-{n}")
        n += 1
    os.replace(target, aside)
    _fsync_dir(target.parent)
    return aside


def keep_earlier(
    path: Path | str, source: Path | str | None = None, infix: str = ""
) -> Path | None:
    """Move an earlier file at ``path`` (or ``source``, named after ``path``) out of the way
    before a new one is written there; returns its new name (None if there was none).

    ``run/bus.mcap`` becomes ``run/bus.<mtime><infix>.mcap``: the suffix stays, so tools still
    recognise the file, and a ``-<n>`` suffix is added if that name is taken. Never replaces
    anything: a restarted recorder must not overwrite the session it recorded before.
    """
    target_of = Path(path)
    moved_from = Path(source) if source is not None else target_of
    if not moved_from.exists():
        return None
    stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(moved_from.stat().st_mtime))
    base = f"{target_of.stem}.{stamp}{infix}"
    target = target_of.with_name(base + target_of.suffix)
    n = 1
    while target.exists():
        target = target_of.with_name(f"{base}-{n}{target_of.suffix}")
        n += 1
    os.rename(moved_from, target)  # same folder: atomic; never replaces (checked above)
    _fsync_dir(target.parent)
    return target
