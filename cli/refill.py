"""The robot's task in the shared workspace of thesis fig. 3.5, as a bus client.

The robot refills the shared box E from its supply F, over and over
(:class:`kobo.scenarios.refill.RefillTask`): it asks the adaptation service
(``adaptation/plan``) for the learned refill skill by name (``RobotTrajectory.skill``: F->E,
then E->F; the samples are the skill's mean, for viewers), which deforms or retimes it around
the predicted person and streams it to the sim. The next plan goes out once the adaptation
service reports the previous one's :class:`~kobo.common.messages.PlanResult`
(``adaptation/result``): ``done`` moves the task on; any other outcome retries the same leg.

This is task sequencing glue for ``kobo demo``, not an algorithm.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import structlog

from kobo.common.bus import Bus
from kobo.common.messages import NDArray, PlanResult, RobotTrajectory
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
        self._results: dict[int, PlanResult] = {}
        self._result = threading.Condition()
        self.plans_sent = 0
        self.plans_failed = 0
        self.result_timeout_s = 120.0  # a plan without a result by then is sent again

    @property
    def plans_finished(self) -> int:
        return self._task.motions

    def start(self) -> None:
        self._bus.subscribe(self._bus.keys.plan_result, self._on_result)
        self._thread.start()

    def _on_result(self, result: PlanResult, _key: str) -> None:
        with self._result:
            self._results[result.plan_id] = result
            self._result.notify_all()

    def stop(self) -> None:
        self._stop.set()
        with self._result:
            self._result.notify_all()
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
            skill=leg,
        )

    def _wait_result(self, plan_id: int) -> PlanResult | None:
        deadline = time.monotonic() + self.result_timeout_s
        with self._result:
            while not self._stop.is_set():
                result = self._results.pop(plan_id, None)
                if result is not None:
                    return result
                remaining = deadline - time.monotonic()
                if remaining <= 0.0:
                    return None
                self._result.wait(min(remaining, 0.5))
        return None

    def _run(self) -> None:
        task = self._task
        plan_id = 1000
        while not self._stop.is_set():
            plan_id += 1
            self._bus.publish(self._bus.keys.adaptation_plan, self._plan(task.leg, plan_id))
            self.plans_sent += 1
            result = self._wait_result(plan_id)
            if result is None or result.outcome != "done":
                if result is not None:
                    self.plans_failed += 1
                _log.warning(
                    "refill.plan_not_done", plan_id=plan_id, leg=task.leg,
                    outcome=None if result is None else result.outcome,
                    reason=None if result is None else result.reason,
                )  # fmt: skip
                self._stop.wait(self._poll_s)
                continue
            task.finish_motion(time.monotonic())
            while not self._stop.is_set() and not task.poll(time.monotonic()):
                self._stop.wait(self._poll_s)
