"""Control of the robot: one commanding service at a time (client side of the sim's protocol).

The sim executes the commands of one *holder* only (skills, adaptation, learner or an
operator); a :class:`~kobo.common.messages.SimStop` from anyone allowed to command is always
obeyed. A service takes control before it commands and may release it when done::

    control = SimControl(bus)        # the holder's name is bus.service
    if control.take():               # cheap when already held (tracks ``sim/control``)
        bus.publish(bus.keys.sim_command, command)

Protocol (served by the sim on ``sim/status``): a :class:`~kobo.common.messages.ControlRequest`
is granted when nobody holds control, when the requester already does, when the holder's
lease has run out (it has not commanded for the sim's ``control_lease_s`` and the robot is at
rest), when the holder's liveliness token is gone, or with ``force`` (an operator). The reply
is the :class:`~kobo.common.messages.SimStatus` after the request; it was granted when its
``control_holder`` is the requester. Every change is published on ``sim/control``.

Blocking: :meth:`SimControl.take` queries the sim (up to ``timeout_s``) unless control is
known to be held; call it from a service's own thread, not from a zenoh callback. A service
that streams commands from a real-time loop (the adaptation's replans) calls
``take(wait=False)``: the request goes out from a worker thread and its answer is taken up
by a later call, so a missing sim or a refusal never holds a replan's command back (without
a sim, the blocking query went out once a second, each time between a replan and its
command). Until the answer comes the caller commands without control, which the sim
executes when nobody holds control and refuses (and counts) when someone else does.
"""

from __future__ import annotations

import contextlib
import time
from concurrent.futures import Future, ThreadPoolExecutor

import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus, BusError

__all__ = ["SimControl"]

_log = structlog.get_logger(__name__)
_RETRY_REFUSED_S = 0.25  # another holder: its lease may run out soon
_RETRY_NO_SIM_S = 1.0  # no sim answered


class SimControl:
    """Take and release control of the sim for the service of ``bus``."""

    def __init__(self, bus: Bus, *, timeout_s: float = 2.0) -> None:
        self._bus = bus
        self._timeout_s = timeout_s
        self._state = bus.latest(bus.keys.sim_control)
        self._granted = False
        self.refusals = 0
        self._last_log = -1e9
        self._retry_s = -1e9  # after a refusal or no answer, do not ask again before this
        self._refused_by: str | None = None  # the holder announced when we were refused
        self._pending: Future[m.SimStatus | None] | None = None  # take(wait=False) in flight
        self._worker: ThreadPoolExecutor | None = None

    @property
    def name(self) -> str:
        return self._bus.service

    def holder(self) -> str | None:
        """The holder last announced on ``sim/control`` ("" free, None: not heard yet)."""
        state = self._state.get()
        return None if state is None else state.holder

    def held(self) -> bool:
        """Whether this service holds control, as far as it knows."""
        holder = self.holder()
        return self._granted if holder is None else holder == self.name

    def take(self, *, force: bool = False, wait: bool = True) -> bool:
        """Take control (no-op when held); False when refused or the sim did not answer.

        A caller may command anyway: the sim refuses (and counts) the commands of a sender
        that lacks control while another service holds it. ``wait=False``: do not block on
        the sim; the request is sent in the background and its answer counts from the next
        call on (False until then).
        """
        now = time.monotonic()
        if self._pending is not None and self._pending.done():
            pending, self._pending = self._pending, None
            self._settle(pending.result() if pending.exception() is None else None, now)
        if not force and self._granted and self.held():
            return True
        if not force and now < self._retry_s and self.holder() == self._refused_by:
            return False  # nothing changed since the refusal (a change is announced at once)
        request = m.ControlRequest(holder=self.name, take=True, force=force)
        if wait:
            self._settle(self._ask(request), now)
        elif self._pending is None:
            if self._worker is None:
                self._worker = ThreadPoolExecutor(1, thread_name_prefix=f"{self.name}-control")
            self._pending = self._worker.submit(self._ask, request)
        return self._granted

    def _settle(self, status: m.SimStatus | None, now: float) -> None:
        """Take up the sim's answer to a take (None: no answer)."""
        self._granted = status is not None and status.control_holder == self.name
        if self._granted:
            return
        # Streaming services call take() per command: a refused or unanswered one must
        # not turn into a query per command (a missing sim answers within zenoh's timeout).
        self._retry_s = now + (_RETRY_NO_SIM_S if status is None else _RETRY_REFUSED_S)
        self._refused_by = self.holder()
        self.refusals += 1
        self._warn(
            "control.refused",
            holder=status.control_holder if status is not None else "?",
            refusals=self.refusals,
        )

    def close(self) -> None:
        """Stop the background worker of ``take(wait=False)`` (an answer in flight is dropped)."""
        if self._worker is not None:
            self._worker.shutdown(wait=False, cancel_futures=True)
            self._worker = None
        self._pending = None

    def release(self) -> None:
        """Give control back (only when held; the sim ignores a release by anyone else)."""
        if self._pending is not None:  # a take still in flight: the release comes after it
            pending, self._pending = self._pending, None
            with contextlib.suppress(Exception):  # no answer: nothing we know of to release
                self._settle(pending.result(timeout=self._timeout_s), time.monotonic())
        if self._granted:
            self._ask(m.ControlRequest(holder=self.name, take=False))
        self._granted = False

    def _ask(self, request: m.ControlRequest) -> m.SimStatus | None:
        bus = self._bus
        try:
            return bus.query(bus.keys.sim_status, request, timeout_s=self._timeout_s)
        except BusError as exc:
            self._warn("control.no_answer", error=str(exc))
            return None

    def _warn(self, event: str, **fields: object) -> None:
        now = time.monotonic()
        if now - self._last_log >= 1.0:  # a service retrying every command must not flood
            self._last_log = now
            _log.warning(event, service=self.name, **fields)
