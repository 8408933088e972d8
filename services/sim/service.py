"""Bus wiring of the simulated Panda: commands in, joint states / executed commands out.

Keys (see :mod:`kobo.common.keys`): subscribes ``sim/command``
(:data:`~kobo.common.messages.SimCommand`;
malformed or wrongly typed payloads are counted and logged by the Bus and dropped),
publishes ``sim/joint_state`` (:class:`~kobo.common.messages.JointState`, ``publish_rate_hz``,
newest wins / dropped under congestion) and ``sim/executed``
(:class:`~kobo.common.messages.ExecutedCommand`, one per accepted command), and serves
``sim/status`` (``SimStatusRequest`` → ``SimStatus``; ``SimReset`` → ``SimStatus`` after
the reset).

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
from kobo.services.sim.pacing import Pacer
from kobo.services.sim.robot import InvalidCommandError, PandaSim

__all__ = ["SimService"]

_log = structlog.get_logger(__name__)
StatusRequest = m.SimStatusRequest | m.SimReset


class _NewestWins:
    """Thread-safe single slot: ``put`` overwrites, ``take`` empties."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._value: m.SimCommand | None = None
        self.superseded = 0

    def put(self, value: m.SimCommand) -> None:
        with self._lock:
            if self._value is not None:
                self.superseded += 1
            self._value = value

    def take(self) -> m.SimCommand | None:
        with self._lock:
            value, self._value = self._value, None
            return value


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
        self._bus: Bus | None = None

    # --- bus side (zenoh threads) ------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self._bus = bus
        bus.subscribe(bus.keys.sim_command, self._on_command)
        bus.serve(bus.keys.sim_status, self._on_status)

    def _on_command(self, command: m.SimCommand, _key: str) -> None:
        self._commands.put(command)

    def _on_status(self, request: m.SimStatusRequest | m.SimReset) -> m.SimStatus:
        if isinstance(request, m.SimReset):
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
            status, commands_malformed=malformed, sim_time_dropped_s=self.pacer.dropped_s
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
                # Status first: whoever saw a published state must find it in the status.
                self._refresh_status()
                if now >= next_publish:
                    bus.publish(bus.keys.sim_joint_state, sim.state())
                    next_publish += period_s
                    if next_publish < now:  # after a stall: keep the rate, skip the backlog
                        next_publish = now + period_s
                stop.wait(max(0.0, next_publish - self._clock()))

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
            stale = self._commands.take()
            _log.info(
                "sim.reset", position_rad=request.position_rad, dropped_command=stale is not None
            )
            with self._status_lock:
                self._status = status
            future.set_result(status)

    def _take_command(self, bus: Bus) -> None:
        command = self._commands.take()
        if command is None:
            return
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
        bus.publish(bus.keys.sim_executed, executed)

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
            watchdog_brakes=c.watchdog_brakes,
            dropped_s=round(self.pacer.dropped_s, 3),
        )
