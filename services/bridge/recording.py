"""The Rerun recording stream of the bridge, and reading recordings back.

:class:`Recorder` owns one ``rerun.RecordingStream`` and its sinks: an ``.rrd`` file and/or a
gRPC connection to a live viewer (:mod:`kobo.services.bridge.viewer`). The file is written to
``<record>.part`` and renamed to ``<record>`` only after the stream has been flushed and
disconnected, so a file at the recording path is always complete; its footer and manifest
come from the compaction on close (streaming one would hold an index of every chunk in
memory). A bridge that dies leaves only the ``.part`` file, which :func:`entity_paths` can
still read. A recording is never overwritten: a new Recorder first moves an earlier file at
its path, and a ``.part`` left by a killed bridge, aside (:func:`set_aside`). On close the
file is compacted (:func:`compact`, ``rerun rrd optimize``): a live stream is many small
chunks, which a viewer loads slowly.

Batching: the live stream is sent as columns (``send_columns``), one chunk per entity
and ``batch_period_s`` rather than one row per message, see :class:`Recorder`.

:func:`entity_paths` lists what a recording holds; the demo and its tests use it to check
that the wrist stream and the joint state were recorded. It imports rerun only when called.

Errors: :class:`RecordingError` (file missing, unreadable, not an ``.rrd``).
"""

from __future__ import annotations

import os
import subprocess
import threading
import time
import uuid
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from kobo.common.errors import KoboError
from kobo.common.persist import keep_earlier

if TYPE_CHECKING:
    import rerun as rr
    import rerun.blueprint as rrb

    from kobo.services.bridge.mapping import Entry, LogFrame

__all__ = ["Recorder", "RecordingError", "compact", "entity_paths", "partial_path", "set_aside"]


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


class _Arrow:
    """An arrow array as a component batch (what ``ComponentColumn`` wraps)."""

    def __init__(self, array: Any) -> None:  # a pyarrow.Array (pyarrow ships no types)
        self._array = array

    def as_arrow_array(self) -> Any:
        return self._array


@dataclass
class _Rows:
    """Rows of one entity, one component set and one set of timelines, not yet sent."""

    descriptors: tuple[rr.ComponentDescriptor, ...]
    wall_ns: list[int] = field(default_factory=list)
    sim_ns: list[int] = field(default_factory=list)
    arrays: list[list[Any]] = field(default_factory=list)  # per component: arrow arrays


# What Rerun can store: int64 nanoseconds, and set_time refuses epoch stamps above 1e11 s.
_MAX_WALL_S = 4e9  # year 2096
_MAX_SIM_S = 1e9  # ~31 years


def _wall_ns(wall_time_s: float) -> int:
    """Nanoseconds since the epoch; the present when Rerun could not take ``wall_time_s``."""
    ok = 0.0 <= wall_time_s <= _MAX_WALL_S  # False for NaN
    return round(1e9 * (wall_time_s if ok else time.time()))


def _sim_ns(sim_time_s: float | None) -> int | None:
    if sim_time_s is None or not 0.0 <= sim_time_s <= _MAX_SIM_S:
        return None
    return round(1e9 * sim_time_s)


class Recorder:
    """A recording stream with a file sink and/or a gRPC sink (live viewer).

    With ``batch_period_s > 0`` (the bridge's default) rows are gathered per entity,
    component set and timelines, and sent every ``batch_period_s`` as one chunk each with
    ``send_columns``; with ``0`` every entry is one ``log`` call (and the SDK's own batcher
    groups them). Times are checked here too, whatever the mapper did: a wall time Rerun
    cannot store (NaN, inf, negative, past 2096) becomes the present, a sim time that does
    not fit leaves the timeline unset -- ``set_time`` and ``send_columns`` never see NaN,
    inf or 1e12. (Plausibility against the receive time is the mapper's business.)

    ``apply``/``tick`` must be called from one thread at a time; ``close`` flushes,
    disconnects, completes and compacts the file. With ``compact`` the file is streamed
    without footer (bounded memory) and gets one from the compaction; a bridge killed
    before that leaves chunks without footer, which every reader here still reads. All are
    serialised by a lock so that a close during shutdown never races a frame.
    """

    def __init__(
        self,
        application_id: str,
        *,
        record_path: Path | None = None,
        grpc_url: str | None = None,
        recording_id: str | None = None,
        batch_period_s: float = 0.0,
        blueprint: rrb.BlueprintLike | None = None,
        compact: bool = False,
        compact_timeout_s: float = 60.0,
    ) -> None:
        import rerun as rr

        if record_path is None and grpc_url is None:
            raise ValueError("a Recorder needs a record path, a gRPC url, or both")
        self.record_path = record_path
        self.set_aside: list[Path] = []
        self.frames = 0
        self.chunks_sent = 0  # send_columns calls (batched mode)
        self.compacted: tuple[int, int] | None = None  # file sizes before/after compaction
        self._send_lag_s = 0.0  # worst (send time - wall time) of rows since take_send_lag
        self._batch_period_s = batch_period_s
        self._compact = compact
        self._compact_timeout_s = compact_timeout_s
        self._pending: dict[tuple[str, tuple[str, ...], bool], _Rows] = {}
        self._last_flush_s = time.monotonic()
        self._lock = threading.Lock()
        self._closed = False
        sinks: list[rr.FileSink | rr.GrpcSink] = []
        if record_path is not None:
            try:
                record_path.parent.mkdir(parents=True, exist_ok=True)
                self.set_aside = set_aside(record_path)
            except OSError as exc:
                raise RecordingError(f"{record_path}: cannot create recording: {exc}") from exc
            # The footer's manifest indexes every chunk written, held in memory until the
            # file is closed: ~2 KB a chunk, ~18 MB a minute at the live rates (measured,
            # benchmarks/bridge_viewer_lag.py). When the file is compacted on close, the
            # compaction writes a footer of its own, so the stream goes without one and the
            # bridge's memory stays flat however long it records.
            sinks.append(rr.FileSink(str(partial_path(record_path)), write_footer=not compact))
        if grpc_url is not None:
            sinks.append(rr.GrpcSink(grpc_url))
        self._stream = rr.RecordingStream(
            application_id, recording_id=recording_id or str(uuid.uuid4())
        )
        self._stream.set_sinks(*sinks)
        if blueprint is not None:
            # Into every sink: the file opens with it and the proxy hands it to each viewer.
            self._stream.send_blueprint(blueprint, make_active=True, make_default=True)

    def log_static(self, entries: tuple[Entry, ...]) -> None:
        with self._lock:
            for path, archetype in entries:
                self._stream.log(path or "/", archetype, static=True)

    def apply(self, frame: LogFrame) -> None:
        """Log ``frame``'s entries at its times (no sim time: the timeline is unset)."""
        with self._lock:
            if self._closed:
                return
            for path, archetype in frame.static:
                self._stream.log(path, archetype, static=True)
            wall_ns, sim_ns = _wall_ns(frame.wall_time_s), _sim_ns(frame.sim_time_s)
            if self._batch_period_s > 0.0:
                self._gather(frame.entries, wall_ns, sim_ns)
                if time.monotonic() - self._last_flush_s >= self._batch_period_s:
                    self._flush()
            else:
                self._log(frame.entries, wall_ns, sim_ns)
            self.frames += 1

    def tick(self) -> None:
        """Send what is gathered if a batch period has passed (call it when idle)."""
        with self._lock:
            if not self._closed and time.monotonic() - self._last_flush_s >= self._batch_period_s:
                self._flush()

    def take_send_lag(self) -> float:
        """The worst lag of a row behind its wall time when it was handed to Rerun, since
        the last call (0 without rows). What the bridge adds to a viewer's lag: bus, queue
        and batching -- not the viewer's own ingestion or rendering."""
        with self._lock:
            lag, self._send_lag_s = self._send_lag_s, 0.0
            return lag

    def _log(self, entries: tuple[Entry, ...], wall_ns: int, sim_ns: int | None) -> None:
        import numpy as np

        if entries:
            self._send_lag_s = max(self._send_lag_s, (time.time_ns() - wall_ns) / 1e9)
        from kobo.services.bridge.mapping import SIM_TIMELINE, WALL_TIMELINE

        stream = self._stream
        if sim_ns is None:
            stream.disable_timeline(SIM_TIMELINE)
        else:
            stream.set_time(SIM_TIMELINE, duration=np.timedelta64(sim_ns, "ns"))
        stream.set_time(WALL_TIMELINE, timestamp=np.datetime64(wall_ns, "ns"))
        for path, archetype in entries:
            stream.log(path, archetype)

    def _gather(self, entries: tuple[Entry, ...], wall_ns: int, sim_ns: int | None) -> None:
        for path, archetype in entries:
            batches = archetype.as_component_batches()
            descriptors = tuple(b.component_descriptor() for b in batches)
            key = (path, tuple(d.component for d in descriptors), sim_ns is not None)
            rows = self._pending.get(key)
            if rows is None:
                rows = self._pending[key] = _Rows(descriptors, arrays=[[] for _ in batches])
            rows.wall_ns.append(wall_ns)
            if sim_ns is not None:
                rows.sim_ns.append(sim_ns)
            for column, batch in zip(rows.arrays, batches, strict=True):
                column.append(batch.as_arrow_array())

    def _flush(self) -> None:
        import numpy as np
        import pyarrow as pa  # type: ignore[import-untyped]
        import rerun as rr

        from kobo.services.bridge.mapping import SIM_TIMELINE, WALL_TIMELINE

        pending, self._pending = self._pending, {}
        self._last_flush_s = time.monotonic()
        now_ns = time.time_ns()
        for (path, _, _), rows in pending.items():
            self._send_lag_s = max(self._send_lag_s, (now_ns - min(rows.wall_ns)) / 1e9)
            indexes = [
                rr.TimeColumn(WALL_TIMELINE, timestamp=np.array(rows.wall_ns, "datetime64[ns]"))
            ]
            if rows.sim_ns:
                indexes.append(
                    rr.TimeColumn(SIM_TIMELINE, duration=np.array(rows.sim_ns, "timedelta64[ns]"))
                )
            columns = [
                rr.ComponentColumn(
                    descriptor,
                    _Arrow(pa.concat_arrays(arrays)),
                    lengths=[len(a) for a in arrays],
                )
                for descriptor, arrays in zip(rows.descriptors, rows.arrays, strict=True)
            ]
            rr.send_columns(path, indexes, columns, recording=self._stream)
            self.chunks_sent += 1

    def log_now(self, wall_time_s: float, entries: tuple[Entry, ...]) -> None:
        """Log entries on the wall timeline only (the bridge's own counters)."""
        from kobo.services.bridge.mapping import LogFrame

        self.apply(LogFrame(wall_time_s, None, entries))

    def close(self, timeout_s: float = 20.0, compact: bool = True) -> Path | None:
        """Flush and disconnect; complete the file at the record path and compact it
        (with ``compact`` and when the Recorder was made to compact, else see
        :meth:`compact_now`).

        Idempotent. A bridge killed during the compaction leaves the complete (uncompacted)
        recording in place.
        """
        with self._lock:
            if self._closed:
                return self.record_path
            self._closed = True
            try:
                self._flush()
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
        if self._compact and compact:
            self.compact_now(self._compact_timeout_s)
        return self.record_path

    def compact_now(self, timeout_s: float) -> tuple[int, int] | None:
        """Compact the completed recording within ``timeout_s`` (see :func:`compact`);
        sets and returns :attr:`compacted` (None: not compacted, the file kept as it was)."""
        if self.record_path is None or not self._closed or not self.record_path.is_file():
            return None
        self.compacted = compact(self.record_path, timeout_s=timeout_s) if timeout_s > 0 else None
        return self.compacted


def set_aside(record_path: Path) -> list[Path]:
    """Move an earlier recording at ``record_path`` (and a ``.part`` a killed bridge left)
    out of the way, never overwriting anything; returns the new names.

    ``run/kobo.rrd`` becomes ``run/kobo.<mtime>.rrd`` and ``run/kobo.rrd.part`` becomes
    ``run/kobo.<mtime>.unfinished.rrd`` (readable: chunks without footer), with a ``-<n>``
    suffix if that name is taken. A stale ``.compacting`` file is removed.
    """
    moved = []
    compact_tmp = record_path.with_name(record_path.name + ".compacting")
    compact_tmp.unlink(missing_ok=True)
    for source, infix in ((record_path, ""), (partial_path(record_path), ".unfinished")):
        target = keep_earlier(record_path, source, infix)
        if target is not None:
            moved.append(target)
    return moved


def compact(record_path: Path, timeout_s: float = 60.0) -> tuple[int, int] | None:
    """Rewrite ``record_path`` with its chunks compacted (``rerun rrd optimize``), atomically.

    Returns the sizes before and after, or None when the CLI failed (the recording is
    then left as it was). Few large chunks load far faster in a viewer than the many small
    ones a live stream is made of.
    """
    from kobo.services.bridge.viewer import rerun_binary

    target = record_path.with_name(record_path.name + ".compacting")
    before = record_path.stat().st_size
    try:
        result = subprocess.run(
            [str(rerun_binary()), "rrd", "optimize", str(record_path), "-o", str(target)],
            capture_output=True,
            timeout=timeout_s,
            check=False,
            env=_quiet_env(),
        )
        if result.returncode != 0 or not target.is_file():
            target.unlink(missing_ok=True)
            return None
        with target.open("rb") as handle:
            os.fsync(handle.fileno())
        os.replace(target, record_path)
    except (OSError, subprocess.TimeoutExpired):
        target.unlink(missing_ok=True)
        return None
    return before, record_path.stat().st_size


def _quiet_env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("RUST_LOG", "warn")
    return env
