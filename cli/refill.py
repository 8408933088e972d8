"""The robot's task in the shared workspace of thesis fig. 3.5, as a bus client.

The robot refills the shared box E from its supply F, over and over
(:class:`kobo.scenarios.refill.RefillTask`): it sends the mean of the learned refill ProMP
(F->E, then E->F) as a task-space :class:`RobotTrajectory` to the adaptation service
(``adaptation/plan``), which deforms or retimes it around the predicted person and streams
it to the sim. The next plan goes out once the adaptation service reports
(``adaptation/mode`` status) that the previous one is finished.

This is task sequencing glue for ``kobo demo``, not an algorithm.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import structlog

from kobo.common.bus import Bus, BusError
from kobo.common.messages import AdaptationModeRequest, AdaptationStatus, NDArray, RobotTrajectory
from kobo.scenarios.pickplace import LAYOUT
from kobo.scenarios.refill import Leg, RefillTask, learn_refill_promps

__all__ = ["RefillDriver"]

_log = structlog.get_logger(__name__)


class RefillDriver:
    """Sends refill plans F->E, E->F, ... until stopped; counts what it sent."""

    def __init__(
        self, bus: Bus, seed: int, samples: int = 60, poll_s: float = 0.1, grasp_s: float = 0.0
    ) -> None:
        self._bus = bus
        self._promps = learn_refill_promps(LAYOUT, np.random.default_rng(seed))
        self._task = RefillTask(grasp_s=grasp_s)
        self._samples = samples
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="refill-driver", daemon=True)
        self.plans_sent = 0

    @property
    def plans_finished(self) -> int:
        return self._task.motions

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _plan(self, leg: Leg, plan_id: int) -> RobotTrajectory:
        promp = self._promps[leg]
        phases = np.linspace(0.0, 1.0, self._samples)
        return RobotTrajectory(
            source="refill",
            space="task",
            times_s=NDArray.of(phases * promp.duration_s),
            positions=NDArray.of(promp.positions(phases)),
            stamp_s=time.time(),
            plan_id=plan_id,
        )

    def _status(self) -> AdaptationStatus | None:
        try:
            return self._bus.query(
                self._bus.keys.adaptation_mode, AdaptationModeRequest(), timeout_s=1.0
            )
        except BusError as exc:
            _log.warning("refill.status_failed", error=str(exc))
            return None

    def _run(self) -> None:
        task = self._task
        plan_id = 1000
        while not self._stop.is_set():
            plan_id += 1
            self._bus.publish(self._bus.keys.adaptation_plan, self._plan(task.leg, plan_id))
            self.plans_sent += 1
            started = False
            while not self._stop.wait(self._poll_s):
                status = self._status()
                if status is None:
                    continue
                if status.active_plan_id == plan_id:
                    started = True
                elif started:  # finished (or replaced)
                    task.finish_motion(time.monotonic())
                    break
            while not self._stop.is_set() and not task.poll(time.monotonic()):
                self._stop.wait(self._poll_s)
