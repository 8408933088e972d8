"""The Rerun recording stream of the bridge, and reading recordings back.

:class:`Recorder` owns one ``rerun.RecordingStream`` and its sinks: an ``.rrd`` file and/or a
gRPC connection to a live viewer (:mod:`kobo.services.bridge.viewer`). The file is written to
``<record>.part`` and renamed to ``<record>`` only after the stream has been flushed and
disconnected, so a file at the recording path is always complete (footer and manifest
included); a bridge that dies leaves only the ``.part`` file, which :func:`entity_paths` can
still read.

:func:`entity_paths` lists what a recording holds; the demo and its tests use it to check
that the wrist stream and the joint state were recorded. It imports rerun only when called.

Errors: :class:`RecordingError` (file missing, unreadable, not an ``.rrd``).
"""

from __future__ import annotations

import os
import threading
import uuid
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from kobo.common.errors import KoboError

if TYPE_CHECKING:
    import rerun as rr

    from kobo.services.bridge.mapping import Entry, LogFrame

__all__ = ["Recorder", "RecordingError", "entity_paths", "partial_path"]


class RecordingError(KoboError, RuntimeError):
    """A recording could not be written or read (message names the file)."""


def partial_path(record_path: Path) -> Path:
    """Where a recording is written until it is complete."""
    return record_path.with_name(record_path.name + ".part")


def entity_paths(rrd_path: Path | str) -> set[str]:
    """The entity paths logged in the first recording of ``rrd_path``.

    Paths are given as logged, without Rerun's leading ``/`` (``"mocap/alice/wrist"``);
    Rerun's own bookkeeping entities (``__properties`` ...) are left out.
    """
    import rerun as rr

    path = Path(rrd_path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such recording")
    try:
        with warnings.catch_warnings():
            # A file without footer (cut short, or saved from a stream) warns that it is
            # "legacy"; it is still read below, chunk by chunk.
            warnings.simplefilter("ignore", rr.error_utils.RerunWarning)
            reader = rr.chunk.RrdReader(path)
        try:
            names = set(reader.store().schema().entity_paths())
        except (ValueError, RuntimeError):
            names = {chunk.entity_path for chunk in reader.stream().to_chunks()}
    except (ValueError, RuntimeError) as exc:
        raise RecordingError(f"{path}: not a readable .rrd recording: {exc}") from exc
    stripped = (name.lstrip("/") for name in names)
    return {name for name in stripped if name and not name.startswith("__")}


class Recorder:
    """A recording stream with a file sink and/or a gRPC sink (live viewer).

    ``apply`` must be called from one thread at a time (Rerun's time cursor is
    thread-local); ``close`` flushes, disconnects and completes the file. Both are
    serialised by a lock so that a close during shutdown never races a frame.
    """

    def __init__(
        self,
        application_id: str,
        *,
        record_path: Path | None = None,
        grpc_url: str | None = None,
        recording_id: str | None = None,
    ) -> None:
        import rerun as rr

        from kobo.services.bridge.mapping import SIM_TIMELINE, WALL_TIMELINE

        if record_path is None and grpc_url is None:
            raise ValueError("a Recorder needs a record path, a gRPC url, or both")
        self.record_path = record_path
        self.frames = 0
        self._sim = SIM_TIMELINE
        self._wall = WALL_TIMELINE
        self._lock = threading.Lock()
        self._closed = False
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if record_path is not None:
            try:
                record_path.parent.mkdir(parents=True, exist_ok=True)
                partial = partial_path(record_path)
                partial.unlink(missing_ok=True)
            except OSError as exc:
                raise RecordingError(f"{record_path}: cannot create recording: {exc}") from exc
            sinks.append(rr.FileSink(str(partial)))
        if grpc_url is not None:
            sinks.append(rr.GrpcSink(grpc_url))
        self._stream = rr.RecordingStream(
            application_id, recording_id=recording_id or str(uuid.uuid4())
        )
        self._stream.set_sinks(*sinks)

    def log_static(self, entries: tuple[Entry, ...]) -> None:
        with self._lock:
            for path, archetype in entries:
                self._stream.log(path or "/", archetype, static=True)

    def apply(self, frame: LogFrame) -> None:
        """Log ``frame``'s entries at its times (no sim time: the timeline is unset)."""
        stream = self._stream
        with self._lock:
            if self._closed:
                return
            for path, archetype in frame.static:
                stream.log(path, archetype, static=True)
            if frame.sim_time_s is None:
                stream.disable_timeline(self._sim)
            else:
                stream.set_time(self._sim, duration=frame.sim_time_s)
            stream.set_time(self._wall, timestamp=frame.wall_time_s)
            for path, archetype in frame.entries:
                stream.log(path, archetype)
            self.frames += 1

    def log_now(self, wall_time_s: float, entries: tuple[Entry, ...]) -> None:
        """Log entries on the wall timeline only (the bridge's own counters)."""
        from kobo.services.bridge.mapping import LogFrame

        self.apply(LogFrame(wall_time_s, None, entries))

    def close(self, timeout_s: float = 20.0) -> Path | None:
        """Flush and disconnect; move the file to the record path. Idempotent."""
        with self._lock:
            if self._closed:
                return self.record_path
            self._closed = True
            try:
                self._stream.flush(timeout_sec=timeout_s)
            finally:
                # disconnect() drops the sinks: the file sink writes its footer and closes.
                self._stream.disconnect()
        if self.record_path is None:
            return None
        partial = partial_path(self.record_path)
        try:
            with partial.open("rb") as handle:
                os.fsync(handle.fileno())
            os.replace(partial, self.record_path)
        except OSError as exc:
            raise RecordingError(f"{self.record_path}: cannot complete recording: {exc}") from exc
        return self.record_path
