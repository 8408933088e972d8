"""Durable files: atomic replacement and append-only logs.

An atomic write goes to a temporary file in the same directory, is fsynced, then renamed
over the target (POSIX rename is atomic), and the directory is fsynced so the rename
survives a crash. A reader sees the old file or the new one, never half of either.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

__all__ = [
    "append_record",
    "atomic_write_bytes",
    "atomic_write_text",
    "keep_earlier",
    "move_aside",
    "read_records",
]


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


def append_record(path: Path | str, record: bytes) -> None:
    """Append one length-prefixed record and fsync it (a write-ahead log entry)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    with target.open("ab") as log:
        log.write(len(record).to_bytes(4, "big") + record)
        log.flush()
        os.fsync(log.fileno())


def read_records(path: Path | str) -> list[bytes]:
    """All complete records of a log; a torn final record (crash mid-append) is ignored."""
    target = Path(path)
    if not target.exists():
        return []
    data = target.read_bytes()
    records: list[bytes] = []
    offset = 0
    while offset + 4 <= len(data):
        size = int.from_bytes(data[offset : offset + 4], "big")
        end = offset + 4 + size
        if end > len(data):
            break
        records.append(data[offset + 4 : end])
        offset = end
    return records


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
