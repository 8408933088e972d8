"""Helpers for integration tests against a real in-process zenoh router.

The ``router`` fixture comes from the pytest plugin :mod:`kobo.common.pytest_plugin`, which
pytest loads by itself wherever Kobo is installed (entry point ``pytest11``)::

    def test_sim_publishes(router: str) -> None:
        with running(SimService(SimConfig()), router), client_bus(router) as bus:
            state = bus.latest(bus.keys.sim_joint_state, JointState).wait(5.0)
            assert state is not None

``router`` is an endpoint such as ``tcp/127.0.0.1:40123`` on an ephemeral port. No test
sleeps to synchronise: wait on liveliness (:func:`wait_alive`) or on a received message.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any, TypeVar

from kobo.common.bus import Bus, BusConfig, open_session
from kobo.common.keys import Keys, Topic
from kobo.common.net import free_endpoint
from kobo.common.service import Service

__all__ = [
    "CHROMIUM",
    "CHROMIUM_ARGS",
    "client_bus",
    "free_endpoint",
    "in_process_router",
    "running",
    "wait_alive",
    "wait_for_subscriber",
    "wait_until",
]

S = TypeVar("S", bound=Service)

# Debian's headless Chromium (deploy/install-system-deps.sh) for the browser tests and the
# viewer-lag benchmark: no GPU here, and nothing that reaches for the network.
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@contextmanager
def in_process_router(endpoint: str | None = None) -> Iterator[str]:
    """A router-mode session listening on ``endpoint`` (ephemeral by default)."""
    endpoint = endpoint or free_endpoint()
    with open_session(BusConfig(mode="router", listen=(endpoint,), connect=())):
        yield endpoint


def bus_config(endpoint: str, cell: str = "lab") -> BusConfig:
    return BusConfig(mode="client", connect=(endpoint,), cell=cell, connect_timeout_s=5.0)


@contextmanager
def client_bus(endpoint: str, service: str = "test", cell: str = "lab") -> Iterator[Bus]:
    """A Bus on a client session of the router at ``endpoint``."""
    with open_session(bus_config(endpoint, cell)) as session:
        bus = Bus(session, service=service, keys=Keys(cell))
        try:
            yield bus
        finally:
            bus.close()


@contextmanager
def running(service: S, endpoint: str, cell: str = "lab", alive: bool = True) -> Iterator[S]:
    """Run ``service`` on a thread against the router at ``endpoint`` until exit.

    Returns once ``start`` has finished and the liveliness token is declared; re-raises an
    exception from ``run`` at exit.
    """
    stop = threading.Event()
    failure: list[BaseException] = []
    with open_session(bus_config(endpoint, cell)) as session:
        bus = Bus(session, service=service.name, keys=Keys(cell))
        try:
            service.start(bus)
        except BaseException:
            # The Service contract (and run_service): close is called after a failed start.
            bus.close()  # first: no callback may run while the service persists
            service.close()
            raise
        if alive:
            bus.declare_alive()

        def body() -> None:
            try:
                service.run(stop)
            except BaseException as exc:
                failure.append(exc)

        thread = threading.Thread(target=body, name=f"{service.name}-run", daemon=True)
        thread.start()
        try:
            yield service
        finally:
            stop.set()
            thread.join(timeout=10.0)
            bus.close()  # first: no callback may run while the service persists
            service.close()
    if thread.is_alive():
        raise RuntimeError(f"{service.name}.run did not return within 10 s of stop")
    if failure:
        raise failure[0]


def wait_alive(bus: Bus, service: str, timeout_s: float = 5.0) -> bool:
    """True once ``service``'s liveliness token is seen."""
    return service in bus.wait_for_services({service}, timeout_s)


def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0, poll_s: float = 0.01) -> bool:
    """Poll ``predicate`` until true or timeout (for state not observable as an event)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return predicate()


def wait_for_subscriber(bus: Bus, topic: Topic[Any], timeout_s: float = 5.0) -> bool:
    """True once some subscriber matches ``key``, so a message published next is not lost."""
    return bus.wait_for_subscriber(topic, timeout_s)
