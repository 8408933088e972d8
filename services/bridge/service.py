"""The Rerun bridge service: everything on ``kobo/<cell>/**`` into a recording and a viewer.

The bridge is the only Kobo process that imports rerun. Wiring:

- one FIFO subscription (:meth:`Bus.queue`, ``queue_size`` deep) on ``kobo/<cell>/**``
  decoded with the union :data:`kobo.common.messages.Message`: payloads of unknown type or that
  fail validation are counted per key by the Bus (``bus.stats.malformed``) and dropped; when
  the bridge falls behind, new messages are dropped and counted (``bridge/queue_dropped``);
- :meth:`run` drains the queue on one thread through :class:`RerunMapper` (decimation,
  trails) into a :class:`Recorder` (Rerun's time cursor is thread-local, so all logging
  happens on that thread), which sends rows as columns every ``batch_period_s``; messages
  queued before the stop are still written. Whatever a message holds, the drain loop goes
  on: an exception while mapping or logging one is counted (``bridge/errors``), logged
  (rate-limited) and the message dropped;
- the recording and the live stream carry the blueprint of
  :mod:`kobo.services.bridge.blueprint`; an earlier recording at the same path is moved
  aside, never overwritten, and the file is compacted when closed;
- every ``stats_period_s`` it logs its own counters under ``bridge/`` (received, malformed,
  queue_dropped, backlog, errors, chunks_sent) and ``bridge/send_lag_s``, the worst lag of
  a row behind its stamp when it was handed to Rerun (bus + queue + batching: the bridge's
  share of a viewer's lag);
- the live viewer gets a stream of its own when the bridge also records (``view_rates``,
  the default): the same messages through a second :class:`RerunMapper` with
  ``live_mapping``'s lower rates (:data:`~kobo.services.bridge.config.VIEW_RATES`), sent
  every ``live_batch_period_s``, on the same recording id, without the entities the
  blueprint does not show (:data:`~kobo.services.bridge.blueprint.NOT_SHOWN`: the
  ``bridge/*`` counters, unplotted scalars); the file keeps ``mapping``'s full rates and
  every entity. A browser that renders in software ingests only a few chunks per frame it
  draws (``benchmarks/bridge_viewer_lag.py``), so the live view is kept small;
- :meth:`close` flushes and completes the ``.rrd``, stops the spawned viewer and compacts
  the file, all within ``stop_budget_s`` (inside the supervisor's stop grace): a
  compaction that would not fit is given up with a logged ``bridge.not_compacted`` naming
  ``kobo compact FILE``, and the complete, uncompacted file is kept -- never a cut one.

With ``serve`` it spawns ``rerun --serve-web`` bound to 127.0.0.1 (:class:`LiveViewer`)
and streams to its gRPC proxy; the browser URL is logged as ``bridge.viewer``. The viewer
dies with the bridge (parent-death signal), and its pid is kept in ``viewer_pid_file``
when one is configured (see :mod:`kobo.services.bridge.viewer`).
"""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid
from pathlib import Path

import rerun as rr
import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus, BusStats, MessageQueue
from kobo.services.bridge.blueprint import kobo_blueprint, shown
from kobo.services.bridge.config import BridgeConfig
from kobo.services.bridge.mapping import RerunMapper, static_entries
from kobo.services.bridge.recording import Recorder
from kobo.services.bridge.viewer import LiveViewer

__all__ = ["BridgeService"]

_log = structlog.get_logger(__name__)


def _compacts(config: BridgeConfig) -> bool:
    return config.compact_on_close and bool(config.record_path)


class BridgeService:
    """Subscribes to the whole cell and logs it to Rerun (see the module docstring)."""

    name = "bridge"

    def __init__(self, config: BridgeConfig) -> None:
        if not config.record_path and not config.serve:
            raise ValueError("the bridge needs a record path, serve=true, or both")
        self.config = config
        self.mapper: RerunMapper | None = None
        self.recorder: Recorder | None = None  # the file's (or the only) stream
        self.live_recorder: Recorder | None = None  # the viewer's own stream (view rates)
        self._outputs: list[tuple[RerunMapper, Recorder]] = []
        # The viewer's own stream leaves out what the blueprint does not show.
        self._live_filter = config.blueprint
        self.viewer: LiveViewer | None = None
        self.processed = 0  # messages taken off the queue
        self._bus: Bus | None = None
        self._queue: MessageQueue[m.Message] | None = None
        self._log = _log.bind(service=self.name)
        self._invalid_seen = 0
        self._last_invalid_warning_s = -1e9
        self.errors = 0  # messages whose mapping or logging raised
        self._last_error_warning_s = -1e9

    @property
    def bus_stats(self) -> BusStats | None:
        """The Bus counters (received, malformed per key); None before start."""
        return None if self._bus is None else self._bus.stats

    @property
    def url(self) -> str | None:
        """The live web viewer's URL (None without ``serve``)."""
        return None if self.viewer is None else self.viewer.url

    def start(self, bus: Bus) -> None:
        config = self.config
        self._bus = bus
        if config.serve:
            self.viewer = LiveViewer(
                host=config.bind,
                web_port=config.web_port,
                grpc_port=config.grpc_port,
                server_memory_limit=config.server_memory_limit,
                newest_first=config.newest_first,
                pid_file=Path(config.viewer_pid_file) if config.viewer_pid_file else None,
            )
            self.viewer.start(timeout_s=config.viewer_start_timeout_s)
            self._log.info("bridge.viewer", url=self.viewer.url, grpc=self.viewer.grpc_url)
        record_path = Path(config.record_path) if config.record_path else None
        live_url = None if self.viewer is None else self.viewer.grpc_url
        # With view rates the viewer gets a stream of its own (same recording id: one
        # recording to a viewer that also opens the file later).
        separate_live = live_url is not None and record_path is not None and config.view_rates
        recording_id = str(uuid.uuid4())
        blueprint = (
            kobo_blueprint(config.plot_window_s, world=config.view_3d) if config.blueprint else None
        )

        def recorder(path: Path | None, url: str | None, batch_period_s: float) -> Recorder:
            return Recorder(
                config.application_id,
                record_path=path,
                grpc_url=url,
                recording_id=recording_id,
                batch_period_s=batch_period_s,
                blueprint=blueprint,
                compact=config.compact_on_close,
                compact_timeout_s=config.compact_timeout_s,
            )

        live_only = record_path is None and config.view_rates
        self.mapper = RerunMapper(config.live_mapping if live_only else config.mapping, bus.keys)
        live_period_s = config.live_batch_period_s if config.batch_period_s > 0 else 0.0
        self.recorder = recorder(
            record_path,
            None if separate_live else live_url,
            live_period_s if live_only else config.batch_period_s,
        )
        self._outputs = [(self.mapper, self.recorder)]
        if separate_live:
            self.live_recorder = recorder(None, live_url, live_period_s)
            self._outputs.append((RerunMapper(config.live_mapping, bus.keys), self.live_recorder))
        for moved in self.recorder.set_aside:
            self._log.info("bridge.kept_earlier_recording", path=str(moved))
        for _, output in self._outputs:
            output.log_static(static_entries())
        self._queue = bus.queue(bus.keys.everything, maxsize=config.queue_size)
        self._log.info(
            "bridge.started",
            record=config.record_path or None,
            key=bus.keys.everything.key,
            view_rates=separate_live or live_only,
        )

    def run(self, stop: threading.Event) -> None:
        queue = self._queue
        if queue is None:
            raise RuntimeError("BridgeService.run called before start")
        next_stats_s = time.monotonic() + self.config.stats_period_s
        while not stop.is_set():
            item = queue.get(timeout_s=0.1)
            if item is not None:
                self._process(*item)
            else:
                self._tick()
            if time.monotonic() >= next_stats_s:
                next_stats_s += self.config.stats_period_s
                self._log_stats()
        # What arrived before the stop still goes into the recording (bounded by the queue).
        for _ in range(len(queue)):
            item = queue.get(timeout_s=0.0)
            if item is None:
                break
            self._process(*item)
        self._log_stats()

    def _tick(self) -> None:
        for _, recorder in self._outputs:
            try:
                recorder.tick()
            except Exception as exc:  # a batch Rerun refused must not end the drain loop
                self._error("(batch)", exc)

    def _error(self, key: str, exc: Exception) -> None:
        self.errors += 1
        now = time.monotonic()
        if now - self._last_error_warning_s >= 1.0:  # rate-limited like Bus warnings
            self._last_error_warning_s = now
            self._log.warning(
                "bridge.log_failed", key=key, error=repr(exc)[:300], count=self.errors
            )

    def _process(self, message: m.Message, key: str) -> None:
        assert self.mapper is not None and self.recorder is not None
        self.processed += 1
        received_s = time.time()
        try:
            frame = self.mapper.map(message, key, received_s)
            if frame is not None:
                self.recorder.apply(frame)
            for mapper, recorder in self._outputs[1:]:  # the live view, at its own rates
                live = mapper.map(message, key, received_s)
                if live is not None and self._live_filter:
                    kept = tuple(e for e in live.entries if shown(e[0]))
                    live = dataclasses.replace(live, entries=kept) if kept else None
                if live is not None:
                    recorder.apply(live)
            if frame is not None:
                return
        except Exception as exc:  # whatever a message holds, the bridge goes on
            self._error(key, exc)
            return
        invalid = sum(self.mapper.stats.invalid.values())
        if invalid != self._invalid_seen:
            self._invalid_seen = invalid
            now = time.monotonic()
            if now - self._last_invalid_warning_s >= 1.0:  # rate-limited like Bus warnings
                self._last_invalid_warning_s = now
                self._log.warning("bridge.invalid_content", key=key, count=invalid)

    def _log_stats(self) -> None:
        if self.recorder is None or self._bus is None or self._queue is None:
            return
        stats = self._bus.stats
        # The viewer's share: its stream's send lag and chunks (what it must ingest).
        viewer_side = self.live_recorder or self.recorder
        entries = (
            ("bridge/received", rr.Scalars(float(sum(stats.received.values())))),
            ("bridge/malformed", rr.Scalars(float(stats.total_malformed()))),
            ("bridge/queue_dropped", rr.Scalars(float(self._queue.dropped))),
            ("bridge/backlog", rr.Scalars(float(len(self._queue)))),
            ("bridge/errors", rr.Scalars(float(self.errors))),
            ("bridge/send_lag_s", rr.Scalars(viewer_side.take_send_lag())),
            ("bridge/chunks_sent", rr.Scalars(float(viewer_side.chunks_sent))),
        )
        now_s = time.time()
        for _, recorder in self._outputs[:1] if self._live_filter else self._outputs:
            recorder.log_now(now_s, entries)  # the live view shows no bridge/* counters

    def close(self) -> None:
        config = self.config
        deadline_s = time.monotonic() + config.stop_budget_s
        try:
            if self.recorder is not None:
                # Flush and complete the file, stop the viewer, then compact in what is left
                # of the stop budget: a SIGKILL at the end of the supervisor's grace must find
                # the recording complete (compaction writes aside and renames, so even a kill
                # during it leaves the whole, uncompacted file).
                flush_s = min(config.flush_timeout_s, config.stop_budget_s)
                if self.live_recorder is not None:
                    self.live_recorder.close(timeout_s=flush_s)
                path = self.recorder.close(
                    timeout_s=max(0.1, min(flush_s, deadline_s - time.monotonic())),
                    compact=False,
                )
                if self.viewer is not None:
                    self.viewer.close()
                left_s = min(config.compact_timeout_s, deadline_s - time.monotonic())
                if _compacts(config) and path is not None:
                    self.recorder.compact_now(left_s)
                self._log.info(
                    "bridge.recorded",
                    path=None if path is None else str(path),
                    frames=self.recorder.frames,
                    processed=self.processed,
                    malformed=0 if self._bus is None else self._bus.stats.total_malformed(),
                    dropped=0 if self._queue is None else self._queue.dropped,
                    decimated=0
                    if self.mapper is None
                    else sum(self.mapper.stats.decimated.values()),
                    invalid=0 if self.mapper is None else sum(self.mapper.stats.invalid.values()),
                    errors=self.errors,
                    compacted=self.recorder.compacted,
                )
                if self.recorder.compacted is None and _compacts(config) and path is not None:
                    self._log.warning(
                        "bridge.not_compacted",
                        path=str(path),
                        budget_s=round(max(left_s, 0.0), 1),
                        note="the recording is complete; a viewer loads it faster compacted",
                        hint=f"kobo compact {path}",
                    )
        finally:
            if self.viewer is not None:
                self.viewer.close()
