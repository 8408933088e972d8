"""Who commands the robot: the control holder and its lease (pure, no bus, no MuJoCo).

One holder at a time (a service name); while nobody holds control, every allowed source may
command. A :class:`ControlArbiter` decides, for each request and each command, from what it
has seen (see :mod:`kobo.common.control` for the protocol). Thread-safe: zenoh callbacks ask
it, the physics thread tells it when the robot rests.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

from kobo.common import messages as m

__all__ = ["ControlArbiter", "Verdict"]


@dataclass(frozen=True, slots=True)
class Verdict:
    """Whether a command executes, and why not."""

    execute: bool
    reason: str = ""


class ControlArbiter:
    """The holder of control, its lease and the refused-command count."""

    def __init__(self, lease_s: float, allowed: tuple[str, ...] = ()) -> None:
        self.lease_s = lease_s
        self.allowed = frozenset(allowed)
        self._lock = threading.Lock()
        self._holder = ""
        self._last_command_s = 0.0  # when the holder last commanded (monotonic)
        self._resting = True
        self.refused = 0
        self.changes: list[m.ControlState] = []  # to publish; drained by the service

    @property
    def holder(self) -> str:
        with self._lock:
            return self._holder

    def may_command(self, source: str) -> bool:
        return not self.allowed or source in self.allowed

    def set_resting(self, resting: bool) -> None:
        with self._lock:
            self._resting = resting

    def request(self, request: m.ControlRequest, now_s: float, sim_time_s: float) -> None:
        """Grant or refuse a take / release (refusals leave the holder unchanged)."""
        who = request.holder
        with self._lock:
            if not self.may_command(who):
                return
            holder = self._holder
            if not request.take:
                if holder and (holder == who or request.force):
                    self._change("", "released", now_s, sim_time_s)
                return
            if holder == who:
                self._last_command_s = now_s  # taking again renews the lease
                return
            expired = self._resting and now_s - self._last_command_s >= self.lease_s
            if not holder:
                reason = "taken"
            elif request.force:
                reason = "forced"
            elif expired:
                reason = "lease expired"
            else:
                return
            self._change(who, reason, now_s, sim_time_s)
            self._last_command_s = now_s

    def gone(self, service: str, now_s: float, sim_time_s: float) -> bool:
        """The holder's liveliness token went away: free control. True if it held it."""
        with self._lock:
            if service and self._holder == service:
                self._change("", "holder gone", now_s, sim_time_s)
                return True
            return False

    def check(self, command: m.SimCommand, source: str, now_s: float) -> Verdict:
        """Whether ``command`` from ``source`` executes (a stop from an allowed source does)."""
        with self._lock:
            if not self.may_command(source):
                self.refused += 1
                return Verdict(False, f"{source or 'an unnamed sender'} may not command")
            if isinstance(command, m.SimStop):
                return Verdict(True)
            if self._holder and source != self._holder:
                self.refused += 1
                return Verdict(False, f"{self._holder} holds control, not {source or '?'}")
            if self._holder:
                self._last_command_s = now_s
            return Verdict(True)

    def snapshot(self, now_s: float, sim_time_s: float, reason: str = "") -> m.ControlState:
        with self._lock:
            return m.ControlState(
                holder=self._holder, stamp_s=now_s, sim_time_s=sim_time_s, reason=reason
            )

    def _change(self, holder: str, reason: str, now_s: float, sim_time_s: float) -> None:
        previous, self._holder = self._holder, holder
        self.changes.append(
            m.ControlState(
                holder=holder,
                stamp_s=now_s,
                sim_time_s=sim_time_s,
                previous=previous,
                reason=reason,
            )
        )
