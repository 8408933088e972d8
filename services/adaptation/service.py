"""The adaptation service: current plan + human predictions + joint state in, adapted plan out.

Keys (``kobo.common.keys``):

==============================  =====================  ===========================================
key                             type                   use
==============================  =====================  ===========================================
``adaptation_plan``             RobotTrajectory (sub)  plan to execute (newest wins): the
                                                       learned skill ``skill`` names
``robot_trajectory``            RobotTrajectory (sub)  the same from the skills service
``prediction_any``              HumanPrediction (sub)  newest per person; older than
                                                       ``prediction_max_age_s`` is stale
``wrist_any``                   WristPose (sub)        who streams (fail safe), their shoulder
``sim_joint_state``             JointState (sub)       newest wins: the robot's TCP (phase)
``plan_result``                 PlanResult             once per plan: done, failed,
                                                       superseded or stopped, with a reason
``adapted_trajectory``          AdaptedTrajectory      every replan: on each new prediction, and
                                                       at ``replan_rate_hz`` between them
                                                       (:mod:`.schedule`); after the command,
                                                       with its ``command_id`` and the plan's
                                                       predicted clearance, computed then
``sim_command``                 TaskTrajectory         every replan, first, ``stale_after_s`` set
                                                       so the sim brakes if this service dies or
                                                       stalls; a TaskTarget holds the goal at the
                                                       end
``adaptation_mode``             queryable              AdaptationModeRequest -> AdaptationStatus;
                                                       switches the mode at run time
==============================  =====================  ===========================================

Plans: a plan names a learned task-space skill (``RobotTrajectory.skill``), looked up in the
task library: the refill motions F->E and E->F learned from generated demonstrations
(``refill_seed``) and the skills of ``skill_library_path`` (a file of
:func:`kobo.common.promp.task.save_promps`, e.g. the learner's skill library). Its samples
are then only informative. A plan without a skill name is refused with a
``PlanResult`` (``unnamed_plans = "refuse"``, the default) or, with ``"fit"``, becomes a ProMP
fitted to its samples with the fixed weight spread ``plan_std_m`` (no learned variance; for
tools and tests that send raw paths). An unknown skill, a joint-space plan or bad samples end
as ``failed``; a newer plan ends the running one as ``superseded``; the service stopping
ends it as ``stopped``; reaching phase 1 is ``done``.

Phase: the robot's TCP from the joint states closes the loop (``Adapter.replan``'s
``observed_tcp_m``): the plan's phase may not run more than ``max_phase_lead_s`` ahead of the
robot's actual progress.

Fail safe (issue 11): while a person streams (a wrist sample within ``person_timeout_s``),
perception's liveliness token must be alive and its newest prediction of that person younger
than ``prediction_max_age_s``. Otherwise the robot is brought to rest by temporal scaling,
``AdaptedTrajectory.safety`` says why, and it moves on as soon as perception is back.

Clocks: a plan starts (phase 0) when it is received; predictions are used relative to
their own ``stamp_s`` and the wall time they were received at, so a producer on another
clock (a replayed recording) still lines up. Joint-space plans are refused (the adaptation
works in task space, thesis 3.3.1).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, replace

import numpy as np
import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.control import SimControl
from kobo.common.errors import KoboError
from kobo.common.messages import ADAPTATION_MODES, AdaptationMode
from kobo.common.promp.task import TaskProMP, load_promps
from kobo.scenarios.pickplace import LAYOUT
from kobo.scenarios.refill import learn_refill_promps
from kobo.services.adaptation.adapter import AdaptedPlan, Adapter, Prediction
from kobo.services.adaptation.config import AdaptationConfig
from kobo.services.adaptation.links import LinkModel, link_model
from kobo.services.adaptation.schedule import ArrivalClock, ReplanSchedule, next_replan_s

__all__ = ["AdaptationService", "TaskLibraryError", "load_task_library"]

_log = structlog.get_logger(__name__)


PERCEPTION = "perception"  # the service whose liveliness token the fail safe watches


class TaskLibraryError(KoboError, ValueError):
    """The task-space library file cannot be read."""


def load_task_library(path: str, refill_seed: int = 0) -> dict[str, TaskProMP]:
    """The learned task-space ProMPs by name: the refill motions, and the skills in ``path``.

    The refill motions F->E and E->F are learned from generated demonstrations
    (``refill_seed``); a library file (``save_promps``) adds its skills (a skill of the same
    name replaces the generated one).
    """
    learned = learn_refill_promps(LAYOUT, np.random.default_rng(refill_seed))
    library = {str(name): promp for name, promp in learned.items()}
    if not path:
        return library
    try:
        library.update(load_promps(path))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise TaskLibraryError(f"{path}: not a task-space library: {exc}") from exc
    return library


@dataclass(frozen=True)
class _Received:
    prediction: m.HumanPrediction
    wall_s: float


@dataclass
class _Active:
    """The plan being executed."""

    plan: m.RobotTrajectory
    adapter: Adapter
    skill: str
    first_command_s: float = 0.0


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
        self._wrist_seen: dict[str, float] = {}  # subject -> wall time of its last sample
        self._shoulders: dict[str, tuple[float, float, float]] = {}
        self._alive: set[str] = set()
        self._wake = threading.Event()
        self._prediction_clock = ArrivalClock()  # monotonic arrivals, guarded by _lock
        self._replan_time = ReplanSchedule()
        self._adapter: Adapter | None = None
        self._active: _Active | None = None
        self._plan_id = -1
        self.library = load_task_library(self.config.skill_library_path, self.config.refill_seed)
        self._links: dict[str, LinkModel] = {}
        self.results: list[m.PlanResult] = []  # published, newest last (tests, status)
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
        self._prime()  # before anything can arrive: the service is alive once it is warm
        self._bus = bus
        self._control = SimControl(bus)  # one voice commands the robot
        keys = bus.keys
        bus.subscribe(keys.adaptation_plan, self._on_plan)
        bus.subscribe(keys.robot_trajectory, self._on_skills_plan)
        bus.subscribe(keys.prediction_any, self._on_prediction)
        bus.subscribe(keys.wrist_any, self._on_wrist)
        bus.subscribe(keys.sim_joint_state, self._on_joint_state)
        bus.serve(keys.adaptation_mode, self._on_mode)
        bus.watch_alive(self._on_alive)

    def _prime(self) -> None:
        """One throwaway replan of a library skill beside a made-up person, before the first
        plan: a process's first link model and replan cost far more than later ones
        (MuJoCo's model, numpy's and scipy's first calls: 174 + 17 ms against 9 + 4 ms for
        the next plan), and they fell on the first person the robot met. The skill's link
        model is kept."""
        if not self.library:
            return
        name = min(self.library)
        promp = self.library[name]
        try:
            links = None
            if self._adapter_config.link_geometry:
                links = self._links[name] = link_model(promp)
            adapter = Adapter(promp, self._adapter_config, "spatial", 0.0, links=links)
            middle = promp.positions([0.5], promp.mean_w)[0]
            times_s = np.linspace(0.05, 1.0, 20)
            particles_m = middle + 0.05 * np.random.default_rng(0).normal(size=(50, 20, 3))
            adapter.replan(0.05, [Prediction(times_s, particles_m)])
        except Exception:  # a cold first replan is slow, not wrong: the service still starts
            _log.exception("adaptation.prime_failed", skill=name)

    def _on_alive(self, service: str, alive: bool) -> None:
        with self._lock:
            (self._alive.add if alive else self._alive.discard)(service)
        if service == PERCEPTION:
            _log.info("adaptation.perception", alive=alive)
            self._wake.set()

    def _on_wrist(self, pose: m.WristPose, _key: str) -> None:
        with self._lock:
            self._wrist_seen[pose.subject] = time.time()
            if pose.shoulder_m is not None:
                self._shoulders[pose.subject] = pose.shoulder_m

    def _on_skills_plan(self, plan: m.RobotTrajectory, key: str) -> None:
        """The skills service's plans: task-space ones are executed; joint-space ones are
        for the sim directly (counted, no PlanResult: they were not sent to us)."""
        if plan.space != "task":
            with self._lock:
                self.plans_rejected += 1
            return
        self._on_plan(plan, key)

    def _on_plan(self, plan: m.RobotTrajectory, key: str) -> None:
        if plan.space != "task":
            self._reject(plan, "joint-space plan (adaptation takes task-space plans)")
            return
        with self._lock:
            dropped, self._pending_plan = self._pending_plan, (plan, time.time())
            self.plans_received += 1
        if dropped is not None:  # every plan gets its one result, even one never started
            self._publish_result(dropped[0], "superseded", f"replaced by plan {plan.plan_id}")
        self._wake.set()

    def _on_prediction(self, prediction: m.HumanPrediction, key: str) -> None:
        with self._lock:
            self._predictions[prediction.subject or key] = _Received(prediction, time.time())
            self._prediction_clock.arrived(time.monotonic())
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
        """Replan on every new prediction (``replan_on_prediction``), else every period.

        The period counts from the last replan's start; a periodic replan that would still
        run when the next prediction is due waits for it (:mod:`.schedule`).
        """
        period = 1.0 / self.config.replan_rate_hz
        last = -float("inf")
        while not stop.is_set():
            self._take_plan()
            if self._adapter is None:
                # Idle: wake on the next plan (or stop) instead of polling.
                self._wake.wait(0.1)
                self._wake.clear()
                continue
            if self.config.replan_on_prediction:
                now = time.monotonic()
                with self._lock:
                    expected = self._prediction_clock.expected_s(now)
                due = next_replan_s(last, period, expected, self._replan_time.estimate_s)
                self._wake.wait(max(due - now, 0.0))
            else:
                stop.wait(max(last + period - time.monotonic(), 0.0))
            self._wake.clear()
            if stop.is_set():
                break
            self._take_plan()
            last = time.monotonic()
            try:
                self.step(time.time())
            except Exception:
                # A replan that raises must neither kill the service nor leave the robot
                # following a plan nobody checks: stop it now, try again next period.
                self.replan_failures += 1
                _log.exception("adaptation.replan_failed", failures=self.replan_failures)
                self._command(m.SimStop())
            self._replan_time.took(time.monotonic() - last)
        active = self._active
        if active is not None:
            self._publish_result(
                active.plan, "stopped", "adaptation service stopped", active.first_command_s
            )
            self._command(m.SimStop())

    def _publish_result(
        self, plan: m.RobotTrajectory, outcome: m.PlanOutcome, reason: str, started_s: float = 0.0
    ) -> None:
        now = time.time()
        result = m.PlanResult(
            plan_id=plan.plan_id,
            outcome=outcome,
            stamp_s=now,
            skill=plan.skill,
            reason=reason,
            duration_s=now - started_s if started_s > 0.0 else 0.0,
        )
        with self._lock:
            self.results.append(result)
            del self.results[:-100]
        _log.info("adaptation.plan_result", plan_id=plan.plan_id, outcome=outcome, reason=reason)
        if self._bus is not None:
            self._bus.publish(self._bus.keys.plan_result, result)

    def _reject(self, plan: m.RobotTrajectory, reason: str) -> None:
        with self._lock:
            self.plans_rejected += 1
        _log.warning("adaptation.plan_rejected", plan_id=plan.plan_id, reason=reason)
        self._publish_result(plan, "failed", reason)

    def _promp_for(self, plan: m.RobotTrajectory) -> tuple[TaskProMP, LinkModel | None]:
        """The ProMP to execute and its link model; ``ValueError`` says why there is none."""
        if plan.skill:
            promp = self.library.get(plan.skill)
            if promp is None:
                known = ", ".join(sorted(self.library)) or "none"
                raise ValueError(f"unknown skill {plan.skill!r} (known: {known})")
            links = self._links.get(plan.skill)
            if links is None and self._adapter_config.link_geometry:
                links = self._links[plan.skill] = link_model(promp)
            return promp, links
        if self.config.unnamed_plans == "refuse":
            raise ValueError("plan names no skill (RobotTrajectory.skill); unnamed plans refused")
        promp = TaskProMP.from_plan(
            f"plan-{plan.plan_id}",
            plan.times_s.to_numpy(),
            plan.positions.to_numpy(),
            n_basis=self.config.n_basis,
            std_m=self.config.plan_std_m,
        )
        links = link_model(promp) if self._adapter_config.link_geometry else None
        return promp, links

    def _take_plan(self) -> None:
        with self._lock:
            pending, self._pending_plan = self._pending_plan, None
        if pending is None:
            return
        plan, _received_s = pending
        try:
            promp, links = self._promp_for(plan)
        except ValueError as exc:
            self._reject(plan, str(exc))
            return
        # The motion starts now, not when the plan arrived: a first link model takes a while.
        adapter = Adapter(promp, self._adapter_config, self._mode, time.time(), links=links)
        previous = self._active
        if previous is not None:
            self._publish_result(
                previous.plan, "superseded", f"replaced by plan {plan.plan_id}",
                previous.first_command_s,
            )  # fmt: skip
        with self._lock:
            self._adapter = adapter
            self._active = _Active(plan, adapter, plan.skill)
            self._plan_id = plan.plan_id

    def _command(self, command: m.SimCommand) -> None:
        """Every command to the sim goes out here: take control, then command."""
        if self._bus is not None:
            self._control.take(wait=False)  # never block a replan's command on the sim
            self._bus.publish(self._bus.keys.sim_command, command)

    def safety_reason(self, now_s: float) -> str:
        """Why the robot must be stopped for safety now (``""``: it need not)."""
        with self._lock:
            present = sorted(
                s for s, t in self._wrist_seen.items() if now_s - t <= self.config.person_timeout_s
            )
            alive = PERCEPTION in self._alive
            ages = {s: now_s - r.wall_s for s, r in self._predictions.items() if s in present}
        if not present:
            return ""
        if not alive:
            return f"perception lost (no liveliness token) while {present[0]} streams"
        for subject in present:
            age = ages.get(subject)
            if age is None or age > self.config.perception_timeout_s:
                return f"perception lost: no prediction of {subject} for the last " + (
                    f"{self.config.perception_timeout_s:g} s"
                )
        return ""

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
                with self._lock:
                    shoulder = self._shoulders.get(p.subject)
                out.append(
                    Prediction(
                        times - p.stamp_s + r.wall_s,
                        p.particles_m.to_numpy(),
                        None if shoulder is None else np.asarray(shoulder, dtype=np.float64),
                    )
                )
            except ValueError as exc:
                _log.warning("adaptation.prediction_dropped", subject=p.subject, reason=str(exc))
        return out

    def step(self, now_s: float) -> AdaptedPlan | None:
        """One replan of the active motion at wall time ``now_s``; publishes the result."""
        adapter, active = self._adapter, self._active
        if adapter is None or active is None or self._bus is None:
            return None
        adapter.set_mode(self._mode)
        with self._lock:
            stamps = [r.prediction.stamp_s for r in self._predictions.values()]
            state = self._joint_state
        newest = max(stamps, default=0.0)
        tcp = None if state is None else np.asarray(state.ee_position_m, dtype=np.float64)
        q = None if state is None or len(state.position_rad) != 7 else state.position_rad
        plan = adapter.replan(
            now_s, self._current_predictions(now_s), observed_tcp_m=tcp,
            safety=self.safety_reason(now_s), observed_q_rad=q, diagnostics=False,
        )  # fmt: skip
        if active.first_command_s == 0.0:
            active.first_command_s = now_s
        self._command_id += 1
        keys = self._bus.keys
        times = m.NDArray.of(plan.times_s)
        positions = m.NDArray.of(plan.positions_m)
        self._command(
            m.TaskTrajectory(
                times_s=times,
                positions_m=positions,
                stale_after_s=self.config.stale_after_s,
                command_id=self._command_id,
            ),
        )
        # The plan is on its way to the robot: now the figure for people (a quarter of the
        # replan's time, which the command no longer waits for), once the command has left.
        if self.config.command_lead_s > 0.0:
            time.sleep(self.config.command_lead_s)
        plan = replace(plan, min_predicted_distance_m=adapter.predicted_distance_m())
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
                cpu_time_ms=plan.cpu_time_ms,
                command_id=self._command_id,
                feasible=plan.feasible,
                fallback=plan.fallback,
                plan_id=self._plan_id,
                prediction_stamp_s=newest,
                min_separation_m=plan.separation_m,
                protective_distance_m=plan.protective_distance_m,
                safety=plan.safety,
                reason=plan.reason,
            ),
        )
        if plan.done:
            # Hold the goal with a plain target: no watchdog deadline on a finished motion.
            end = plan.positions_m[-1]
            self._command_id += 1
            self._command(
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
                self._active = None
        if plan.done:
            self._publish_result(active.plan, "done", "", active.first_command_s)
        return plan

    def close(self) -> None:
        self._wake.set()
        if self._bus is not None:  # started: its control's worker
            self._control.close()

    def tracking_error_m(self) -> float:
        """Distance between the robot's TCP and the adapted plan's current point (nan: unknown)."""
        with self._lock:
            state, adapter = self._joint_state, self._adapter
        if state is None or adapter is None:
            return float("nan")
        return float(np.linalg.norm(np.asarray(state.ee_position_m) - adapter.current_position()))
