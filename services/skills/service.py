"""The skills service: learns the library from demonstrations, recognises motions live.

Wiring only (the math lives in the pure modules beside this file):

- ``keys.demonstrations`` (FIFO) -> append to the demonstration log -> learn (Algorithm 1)
  -> save the library atomically. An invalid demonstration is counted and dropped.
- ``keys.skills_library`` queryable: ``LibraryRequest`` -> ``LibrarySummary``.
- ``keys.wrist_any`` -> per-subject :class:`~kobo.services.skills.segment.MotionSegmenter`; while
  a motion unfolds, ``SkillActivation`` on ``keys.activation(subject)`` ("observing" first,
  then "skill"/"unknown" every ``decide_every_samples`` samples, "done" at the end); when a
  skill is recognised (or the recognised skill changes), the conditioned robot trajectory
  (eq. 2.14, joint space) on ``keys.robot_trajectory`` and, with ``command_sim``, the rest
  of it from the current phase as a ``JointTrajectory`` on ``keys.sim_command``.

On start the library file is loaded, demonstrations in the log that the file does not yet
contain (a crash between log and save) are learned again, and with an empty library the
CSVs of ``learn_dir`` are logged and learned.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import structlog
from threadpoolctl import threadpool_limits

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.control import SimControl
from kobo.common.formats import (
    Demonstration,
    find_calibrations,
    from_message,
    read_calibration,
    read_dataset,
    to_message,
)
from kobo.common.keys import subject_of
from kobo.common.persist import append_record, read_records
from kobo.services.skills.config import SkillsConfig
from kobo.services.skills.decision import Decision
from kobo.services.skills.library import SkillLibrary
from kobo.services.skills.normalize import Workspace
from kobo.services.skills.segment import MotionSegmenter

__all__ = ["SkillsService"]

_log = structlog.get_logger(__name__)


@dataclass
class _Motion:
    segmenter: MotionSegmenter
    samples_since_decision: int = 0
    last_skill: int = -1
    last_decision: Decision | None = None


class SkillsService:
    name = "skills"

    def __init__(self, config: SkillsConfig) -> None:
        self.config = config
        self.library = SkillLibrary(config.library)
        self.rejected = 0  # invalid demonstrations (decoded, but unusable)
        self._lock = threading.Lock()  # library: learner vs. queryable
        # ~20 s at 150 Hz: deep enough for a stall, shallow enough that decisions are
        # never made on minutes-old motion (the newest samples are dropped when full).
        self._wrist: queue.Queue[m.WristPose] = queue.Queue(maxsize=3000)
        self._subjects: dict[str, _Motion] = {}
        self._plan_id = 0
        self._bus: Bus | None = None

    # --- lifecycle ---------------------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        self._bus = bus
        self._control = SimControl(bus)  # one voice commands the robot
        self._load()
        self._demos = bus.queue(bus.keys.demonstrations, maxsize=1000)
        bus.subscribe(bus.keys.wrist_any, self._on_wrist)
        bus.serve(bus.keys.skills_library, self._summary)

    def run(self, stop: threading.Event) -> None:
        with threadpool_limits(1):  # small matrices: one BLAS thread (DESIGN.md)
            while not stop.is_set():
                item = self._demos.get(0.0)
                if item is not None:
                    self._learn_message(item[0])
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

    def _load(self) -> None:
        if self.config.default_workspace_lower_m:
            default = Workspace(
                self.config.default_workspace_lower_m, self.config.default_workspace_upper_m
            )
            self.library.set_workspace("", default)
        if self.config.calibration_dir:
            for directory, path in find_calibrations(self.config.calibration_dir).items():
                _, points = read_calibration(path)
                ws = Workspace.from_recording(
                    points, z_range_fraction=self.config.library.z_range_fraction
                )
                self.library.set_workspace(directory.name, ws)
        if self.library_path.exists():
            loaded = SkillLibrary.from_bytes(self.library_path.read_bytes(), str(self.library_path))
            for subject, ws in self.library.workspaces.items():
                loaded.workspaces.setdefault(subject, ws)
            self.library = loaded
        records = read_records(self.config.demo_log_path)
        pending = records[self.library.log_records :]
        for record in pending:  # logged but not yet saved: learn them again
            try:
                demo = from_message(m.decode(record, m.Demonstration))
            except ValueError as exc:  # undecodable: consume the record here
                self.rejected += 1
                self.library.log_records += 1
                _log.warning("skills.replay_rejected", error=str(exc))
                continue
            try:
                self._learn(demo, log=False)  # consumes the record even when it fails
            except ValueError as exc:
                self.rejected += 1
                _log.warning("skills.replay_rejected", demo=demo.demo_id, error=str(exc))
        if self.library.demonstrations == 0 and self.config.learn_dir:
            for demo in read_dataset(self.config.learn_dir):
                self._learn(demo)
        _log.info(
            "skills.loaded",
            components=self.library.components,
            demonstrations=self.library.demonstrations,
            replayed=len(pending),
        )

    def _learn(self, demo: Demonstration, log: bool = True) -> None:
        if log:  # write-ahead: the demonstration is durable before it changes the model
            append_record(self.config.demo_log_path, m.encode(to_message(demo)))
        with self._lock:
            # The record is consumed whether or not it can be learned, so that a replay
            # after a crash starts exactly after the last saved record.
            self.library.log_records += 1
            try:
                result = self.library.learn(demo)
            finally:
                self.library.save(self.library_path)
        _log.info(
            "skills.learned",
            demo=demo.demo_id,
            kind=result.kind,
            component=result.component_id,
            merged=list(result.merged),
            removed=list(result.removed),
            components=self.library.components,
        )

    def _learn_message(self, msg: m.Demonstration) -> None:
        try:
            demo = from_message(msg)
            self.library.check_columns(demo)
            self._learn(demo)
        except ValueError as exc:  # FormatError, LibraryError, numerical failures
            self.rejected += 1
            _log.warning("skills.demo_rejected", demo=msg.demo_id, error=str(exc))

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
                )
            )
            self._subjects[subject] = state
        return state

    def _on_pose(self, pose: m.WristPose) -> None:
        state = self._motion(pose.subject)
        event = state.segmenter.push(pose.stamp_s, pose.position_m)
        if event is None or self.library.components == 0 or self._bus is None:
            return
        bus = self._bus
        key = bus.keys.activation(pose.subject)
        if event.kind == "start":
            state.samples_since_decision = 0
            state.last_skill = -1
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
                decision = self.library.decide(event.times_s, human, pose.subject)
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
        if (
            event.kind == "update"
            and decision.state == "skill"
            and decision.component_id != state.last_skill
        ):
            state.last_skill = decision.component_id
            self._publish_robot(pose.subject, decision, float(event.times_s[0]), elapsed)

    def _publish_robot(self, subject: str, d: Decision, start_s: float, elapsed_s: float) -> None:
        if d.robot_trajectory is None or d.trajectory_phase is None or self._bus is None:
            return
        bus = self._bus
        self._plan_id += 1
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
                plan_id=self._plan_id,
            ),
        )
        if self.config.command_sim:
            self._control.take()
            # The rest of the response from where the motion is now (times from reception).
            z_now = min(elapsed_s / duration, 1.0)
            keep = d.trajectory_phase >= z_now
            if int(keep.sum()) < 2:
                keep[-2:] = True
            rest_t = times[keep] - times[keep][0]
            bus.publish(
                bus.keys.sim_command,
                m.JointTrajectory(
                    times_s=m.NDArray.of(rest_t),
                    positions_rad=m.NDArray.of(d.robot_trajectory[keep]),
                    stale_after_s=self.config.trajectory_stale_after_s,
                    command_id=self._plan_id,
                ),
            )
        _log.info(
            "skills.response",
            subject=subject,
            skill=d.component_id,
            plan=self._plan_id,
            phase=round(d.phase_end, 3),
            stamp=round(time.time(), 3),
        )
