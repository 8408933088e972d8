"""The adaptation service: current plan + human predictions + joint state in, adapted plan out.

Keys (``kobo.common.keys``):

==============================  =====================  ===========================================
key                             type                   use
==============================  =====================  ===========================================
``adaptation_plan``             RobotTrajectory (sub)  task-space plan to execute (newest wins)
``robot_trajectory``            RobotTrajectory (sub)  the same from the skills service
``prediction_any``              HumanPrediction (sub)  newest per person; older than
                                                       ``prediction_max_age_s`` is ignored
``sim_joint_state``             JointState (sub)       newest wins: the robot's TCP, for status
``adapted_trajectory``          AdaptedTrajectory      every replan: on each new prediction and
                                                       at least at ``replan_rate_hz``
``sim_command``                 TaskTrajectory         every replan, ``stale_after_s`` set so the
                                                       sim brakes if this service dies or stalls;
                                                       a TaskTarget holds the goal at the end
``adaptation_mode``             queryable              AdaptationModeRequest -> AdaptationStatus;
                                                       switches the mode at run time
==============================  =====================  ===========================================

Clocks: a plan starts (phase 0) when it is received; predictions are used relative to
their own ``stamp_s`` and the wall time they were received at, so a producer on another
clock (a replayed recording) still lines up. Joint-space plans are counted and dropped
(the adaptation works in task space, thesis 3.3.1).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.control import SimControl
from kobo.common.messages import ADAPTATION_MODES, AdaptationMode
from kobo.common.promp.task import TaskProMP
from kobo.services.adaptation.adapter import AdaptedPlan, Adapter, Prediction
from kobo.services.adaptation.config import AdaptationConfig

__all__ = ["AdaptationService"]

_log = structlog.get_logger(__name__)


@dataclass(frozen=True)
class _Received:
    prediction: m.HumanPrediction
    wall_s: float


class AdaptationService:
    """Adapts the current task-space plan to predicted people (see the module docstring)."""

    name = "adaptation"

    def __init__(self, config: AdaptationConfig | None = None) -> None:
        self.config = config or AdaptationConfig()
        self._adapter_config = self.config.adapter
        self._lock = threading.Lock()
        self._mode: AdaptationMode = self.config.mode
        self._pending_plan: tuple[m.RobotTrajectory, float] | None = None
        self._predictions: dict[str, _Received] = {}
        self._joint_state: m.JointState | None = None
        self._wake = threading.Event()
        self._adapter: Adapter | None = None
        self._plan_id = -1
        self._command_id = 0
        self.plans_received = 0
        self.plans_rejected = 0
        self.replans = 0
        self.infeasible_replans = 0
        self.replan_failures = 0  # replans that raised: the robot is stopped, the service lives
        self.last_plan: AdaptedPlan | None = None
        self._bus: Bus | None = None

    # --- wiring ------------------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self._bus = bus
        self._control = SimControl(bus)  # one voice commands the robot
        keys = bus.keys
        bus.subscribe(keys.adaptation_plan, self._on_plan)
        bus.subscribe(keys.robot_trajectory, self._on_plan)
        bus.subscribe(keys.prediction_any, self._on_prediction)
        bus.subscribe(keys.sim_joint_state, self._on_joint_state)
        bus.serve(keys.adaptation_mode, self._on_mode)

    def _on_plan(self, plan: m.RobotTrajectory, key: str) -> None:
        if plan.space != "task":
            with self._lock:
                self.plans_rejected += 1
            _log.warning("adaptation.plan_rejected", key=key, reason="joint-space plan")
            return
        with self._lock:
            self._pending_plan = (plan, time.time())
            self.plans_received += 1
        self._wake.set()

    def _on_prediction(self, prediction: m.HumanPrediction, key: str) -> None:
        with self._lock:
            self._predictions[prediction.subject or key] = _Received(prediction, time.time())
        if self.config.replan_on_prediction:
            self._wake.set()

    def _on_joint_state(self, state: m.JointState, _key: str) -> None:
        with self._lock:
            self._joint_state = state

    def _on_mode(self, request: m.AdaptationModeRequest) -> m.AdaptationStatus:
        if request.mode is not None:
            self.set_mode(request.mode)
        return self.status()

    # --- control -----------------------------------------------------------------------
    def set_mode(self, mode: AdaptationMode) -> None:
        if mode not in ADAPTATION_MODES:
            raise ValueError(
                f"unknown adaptation mode {mode!r}; expected one of {ADAPTATION_MODES}"
            )
        with self._lock:
            self._mode = mode
        _log.info("adaptation.mode", mode=mode)

    @property
    def mode(self) -> AdaptationMode:
        return self._mode

    def status(self) -> m.AdaptationStatus:
        with self._lock:
            adapter, last = self._adapter, self.last_plan
            return m.AdaptationStatus(
                mode=self._mode,
                plans_received=self.plans_received,
                replans=self.replans,
                infeasible_replans=self.infeasible_replans,
                active_plan_id=self._plan_id if adapter is not None else -1,
                phase=adapter.phase if adapter is not None else 0.0,
                last_solve_time_ms=last.solve_time_ms if last is not None else 0.0,
            )

    # --- main loop ---------------------------------------------------------------------
    def run(self, stop: threading.Event) -> None:
        """Replan on every new prediction (``replan_on_prediction``), at least every period."""
        period = 1.0 / self.config.replan_rate_hz
        last = -float("inf")
        while not stop.is_set():
            self._take_plan()
            if self._adapter is None:
                # Idle: wake on the next plan (or stop) instead of polling.
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            timeout = max(last + period - time.monotonic(), 0.0)
            if self.config.replan_on_prediction:
                self._wake.wait(timeout)
            else:
                stop.wait(timeout)
            self._wake.clear()
            if stop.is_set():
                break
            self._take_plan()
            try:
                self.step(time.time())
            except Exception:
                # A replan that raises must neither kill the service nor leave the robot
                # following a plan nobody checks: stop it now, try again next period.
                self.replan_failures += 1
                _log.exception("adaptation.replan_failed", failures=self.replan_failures)
                if self._bus is not None:
                    self._bus.publish(self._bus.keys.sim_command, m.SimStop())
            last = time.monotonic()

    def _take_plan(self) -> None:
        with self._lock:
            pending, self._pending_plan = self._pending_plan, None
        if pending is None:
            return
        plan, received_s = pending
        try:
            times = plan.times_s.to_numpy()
            positions = plan.positions.to_numpy()
            promp = TaskProMP.from_plan(
                f"plan-{plan.plan_id}",
                times,
                positions,
                n_basis=self.config.n_basis,
                std_m=self.config.plan_std_m,
            )
        except ValueError as exc:
            with self._lock:
                self.plans_rejected += 1
            _log.warning("adaptation.plan_rejected", plan_id=plan.plan_id, reason=str(exc))
            return
        adapter = Adapter(promp, self._adapter_config, self._mode, received_s)
        with self._lock:
            self._adapter = adapter
            self._plan_id = plan.plan_id

    def _current_predictions(self, now_s: float) -> list[Prediction]:
        with self._lock:
            received = list(self._predictions.values())
        out = []
        for r in received:
            age = now_s - r.wall_s
            if age > self.config.prediction_max_age_s:
                continue
            p = r.prediction
            try:
                times = p.times_s.to_numpy()
                # Re-base onto our clock: the stamp is "when it was received".
                out.append(Prediction(times - p.stamp_s + r.wall_s, p.particles_m.to_numpy()))
            except ValueError as exc:
                _log.warning("adaptation.prediction_dropped", subject=p.subject, reason=str(exc))
        return out

    def step(self, now_s: float) -> AdaptedPlan | None:
        """One replan of the active motion at wall time ``now_s``; publishes the result."""
        adapter = self._adapter
        if adapter is None or self._bus is None:
            return None
        adapter.set_mode(self._mode)
        with self._lock:
            stamps = [r.prediction.stamp_s for r in self._predictions.values()]
        newest = max(stamps, default=0.0)
        plan = adapter.replan(now_s, self._current_predictions(now_s))
        self._command_id += 1
        self._control.take()
        keys = self._bus.keys
        times = m.NDArray.of(plan.times_s)
        positions = m.NDArray.of(plan.positions_m)
        self._bus.publish(
            keys.sim_command,
            m.TaskTrajectory(
                times_s=times,
                positions_m=positions,
                stale_after_s=self.config.stale_after_s,
                command_id=self._command_id,
            ),
        )
        self._bus.publish(
            keys.adapted_trajectory,
            m.AdaptedTrajectory(
                stamp_s=now_s,
                mode=adapter.mode,
                times_s=times,
                positions_m=positions,
                phase=plan.phase,
                phase_velocity=plan.phase_velocity,
                min_predicted_distance_m=plan.min_predicted_distance_m,
                solve_time_ms=plan.solve_time_ms,
                feasible=plan.feasible,
                fallback=plan.fallback,
                plan_id=self._plan_id,
                prediction_stamp_s=newest,
            ),
        )
        if plan.done:
            # Hold the goal with a plain target: no watchdog deadline on a finished motion.
            end = plan.positions_m[-1]
            self._command_id += 1
            self._bus.publish(
                keys.sim_command,
                m.TaskTarget(
                    position_m=(float(end[0]), float(end[1]), float(end[2])),
                    command_id=self._command_id,
                ),
            )
        with self._lock:
            self.replans += 1
            self.infeasible_replans += int(not plan.feasible)
            self.last_plan = plan
            if plan.done:
                self._adapter = None
        return plan

    def close(self) -> None:
        self._wake.set()

    def tracking_error_m(self) -> float:
        """Distance between the robot's TCP and the adapted plan's current point (nan: unknown)."""
        with self._lock:
            state, adapter = self._joint_state, self._adapter
        if state is None or adapter is None:
            return float("nan")
        return float(np.linalg.norm(np.asarray(state.ee_position_m) - adapter.current_position()))
