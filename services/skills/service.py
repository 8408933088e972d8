"""The skills service: learns the library from demonstrations, recognises motions live.

Wiring only (the math lives in the pure modules beside this file):

- Demonstrations, on ``keys.demonstrations`` (acknowledged on ``keys.demonstration_ack``) or
  through the ``keys.skills_teach`` queryable (the reply is the acknowledgement): checked
  on receipt (format, finite values, the library's columns), appended to the write-ahead
  log and fsynced, and only then acknowledged (``DemonstrationAck.accepted``, with the log
  sequence number) and queued. The run loop learns them in log order (Algorithm 1) and
  saves the library atomically with the last sequence it includes. A refused
  demonstration is counted, acknowledged with the one-line reason, and never logged.
- ``keys.skills_library`` queryable: ``LibraryRequest`` -> ``LibrarySummary``.
- ``keys.wrist_any`` -> per-subject :class:`~kobo.services.skills.segment.MotionSegmenter`;
  while a motion unfolds, ``SkillActivation`` on ``keys.activation(subject)`` ("observing"
  first, then "skill"/"unknown" every ``decide_every_samples`` samples, "done" at the end).
  Once a skill is recognised, the conditioned robot response (eq. 2.14, joint space) goes
  out on ``keys.robot_trajectory`` (and, with ``command_sim``, the rest of it from the
  current phase as a ``JointTrajectory`` on ``keys.sim_command``) as revision 0 of a new
  plan. As the observation grows it is re-conditioned at every decision, and a new
  revision of the same plan is published when the conditioned goal or the estimated
  duration moved materially (``replan_goal_rad``, ``replan_duration_fraction``), at most at
  ``replan_rate_hz`` on the mocap clock (the decision at the motion's end, on the whole
  motion, is never held back); a new skill starts a new plan. The sim blends every
  revision from its current reference state (ruckig), so position, velocity and
  acceleration stay continuous.
- A motion that ends "unknown" gets a ``DemonstrationRequest`` on
  ``keys.demo_request(subject)``: "I don't know this one -- show me" (thesis 2.2.3).

On start the library file is loaded. A file that cannot be read (truncated, corrupt, an
older format) is reported in one line naming it, moved aside (never overwritten) and the
library is rebuilt from the log. Log records newer than the file's last sequence (a crash
between log and save) are learned again; with an empty library the CSVs of ``learn_dir``
are logged and learned.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import structlog
from threadpoolctl import threadpool_limits

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.control import SimControl
from kobo.common.formats import (
    Demonstration,
    FormatError,
    find_calibrations,
    from_message,
    read_calibration,
    read_dataset,
    to_message,
)
from kobo.common.keys import subject_of
from kobo.common.persist import RecordLog, move_aside
from kobo.services.skills.config import SkillsConfig
from kobo.services.skills.decision import Decision
from kobo.services.skills.library import LibraryError, SkillLibrary
from kobo.services.skills.normalize import Workspace
from kobo.services.skills.segment import MotionSegmenter

__all__ = ["SkillsService"]

_log = structlog.get_logger(__name__)


@dataclass
class _Plan:
    """The robot response to one motion: its id, revision and what it was conditioned to."""

    plan_id: int
    skill: int
    revision: int
    goal_rad: np.ndarray  # (Dr,) last sample of the published response
    duration_s: float
    published_stamp_s: float  # mocap clock


@dataclass
class _Motion:
    segmenter: MotionSegmenter
    samples_since_decision: int = 0
    plan: _Plan | None = None
    last_decision: Decision | None = None


class SkillsService:
    name = "skills"

    def __init__(self, config: SkillsConfig) -> None:
        self.config = config
        self.library = SkillLibrary(config.library)
        self.rejected = 0  # refused demonstrations (decoded, but unusable)
        self.revisions = 0  # re-conditioned revisions published (beyond revision 0)
        self._lock = threading.Lock()  # library: learner vs. queryable
        self._intake = threading.Lock()  # check + log + queue of a received demonstration
        # ~20 s at 150 Hz: deep enough for a stall, shallow enough that decisions are
        # never made on minutes-old motion (the newest samples are dropped when full).
        self._wrist: queue.Queue[m.WristPose] = queue.Queue(maxsize=3000)
        self._pending: queue.Queue[tuple[int, Demonstration]] = queue.Queue()
        self._columns: tuple[tuple[str, ...], tuple[str, ...]] | None = None
        self._subjects: dict[str, _Motion] = {}
        self._plan_id = 0
        self._command_id = 0
        self._bus: Bus | None = None
        self._log_file: RecordLog | None = None

    # --- lifecycle ---------------------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self._bus = bus
        self._control = SimControl(bus)  # one voice commands the robot
        with threadpool_limits(1):  # the replay learns like the run loop: one BLAS thread
            self._load()
        bus.subscribe(bus.keys.demonstrations, self._on_demonstration)
        bus.serve(bus.keys.skills_teach, self._receive)
        bus.subscribe(bus.keys.wrist_any, self._on_wrist)
        bus.serve(bus.keys.skills_library, self._summary)

    def run(self, stop: threading.Event) -> None:
        with threadpool_limits(1):  # small matrices: one BLAS thread (DESIGN.md)
            while not stop.is_set():
                try:
                    seq, demo = self._pending.get_nowait()
                except queue.Empty:
                    pass
                else:
                    self._learn(demo, seq)
                    continue
                try:
                    pose = self._wrist.get(timeout=0.02)
                except queue.Empty:
                    continue
                self._on_pose(pose)

    def close(self) -> None:
        return None

    # --- state -------------------------------------------------------------------------------
    @property
    def library_path(self) -> Path:
        return Path(self.config.library_path)

    @property
    def log(self) -> RecordLog:
        if self._log_file is None:
            self._log_file = RecordLog(self.config.demo_log_path)
        return self._log_file

    def _workspaces(self) -> dict[str, Workspace]:
        out: dict[str, Workspace] = {}
        if self.config.default_workspace_lower_m:
            out[""] = Workspace(
                self.config.default_workspace_lower_m, self.config.default_workspace_upper_m
            )
        if self.config.calibration_dir:
            for directory, path in find_calibrations(self.config.calibration_dir).items():
                try:
                    _, points = read_calibration(path)
                    out[directory.name] = Workspace.from_recording(
                        points, z_range_fraction=self.config.library.z_range_fraction
                    )
                except (FormatError, ValueError) as exc:  # one bad file: skip that person
                    _log.error("skills.calibration_unusable", file=str(path), error=str(exc))
        return out

    def _load_file(self) -> SkillLibrary | None:
        path = self.library_path
        if not path.exists():
            return None
        try:
            return SkillLibrary.load(path)
        except LibraryError as exc:
            # Never crash-loop on a damaged file, never overwrite it: keep it as evidence
            # and rebuild from the write-ahead log, which holds every demonstration.
            aside = move_aside(path)
            _log.error(
                "skills.library_unreadable", file=str(path), error=str(exc), moved_to=str(aside)
            )
            return None

    def _load(self) -> None:
        workspaces = self._workspaces()
        loaded = self._load_file()
        if loaded is not None:
            self.library = loaded
        for subject, ws in workspaces.items():
            self.library.workspaces.setdefault(subject, ws)
        scan = self.log.scan()
        if scan.damaged:
            _log.error(
                "skills.log_damaged",
                file=self.config.demo_log_path,
                stretches=scan.damaged,
                bytes=scan.damaged_bytes,
                records=len(scan.records),
            )
        replayed = 0
        for seq, record in scan.records:
            if seq <= self.library.log_sequence:
                continue
            replayed += 1
            try:
                demo = from_message(m.decode(record, m.Demonstration))
                self._check(demo)
            except (ValueError, msgspec.DecodeError) as exc:
                self.rejected += 1
                self.library.log_sequence = seq  # consumed: a replay starts after it
                _log.warning("skills.replay_rejected", sequence=seq, error=str(exc))
                continue
            self._learn(demo, seq, save=False)
        if replayed or loaded is None:
            self._save()
        if self.library.demonstrations == 0 and self.config.learn_dir:
            for demo in read_dataset(self.config.learn_dir):
                ack = self._receive_demo(demo)
                if not ack.accepted:
                    _log.warning("skills.learn_dir_rejected", demo=demo.demo_id, error=ack.error)
            while not self._pending.empty():
                seq, demo = self._pending.get_nowait()
                self._learn(demo, seq)
        _log.info(
            "skills.loaded",
            components=self.library.components,
            demonstrations=self.library.demonstrations,
            replayed=replayed,
        )

    def _save(self) -> None:
        with self._lock:
            self.library.save(self.library_path)

    # --- demonstrations ------------------------------------------------------------------
    def _check(self, demo: Demonstration) -> None:
        """Raise ValueError (one line) unless ``demo`` fits the library."""
        columns = (demo.human_columns, demo.robot_columns)
        known = self._columns
        if known is None and self.library.human_columns:
            known = (self.library.human_columns, self.library.robot_columns)
        if known is not None and columns != known:
            raise LibraryError(
                f"{demo.demo_id}: columns h_{columns[0]} r_{columns[1]} do not match the "
                f"library's h_{known[0]} r_{known[1]}"
            )
        if self.library.workspace_for(demo.subject) is None:
            raise LibraryError(f"{demo.demo_id}: no workspace for subject {demo.subject!r}")
        self._columns = columns

    def _receive_demo(self, demo: Demonstration) -> m.DemonstrationAck:
        with self._intake:
            try:
                self._check(demo)
            except ValueError as exc:
                return self._refuse(demo.demo_id, str(exc))
            if self._pending.qsize() >= self.config.max_pending_demonstrations:
                return self._refuse(demo.demo_id, "busy: too many demonstrations not yet learned")
            seq = self.log.append(m.encode(to_message(demo)))  # durable before the ack
            self._pending.put((seq, demo))
        return m.DemonstrationAck(demo_id=demo.demo_id, accepted=True, sequence=seq)

    def _refuse(self, demo_id: str, error: str) -> m.DemonstrationAck:
        self.rejected += 1
        _log.warning("skills.demo_rejected", demo=demo_id, error=error)
        # Bounded like every message field (common/limits.py: Text is <= 4096 characters).
        return m.DemonstrationAck(demo_id=demo_id[:4096], accepted=False, error=error[:4096])

    def _receive(self, msg: m.Demonstration) -> m.DemonstrationAck:
        """Check, log durably, queue; the acknowledgement (queryable reply and topic)."""
        try:
            demo = from_message(msg)
        except ValueError as exc:  # FormatError: robot without columns, NaN, shapes ...
            ack = self._refuse(msg.demo_id, str(exc))
        else:
            ack = self._receive_demo(demo)
        if self._bus is not None:
            self._bus.publish(self._bus.keys.demonstration_ack, ack)
        return ack

    def _on_demonstration(self, msg: m.Demonstration, _key: str) -> None:
        self._receive(msg)

    def _learn(self, demo: Demonstration, seq: int, save: bool = True) -> None:
        with self._lock:
            # The record is consumed whether or not it can be learned, so that a replay
            # after a crash starts exactly after the last saved record.
            self.library.log_sequence = max(self.library.log_sequence, seq)
            try:
                result = self.library.learn(demo)
            except ValueError as exc:  # numerical failures: never take the service down
                self.rejected += 1
                _log.warning("skills.learn_failed", demo=demo.demo_id, error=str(exc))
                result = None
            if save:
                self.library.save(self.library_path)
        if result is not None:
            _log.info(
                "skills.learned",
                demo=demo.demo_id,
                sequence=seq,
                kind=result.kind,
                component=result.component_id,
                merged=list(result.merged),
                removed=list(result.removed),
                components=self.library.components,
            )

    def _summary(self, _request: m.LibraryRequest) -> m.LibrarySummary:
        with self._lock:
            mix = self.library.mixture
            comps = [] if mix is None else mix.components
            return m.LibrarySummary(
                components=len(comps),
                demonstrations=self.library.demonstrations,
                supports=tuple(c.support for c in comps),
                ages=tuple(c.age for c in comps),
                path=str(self.library_path),
            )

    # --- recognition ---------------------------------------------------------------------
    def _on_wrist(self, pose: m.WristPose, key: str) -> None:
        # The subject is the key's chunk (a valid one by construction); the payload's
        # field may be empty or hold characters that no per-subject key accepts, and
        # building the activation key from it would raise in the run loop.
        subject = subject_of(key)
        if pose.subject != subject:
            pose = msgspec.structs.replace(pose, subject=subject)
        if self.config.subjects and subject not in self.config.subjects:
            return
        # Newest-wins would reorder a motion; dropping under overload is safer.
        with contextlib.suppress(queue.Full):
            self._wrist.put_nowait(pose)

    def _motion(self, subject: str) -> _Motion:
        state = self._subjects.get(subject)
        if state is None:
            c = self.config
            state = _Motion(
                MotionSegmenter(
                    c.motion_start_speed_m_s,
                    c.motion_stop_speed_m_s,
                    c.stop_hold_s,
                    c.speed_window_s,
                    c.min_motion_s,
                    rest_speed_m_s=c.motion_rest_speed_m_s,
                    lookback_s=c.motion_lookback_s,
                    rest_hold_s=c.motion_rest_hold_s,
                )
            )
            self._subjects[subject] = state
        return state

    def _on_pose(self, pose: m.WristPose) -> None:
        state = self._motion(pose.subject)
        event = state.segmenter.push(pose.stamp_s, pose.position_m)
        if event is None or self._bus is None:
            return
        bus = self._bus
        if self.library.components == 0:  # nothing known yet: every motion is new
            if event.kind == "end":
                empty = Decision(
                    "unknown", -1, np.zeros(0), np.zeros(0), np.zeros(0), np.inf, 0.0, 0, ()
                )
                self._request_demonstration(pose.subject, empty, event.times_s, pose.stamp_s)
            return
        key = bus.keys.activation(pose.subject)
        if event.kind == "start":
            state.samples_since_decision = 0
            state.plan = None
            state.last_decision = None
            bus.publish(
                key,
                m.SkillActivation(
                    subject=pose.subject,
                    stamp_s=pose.stamp_s,
                    state="observing",
                    observed_samples=1,
                ),
            )
            return
        elapsed = float(event.times_s[-1] - event.times_s[0])
        state.samples_since_decision += 1
        due = state.samples_since_decision >= self.config.decide_every_samples
        if event.kind == "update" and (not due or elapsed < self.config.min_observed_s):
            return
        state.samples_since_decision = 0
        human = event.positions_m[:, : self.library.n_human]
        try:
            with self._lock:
                # At the end the whole motion has been seen: its phase end is 1.
                decision = self.library.decide(
                    event.times_s, human, pose.subject, complete=event.kind == "end"
                )
        except ValueError as exc:  # e.g. a stream whose dimension does not fit the library
            _log.warning("skills.decide_failed", subject=pose.subject, error=str(exc))
            return
        state.last_decision = decision
        responsibilities = m.NDArray.of(decision.responsibilities)
        activation_state = "done" if event.kind == "end" else decision.state
        bus.publish(
            key,
            m.SkillActivation(
                subject=pose.subject,
                stamp_s=pose.stamp_s,
                state=activation_state,
                skill_id=decision.component_id,
                responsibilities=responsibilities,
                phase=decision.phase_end,
                observed_samples=int(event.times_s.size),
            ),  # ~10 Hz; consumers act on state changes, which must not drop
        )
        if decision.state == "skill":
            self._respond(
                pose.subject, state, decision, event.times_s, pose.stamp_s, event.kind == "end"
            )
        elif event.kind == "end":
            self._request_demonstration(pose.subject, decision, event.times_s, pose.stamp_s)

    def _respond(
        self,
        subject: str,
        state: _Motion,
        d: Decision,
        times_s: np.ndarray,
        stamp_s: float,
        final: bool = False,
    ) -> None:
        """Revision 0 of a new plan, or a new revision when the response moved materially
        (``final``: the motion ended; its revision is not held back by the rate limit)."""
        if d.robot_trajectory is None:
            return
        goal = d.robot_trajectory[-1]
        plan = state.plan
        if plan is None or plan.skill != d.component_id:
            self._plan_id += 1
            state.plan = _Plan(self._plan_id, d.component_id, 0, goal, d.duration_s, stamp_s)
        else:
            cfg = self.config
            moved = float(np.max(np.abs(goal - plan.goal_rad))) > cfg.replan_goal_rad or abs(
                d.duration_s - plan.duration_s
            ) > cfg.replan_duration_fraction * max(plan.duration_s, 1e-6)
            too_soon = stamp_s - plan.published_stamp_s < 1.0 / cfg.replan_rate_hz
            if not moved or (too_soon and not final):
                return
            state.plan = _Plan(
                plan.plan_id, plan.skill, plan.revision + 1, goal, d.duration_s, stamp_s
            )
            self.revisions += 1
        # The response is timed from the motion's estimated onset, which may lie before
        # the first sample the segmenter kept (a slow start is seen late).
        self._publish_robot(subject, d, state.plan, float(times_s[0]) + d.onset_s, stamp_s)

    def _publish_robot(
        self, subject: str, d: Decision, plan: _Plan, start_s: float, now_s: float
    ) -> None:
        if d.robot_trajectory is None or d.trajectory_phase is None or self._bus is None:
            return
        bus = self._bus
        duration = max(d.duration_s, 1e-3)
        times = d.trajectory_phase * duration
        bus.publish(
            bus.keys.robot_trajectory,
            m.RobotTrajectory(
                source="skills",
                space="joint",
                times_s=m.NDArray.of(times),
                positions=m.NDArray.of(d.robot_trajectory),
                stamp_s=start_s,
                skill_id=d.component_id,
                subject=subject,
                plan_id=plan.plan_id,
                revision=plan.revision,
            ),
        )
        if self.config.command_sim:
            self._control.take()
            # The rest of the response from where the motion is now (times from
            # reception): it starts at the response's state now, interpolated, and the
            # sim's ruckig blends into it from its own current state.
            z_now = min((now_s - start_s) / duration, 1.0)
            q_now = np.array(
                [
                    np.interp(z_now, d.trajectory_phase, d.robot_trajectory[:, j])
                    for j in range(d.robot_trajectory.shape[1])
                ]
            )
            keep = d.trajectory_phase > z_now
            rest_t = np.concatenate([[0.0], times[keep] - z_now * duration])
            rest_q = np.vstack([q_now[None], d.robot_trajectory[keep]])
            if rest_t.size < 2:  # the motion is over: hold the final configuration
                rest_t, rest_q = np.array([0.0, 0.1]), np.vstack([q_now, q_now])
            self._command_id += 1
            bus.publish(
                bus.keys.sim_command,
                m.JointTrajectory(
                    times_s=m.NDArray.of(rest_t),
                    positions_rad=m.NDArray.of(rest_q),
                    stale_after_s=self.config.trajectory_stale_after_s,
                    command_id=self._command_id,
                    plan_id=plan.plan_id,
                    revision=plan.revision,
                ),
            )
        _log.info(
            "skills.response",
            subject=subject,
            skill=d.component_id,
            plan=plan.plan_id,
            revision=plan.revision,
            phase=round(d.phase_end, 3),
            duration=round(d.duration_s, 3),
            stamp=round(time.time(), 3),
        )

    def _request_demonstration(
        self, subject: str, d: Decision, times_s: np.ndarray, stamp_s: float
    ) -> None:
        """A motion ended unknown: "I don't know this one -- show me" (thesis 2.2.3)."""
        if self._bus is None:
            return
        # How far outside each component the motion lies, in units of the threshold.
        novelty = d.mahalanobis_sq / d.threshold if np.isfinite(d.threshold) else d.mahalanobis_sq
        self._bus.publish(
            self._bus.keys.demo_request(subject),
            m.DemonstrationRequest(
                subject=subject,
                stamp_s=stamp_s,
                motion_start_s=float(times_s[0]),
                motion_end_s=float(times_s[-1]),
                novelty=m.NDArray.of(np.asarray(novelty, dtype=np.float64)),
                threshold=float(d.threshold) if np.isfinite(d.threshold) else 0.0,
            ),
        )
        _log.info("skills.demonstration_requested", subject=subject, samples=int(times_s.size))
