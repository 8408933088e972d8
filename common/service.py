"""Running a service: join the bus, declare liveliness, run until SIGTERM/SIGINT, close.

A service is any object with ``name``, ``start(bus)``, ``run(stop)`` and ``close()``
(:class:`Service`). :func:`run_service` owns the process-level concerns so that services
stay testable: in tests, :func:`kobo.common.testing.running` drives the same object on a thread
against an in-process router.
"""

from __future__ import annotations

import signal
import threading
from types import FrameType
from typing import Protocol

import structlog

from kobo.common.bus import Bus, BusConfig, open_session
from kobo.common.keys import Keys

__all__ = ["Service", "ServiceBase", "run_service"]


class Service(Protocol):
    name: str

    def start(self, bus: Bus) -> None:
        """Declare subscriptions and publishers, load state. Called once."""

    def run(self, stop: threading.Event) -> None:
        """The main loop; return soon after ``stop`` is set."""

    def close(self) -> None:
        """Persist and release; called once, also after a failed start."""


class ServiceBase:
    """Defaults for services whose work happens in subscription callbacks."""

    name = "service"

    def start(self, bus: Bus) -> None:
        self.bus = bus

    def run(self, stop: threading.Event) -> None:
        stop.wait()

    def close(self) -> None:
        return None


def run_service(service: Service, bus_config: BusConfig) -> int:
    """Run ``service`` in this process until SIGTERM or SIGINT; returns an exit code."""
    log = structlog.get_logger(__name__).bind(service=service.name)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("service.signal", signal=signal.Signals(signum).name)
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        with open_session(bus_config) as session:
            bus = Bus(session, service=service.name, keys=Keys(bus_config.cell))
            try:
                service.start(bus)
                bus.declare_alive()
                log.info("service.ready", connect=list(bus_config.connect), mode=bus_config.mode)
                service.run(stop)
            finally:
                # Undeclare first: no callback may change state while it is persisted, and
                # dependants see the token go before the service has let go of anything.
                bus.close()
                service.close()
                log.info("service.stopped", malformed=bus.stats.total_malformed())
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return 0
