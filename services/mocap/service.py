"""The injector service: paced wrist samples -> WristPose on ``kobo/<cell>/mocap/<subject>/wrist``.

Thin wiring around :mod:`kobo.services.mocap.injector`: the pacing (no drops, bounded-rate
catch-up after stalls) is pure code; this file only encodes and publishes. Publishing uses
the wrist topic's declared stream delivery (express, best effort: under congestion zenoh
drops a sample instead of blocking the pacer), the backpressure a 150 Hz stream wants;
consumers read it newest-wins (``Bus.latest`` / ``latest_per_key``), and ``seq``
(0, 1, 2, ...) reveals drops. ``block_on_congestion = true`` blocks instead (no transport
drops; the pacer then catches up after the wait).

Liveliness token ``inject-<subject>``; the service returns from ``run`` (and the process
exits 0) when the stream ends, unless it loops.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.keys import EVENT, Topic
from kobo.services.mocap.config import InjectConfig
from kobo.services.mocap.injector import Pacer, ReplayStats, Sample, replay

__all__ = ["InjectorService"]

_log = structlog.get_logger(__name__)


class InjectorService:
    """Replays ``samples`` for ``config.subject`` at ``config.speed``."""

    def __init__(self, config: InjectConfig, samples: Iterable[Sample]) -> None:
        self.config = config
        self.name = f"inject-{config.subject}"
        self._samples = samples
        self._bus: Bus | None = None
        self._topic: Topic[m.WristPose] | None = None
        self.stats = ReplayStats()
        self.finished = threading.Event()  # set when run() returns (stream ended or stopped)

    def start(self, bus: Bus) -> None:
        self._bus = bus
        topic = bus.keys.wrist(self.config.subject)
        # The declared stream delivery drops under congestion; a replay that must not lose a
        # sample blocks the pacer instead (it catches up after the wait).
        self._topic = topic.with_delivery(EVENT) if self.config.block_on_congestion else topic

    def _wait_for_listener(self, bus: Bus, stop: threading.Event) -> None:
        # A subscriber's route reaches a fresh client session shortly after it connects;
        # waiting (bounded) for a match keeps the first samples from going nowhere.
        if self.config.wait_subscriber_s <= 0 or self._topic is None:
            return
        bus.wait_for_subscriber(self._topic, self.config.wait_subscriber_s, stop)

    def run(self, stop: threading.Event) -> None:
        bus = self._bus
        topic = self._topic
        if bus is None or topic is None:
            raise RuntimeError("InjectorService.run before start")
        try:
            self._wait_for_listener(bus, stop)
            subject = self.config.subject
            # Stamps: the scheduled monotonic time on the wall clock (see injector.py).
            wall_minus_mono = time.time() - time.monotonic()
            seq = 0

            def emit(sample: Sample, due_s: float) -> None:
                nonlocal seq
                pose = m.WristPose(
                    subject=subject,
                    stamp_s=due_s + wall_minus_mono,
                    position_m=sample.position_m,
                    orientation_wxyz=sample.quat_wxyz,
                    seq=seq,
                )
                bus.publish(topic, pose)
                seq += 1

            pacer = Pacer(
                speed=self.config.speed,
                max_lag_s=self.config.max_lag_s,
                catchup_factor=self.config.catchup_factor,
            )
            self.stats = pacer.stats
            _log.info("inject.start", subject=subject, key=topic.key, speed=self.config.speed)
            replay(self._samples, pacer, clock=time.monotonic, wait=stop.wait, emit=emit)
            _log.info(
                "inject.end",
                subject=subject,
                emitted=self.stats.emitted,
                late=self.stats.late,
                rebases=self.stats.rebases,
                shifted_s=round(self.stats.shifted_s, 4),
                stopped=stop.is_set(),
            )
        finally:
            self.finished.set()

    def close(self) -> None:
        self._bus = None
