"""Bus wiring of the simulated Panda: commands in, joint states / executed commands out.

Keys (see :mod:`kobo.common.keys`): subscribes ``sim/command``
(:data:`~kobo.common.messages.SimCommand`;
malformed or wrongly typed payloads are counted and logged by the Bus and dropped),
publishes ``sim/joint_state`` (:class:`~kobo.common.messages.JointState`, ``publish_rate_hz``,
newest wins / dropped under congestion) and ``sim/executed``
(:class:`~kobo.common.messages.ExecutedCommand`, one per accepted command, naming its
sender in ``source``) and ``sim/control`` (:class:`~kobo.common.messages.ControlState`, on
every change of the control holder and every second), and serves ``sim/status``
(``SimStatusRequest`` → ``SimStatus``; ``SimReset`` → ``SimStatus`` after the reset;
``ControlRequest`` → ``SimStatus`` after taking or releasing control).

Control (:mod:`.control`, protocol in :mod:`kobo.common.control`): while a service holds
control only its commands execute; the others are refused and counted
(``SimStatus.commands_refused``). A ``SimStop`` from anyone allowed to command is always
obeyed, and a command of the holder that arrived before it is dropped. When the holder's
liveliness token goes away, control is freed and the robot brakes.

Threads: one physics thread (:meth:`SimService.run`) owns MuJoCo and the :class:`PandaSim`.
Zenoh callbacks only hand over: commands through a newest-wins slot (a command superseded
before the next tick is never executed, and counted), resets through a queue with a future
the query handler waits on, status through a snapshot the physics thread refreshes each tick.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout

import msgspec
import structlog
from threadpoolctl import threadpool_limits

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.services.sim.config import SimConfig
from kobo.services.sim.control import ControlArbiter
from kobo.services.sim.pacing import Pacer
from kobo.services.sim.robot import InvalidCommandError, PandaSim

__all__ = ["SimService"]

_log = structlog.get_logger(__name__)
StatusRequest = m.SimStatusRequest | m.SimReset | m.ControlRequest
_CONTROL_REPEAT_S = 1.0  # re-announce the holder this often (late joiners, the console)


class _Pending:
    """A command waiting for the next tick: the command, its sender and arrival number."""

    __slots__ = ("command", "seq", "source")

    def __init__(self, command: m.SimCommand, source: str, seq: int) -> None:
        self.command, self.source, self.seq = command, source, seq


class _NewestWins:
    """Thread-safe slots: ``put`` overwrites, ``take`` empties.

    Stops have a slot of their own, so that a stop from someone other than the holder is
    executed even when the holder's next command arrives in the same tick; a command that
    arrived before the stop is dropped (its arrival number is lower).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: _Pending | None = None
        self._stop: _Pending | None = None
        self._seq = 0
        self.superseded = 0

    def put(self, value: m.SimCommand, source: str = "") -> None:
        with self._lock:
            self._seq += 1
            pending = _Pending(value, source, self._seq)
            if isinstance(value, m.SimStop):
                self._stop = pending
                return
            if self._value is not None:
                self.superseded += 1
            self._value = pending

    def take(self) -> tuple[_Pending | None, _Pending | None]:
        """(stop, command) due now; the command only if it arrived after the stop."""
        with self._lock:
            stop, value = self._stop, self._value
            self._stop = self._value = None
        if stop is not None and value is not None and value.seq < stop.seq:
            self.superseded += 1
            value = None
        return stop, value


class SimService:
    """The ``sim`` service (see the module docstring)."""

    name = "sim"

    def __init__(
        self, config: SimConfig | None = None, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.config = config or SimConfig()
        self.sim = PandaSim(self.config)
        self._clock = clock
        self._commands = _NewestWins()
        self._resets: queue.Queue[tuple[m.SimReset, Future[m.SimStatus]]] = queue.Queue()
        self.pacer = Pacer(
            self.config.physics_dt_s,
            self.config.max_catchup_steps_per_tick,
            self.config.max_lag_s,
            self.config.rtf_window_s,
        )
        self._status_lock = threading.Lock()
        self._status = self.sim.status()
        self._last_reject_log = -1e9
        self._last_refuse_log = -1e9
        self.control = ControlArbiter(self.config.control_lease_s, self.config.allowed_sources)
        self._next_control_s = 0.0
        self._limits_seen = (0, 0, 0, 0)
        self._last_limit_log = -1e9
        self._bus: Bus | None = None

    # --- bus side (zenoh threads) ------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self._bus = bus
        bus.subscribe_from(bus.keys.sim_command, self._on_command)
        bus.serve(bus.keys.sim_status, self._on_status)
        bus.watch_alive(self._on_alive)

    def _on_command(self, command: m.SimCommand, _key: str, source: str) -> None:
        now = time.monotonic()
        verdict = self.control.check(command, source, now)
        if verdict.execute:
            self._commands.put(command, source)
            return
        if now - self._last_refuse_log >= 1.0:  # a streaming non-holder must not flood
            self._last_refuse_log = now
            _log.warning(
                "sim.command_refused",
                source=source,
                reason=verdict.reason,
                refused=self.control.refused,
            )

    def _on_alive(self, service: str, alive: bool) -> None:
        if not alive and self.control.gone(service, time.monotonic(), self.sim.sim_time_s):
            # Nobody is left to stop a motion of the service that died: brake now.
            self._commands.put(m.SimStop(), "sim")

    def _on_status(self, request: StatusRequest) -> m.SimStatus:
        if isinstance(request, m.ControlRequest):
            self.control.request(request, time.monotonic(), self.sim.sim_time_s)
        elif isinstance(request, m.SimReset):
            future: Future[m.SimStatus] = Future()
            self._resets.put((request, future))
            try:
                future.result(timeout=2.0)  # raises the physics thread's InvalidCommandError
            except FutureTimeout as exc:
                raise RuntimeError("the physics loop did not take the reset within 2 s") from exc
        return self.status()

    def status(self) -> m.SimStatus:
        """The newest status snapshot, with the Bus's malformed-command count."""
        with self._status_lock:
            status = self._status
        malformed = (
            0 if self._bus is None else self._bus.stats.malformed[self._bus.keys.sim_command.key]
        )
        return msgspec.structs.replace(
            status,
            commands_malformed=malformed,
            sim_time_dropped_s=self.pacer.dropped_s,
            control_holder=self.control.holder,
            commands_refused=self.control.refused,
        )

    # --- physics thread ----------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        bus = self._bus
        if bus is None:
            raise RuntimeError("SimService.run before start")
        period_s = 1.0 / self.config.publish_rate_hz
        sim = self.sim
        # Small matrices in a real-time loop: multithreaded BLAS only adds overhead here.
        with threadpool_limits(1):
            self.pacer.start(self._clock(), sim.sim_time_s)
            next_publish = self._clock()
            while not stop.is_set():
                self._take_resets()
                self._take_command(bus)
                brakes = sim.counters.watchdog_brakes
                sim.step(self.pacer.steps_due(self._clock(), sim.sim_time_s))
                now = self._clock()
                self.pacer.record(now, sim.sim_time_s)
                if sim.counters.watchdog_brakes != brakes:
                    _log.warning("sim.watchdog_brake", command_id=sim.command_id)
                self._report_limits(now)
                # Status first: whoever saw a published state must find it in the status.
                self._refresh_status()
                self.control.set_resting(sim.mode == "idle")
                self._publish_control(bus, now)
                if now >= next_publish:
                    bus.publish(bus.keys.sim_joint_state, sim.state())
                    next_publish += period_s
                    if next_publish < now:  # after a stall: keep the rate, skip the backlog
                        next_publish = now + period_s
                stop.wait(max(0.0, next_publish - self._clock()))

    def _report_limits(self, now: float) -> None:
        """Log (at most once a second) when the measured motion broke Franka's limits or the
        collision reflex held the arm: neither should happen, so each one is worth a line."""
        c = self.sim.counters
        seen = (
            c.velocity_violations,
            c.acceleration_violations,
            c.position_violations,
            c.reflex_stops,
        )
        if seen != self._limits_seen and now - self._last_limit_log >= 1.0:
            self._limits_seen, self._last_limit_log = seen, now
            _log.warning(
                "sim.limits",
                velocity_violations=c.velocity_violations,
                acceleration_violations=c.acceleration_violations,
                position_violations=c.position_violations,
                reflex_stops=c.reflex_stops,
                max_velocity_ratio=round(c.max_velocity_ratio, 4),
            )

    def _take_resets(self) -> None:
        while True:
            try:
                request, future = self._resets.get_nowait()
            except queue.Empty:
                return
            try:
                status = self.sim.reset(request.position_rad)
            except InvalidCommandError as exc:
                future.set_exception(exc)
                continue
            # A command that arrived before the reset must not move the robot after it.
            stale = any(p is not None for p in self._commands.take())
            _log.info(
                "sim.reset", position_rad=request.position_rad, dropped_command=stale is not None
            )
            with self._status_lock:
                self._status = status
            future.set_result(status)

    def _publish_control(self, bus: Bus, now: float) -> None:
        changes, self.control.changes = self.control.changes, []
        for change in changes:
            _log.info(
                "sim.control", holder=change.holder, previous=change.previous, reason=change.reason
            )
            bus.publish(bus.keys.sim_control, change)
        if changes or now >= self._next_control_s:
            if not changes:
                bus.publish(
                    bus.keys.sim_control, self.control.snapshot(time.time(), self.sim.sim_time_s)
                )
            self._next_control_s = now + _CONTROL_REPEAT_S

    def _take_command(self, bus: Bus) -> None:
        for pending in self._commands.take():
            if pending is not None:
                self._execute(bus, pending.command, pending.source)

    def _execute(self, bus: Bus, command: m.SimCommand, source: str) -> None:
        try:
            executed = self.sim.command(command)
        except InvalidCommandError as exc:
            now = self._clock()
            if now - self._last_reject_log >= 1.0:  # streamed bad commands must not flood
                self._last_reject_log = now
                _log.warning(
                    "sim.command_rejected",
                    command_id=command.command_id,
                    error=str(exc),
                    rejected=self.sim.counters.commands_rejected,
                )
            return
        if executed.clipped:
            _log.info("sim.command_clipped", command_id=executed.command_id, detail=executed.detail)
        self._refresh_status()
        bus.publish(bus.keys.sim_executed, msgspec.structs.replace(executed, source=source))

    def _refresh_status(self) -> None:
        status = self.sim.status(self.pacer.real_time_factor)
        with self._status_lock:
            self._status = status

    def close(self) -> None:
        c = self.sim.counters
        _log.info(
            "sim.closed",
            sim_time_s=round(self.sim.sim_time_s, 3),
            accepted=c.commands_accepted,
            rejected=c.commands_rejected,
            clipped=c.targets_clipped,
            superseded=self._commands.superseded,
            refused=self.control.refused,
            watchdog_brakes=c.watchdog_brakes,
            dropped_s=round(self.pacer.dropped_s, 3),
        )
