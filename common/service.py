"""Running a service: join the bus, declare liveliness, run until SIGTERM/SIGINT, close.

A service is any object with ``name``, ``start(bus)``, ``run(stop)`` and ``close()``
(:class:`Service`). :func:`run_service` owns the process-level concerns so that services
stay testable: in tests, :func:`kobo.common.testing.running` drives the same object on a thread
against an in-process router.

:func:`run_services` runs several services in one process (as ROS 2 component containers
do): one zenoh session shared by all, one :class:`Bus` (and liveliness token) per service,
each ``run`` on its own thread. A message one of them publishes reaches the others through
zenoh's session-local delivery: no router hop, no serialisation through a socket.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Sequence
from types import FrameType
from typing import Protocol

import structlog
from threadpoolctl import threadpool_limits

from kobo.common.bus import Bus, BusConfig, BusError, open_session
from kobo.common.keys import Keys

__all__ = ["COLOCATED_SWITCH_INTERVAL_S", "Service", "ServiceBase", "run_service", "run_services"]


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
        with contextlib.ExitStack() as stack:
            try:
                session = stack.enter_context(open_session(bus_config))
            except BusError as exc:
                # No router answered (or a listener cannot bind): one line, not a traceback.
                log.error("service.no_bus", error=" ".join(str(exc).split()))
                return 1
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


# How long a thread may hold the GIL while another waits for it. Python's default, 5 ms,
# is a third of the wrist-to-plan budget: a woken adaptation thread waited behind the
# perception thread (measured with benchmarks/adaptation_latency.py, colocated, two runs
# each on a loaded 2-core machine: wake p99 9.9 / 64 ms at 5 ms, 6.0 / 2.6 ms at 0.5 ms;
# end-to-end p99 102 / 144 ms against 73 / 38 ms).
COLOCATED_SWITCH_INTERVAL_S = 0.0005


def run_services(
    services: Sequence[Service],
    bus_config: BusConfig,
    switch_interval_s: float = COLOCATED_SWITCH_INTERVAL_S,
) -> int:
    """Run ``services`` in this process on one shared session until SIGTERM or SIGINT.

    Each service gets its own :class:`Bus` (its name, counters and liveliness token) and its
    own thread for ``run``; they start in order and close in reverse. When one ``run``
    raises, the others are stopped too and the exit code is 1, so that a supervisor
    restarts the group as a whole (as it would a single service). The GIL is handed over
    every ``switch_interval_s`` (:data:`COLOCATED_SWITCH_INTERVAL_S`) while the group runs.
    """
    names = [service.name for service in services]
    if len(set(names)) != len(names) or not names:
        raise ValueError(f"colocated services must be distinct and at least one: {names}")
    log = structlog.get_logger(__name__).bind(service="+".join(names))
    stop = threading.Event()
    failed: list[str] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("service.signal", signal=signal.Signals(signum).name)
        stop.set()

    def body(service: Service) -> None:
        try:
            service.run(stop)
        except Exception:
            failed.append(service.name)
            log.exception("service.run_failed", failed=service.name)
        finally:
            stop.set()  # one member down: the group goes down and is restarted together

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    previous_interval_s = sys.getswitchinterval()
    sys.setswitchinterval(switch_interval_s)
    started: list[tuple[Service, Bus]] = []
    threads: list[threading.Thread] = []
    try:
        # BLAS's thread pool is the process's: the members' own one-thread limits, entered
        # and left on different threads, would restore each other's counts. One BLAS thread
        # for the whole group (every colocatable service pins it anyway).
        with threadpool_limits(1), open_session(bus_config) as session:
            try:
                for service in services:
                    bus = Bus(session, service=service.name, keys=Keys(bus_config.cell))
                    started.append((service, bus))
                    service.start(bus)
                for _, bus in started:
                    bus.declare_alive()
                log.info("service.ready", services=names, connect=list(bus_config.connect))
                for service, _ in started:
                    thread = threading.Thread(
                        target=body, args=(service,), name=f"{service.name}-run"
                    )
                    threads.append(thread)
                    thread.start()
                stop.wait()
            finally:
                stop.set()
                for thread in threads:
                    thread.join()
                for service, bus in reversed(started):
                    bus.close()  # first: no callback may change state while it is persisted
                    service.close()
                log.info("service.stopped", services=names, failed=failed)
    finally:
        sys.setswitchinterval(previous_interval_s)
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return 1 if failed else 0
