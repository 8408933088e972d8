"""Perception service: wrist poses in; goal model, goal belief and predictions out.

Wiring only (the algorithms are in :mod:`kobo.services.perception.tracker` and its parts)::

    kobo/<cell>/mocap/*/wrist                 WristPose       in, newest wins per subject
    kobo/<cell>/perception/<s>/goals          GoalModel       on change (and on first sight)
    kobo/<cell>/perception/<s>/belief         GoalBelief      every accepted frame
    kobo/<cell>/perception/<s>/prediction     HumanPrediction prediction_rate_hz (mocap clock)

Backpressure: frames land in a newest-wins slot per subject (:meth:`Bus.latest_per_key`);
when the loop falls behind, older frames of a subject are overwritten and counted in
``dropped_frames`` -- never queued without bound. The bus refuses keys and samples outside
their limits (a subject chunk that is no ``CHUNK_PATTERN``, a NaN); the tracker's gate
rejects stale (out-of-order) and teleporting samples and counts them per subject. At most
``max_subjects`` are tracked: a new subject then takes the place of the one idle longest if
it has sent nothing for ``subject_idle_s`` (its state saved first), else it is ignored and
counted. Each subject's learned state is saved atomically
(``<state_dir>/<stem>.perception.msgpack``, ``stem`` a safe encoding of the subject, see
:mod:`~kobo.services.perception.names`) before a changed goal model is published, else at
most every ``persist_interval_s`` after a
change, and on close; every saved subject is reloaded at start and its goal model published
then and again with the subject's first frame (for consumers that joined later). A state
file that cannot be loaded gets one error line naming it and is moved aside
(``<file>.corrupt-<time>``), never overwritten; the subject starts afresh. A frame whose
processing fails is counted and logged (rate-limited) and never stops the loop.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import structlog
from threadpoolctl import threadpool_limits

from kobo.common import messages as m
from kobo.common.bus import Bus, LatestPerKey
from kobo.common.keys import subject_of
from kobo.common.persist import move_aside
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.names import file_stem, subject_of_stem
from kobo.services.perception.tracker import Perception, StateError, Update

__all__ = ["PerceptionService"]

_log = structlog.get_logger(__name__)
_SUFFIX = ".perception.msgpack"


@dataclass
class _Subject:
    tracker: Perception
    path: Path
    last_prediction_s: float = float("-inf")
    dirty: bool = False
    last_save_s: float = float("-inf")
    announced: bool = False  # goals published since this subject's first frame
    last_seen_s: float = float("-inf")  # clock of the newest frame (-inf: reloaded, unseen)


class PerceptionService:
    """One :class:`Perception` per subject, fed from the bus."""

    name = "perception"

    def __init__(
        self,
        config: PerceptionServiceConfig | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config or PerceptionServiceConfig()
        self._clock = clock  # idle time of subjects
        self._subjects: dict[str, _Subject] = {}
        self._lock = threading.Lock()  # guards _subjects for stats() from other threads
        self._frames: LatestPerKey[m.WristPose] | None = None
        self.ignored_subjects = 0
        self.evicted_subjects = 0
        self.frame_errors = 0
        self.processed_frames = 0
        self.bus: Bus | None = None
        self._last_error_log_s = float("-inf")

    # --- lifecycle -------------------------------------------------------------------------
    def start(self, bus: Bus) -> None:
        """Reload every persisted subject (announcing its goals), then subscribe."""
        self.bus = bus
        state_dir = Path(self.config.state_dir)
        state_dir.mkdir(parents=True, exist_ok=True)
        for path in sorted(state_dir.glob(f"*{_SUFFIX}")):
            name = subject_of_stem(path.name[: -len(_SUFFIX)])
            if name is None:  # not a name this service wrote: left alone
                _log.warning("perception.state_file_skipped", path=str(path))
                continue
            self._subject(name)
        self._frames = bus.latest_per_key(bus.keys.wrist_any)

    def run(self, stop: threading.Event) -> None:
        assert self._frames is not None, "start() first"
        with threadpool_limits(1):
            while not stop.is_set():
                fresh = self._frames.take(self.config.poll_timeout_s)
                for key, pose in fresh.items():
                    try:
                        self._process(key, pose)
                    except Exception as exc:  # one bad frame must not stop every subject
                        self._frame_failed(key, exc)
                self._persist(force=False)

    def _frame_failed(self, key: str, exc: Exception) -> None:
        self.frame_errors += 1
        now = time.monotonic()
        if now - self._last_error_log_s >= 1.0:
            self._last_error_log_s = now
            _log.error(
                "perception.frame_failed", key=key[:200], error=str(exc), count=self.frame_errors
            )

    def close(self) -> None:
        self._persist(force=True)
        with self._lock:
            rejected = sum(s.tracker.stats.rejected for s in self._subjects.values())
        _log.info(
            "perception.closed",
            subjects=len(self._subjects),
            processed_frames=self.processed_frames,
            dropped_frames=self.dropped_frames,
            rejected_frames=rejected,
            ignored_subjects=self.ignored_subjects,
            evicted_subjects=self.evicted_subjects,
            frame_errors=self.frame_errors,
        )

    # --- observability ---------------------------------------------------------------------
    @property
    def dropped_frames(self) -> int:
        return self._frames.dropped if self._frames is not None else 0

    def subjects(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(self._subjects)

    def stats(self) -> dict[str, Any]:
        """Counters: frames processed/dropped, and per subject the tracker's stats."""
        with self._lock:
            per_subject = {name: s.tracker.stats for name, s in self._subjects.items()}
        return {
            "processed_frames": self.processed_frames,
            "dropped_frames": self.dropped_frames,
            "ignored_subjects": self.ignored_subjects,
            "evicted_subjects": self.evicted_subjects,
            "frame_errors": self.frame_errors,
            "subjects": per_subject,
        }

    # --- per frame -------------------------------------------------------------------------
    def _subject(self, name: str) -> _Subject | None:
        subject = self._subjects.get(name)
        if subject is not None:
            return subject
        if len(self._subjects) >= self.config.max_subjects and not self._evict_idle():
            self.ignored_subjects += 1
            return None
        tracker = Perception(self.config.tracker)
        path = Path(self.config.state_dir) / f"{file_stem(name)}{_SUFFIX}"
        if path.exists():
            try:
                tracker.load(path)
                _log.info("perception.loaded", subject=name, goals=len(tracker.goal_ids))
            except StateError as exc:
                # never overwrite what could not be read: move it aside, start afresh
                aside = move_aside(path)
                tracker = Perception(self.config.tracker)
                _log.error("perception.state_corrupt", error=str(exc), moved_to=str(aside))
        subject = _Subject(tracker, path)
        with self._lock:
            self._subjects[name] = subject
        if tracker.goal_ids:
            self._publish_goals(name, subject.tracker, time.time())
        return subject

    def _evict_idle(self) -> bool:
        """Make room by dropping the subject idle longest, if idle ``subject_idle_s``."""
        with self._lock:
            name, idlest = min(self._subjects.items(), key=lambda item: item[1].last_seen_s)
        if self._clock() - idlest.last_seen_s < self.config.subject_idle_s:
            return False
        if idlest.dirty:
            idlest.tracker.save(idlest.path)  # an OSError keeps it tracked (and logged)
        with self._lock:
            del self._subjects[name]
        self.evicted_subjects += 1
        _log.info("perception.subject_evicted", subject=name, evicted=self.evicted_subjects)
        return True

    def _process(self, key: str, pose: m.WristPose) -> None:
        assert self.bus is not None
        name = subject_of(key)
        subject = self._subject(name)
        if subject is None:
            return
        subject.last_seen_s = self._clock()
        tracker = subject.tracker
        if not subject.announced:
            # a consumer that joined after start() learns the reloaded goals now
            subject.announced = True
            if tracker.goal_ids and not subject.dirty:
                self._publish_goals(name, tracker, pose.stamp_s)
        update = tracker.update(pose.stamp_s, pose.position_m)
        self.processed_frames += 1
        if not update.accepted:
            return
        if update.goals_changed:
            # learned: durable before it is announced, so a kill right after the GoalModel
            # went out cannot lose it (the interval only paces the drift of other state)
            subject.dirty = True
            self._save(name, subject)
            self._publish_goals(name, tracker, update.stamp_s)
        if self.config.publish_belief:
            self._publish_belief(name, update)
        period_s = 1.0 / self.config.prediction_rate_hz
        if update.stamp_s - subject.last_prediction_s >= period_s:
            # Last of the frame's work: a colocated adaptation is woken inside this put
            # (session-local delivery) and starts its replan at once, and anything this
            # thread did after it would take the GIL from that replan (belief first: the
            # replan's wait for the GIL, p99 1.4 -> 0.8 ms in one A/B run of
            # adaptation_latency.py, colocated).
            subject.last_prediction_s = update.stamp_s
            prediction = tracker.predict()
            self.bus.publish(
                self.bus.keys.prediction(name),
                m.HumanPrediction(
                    subject=name,
                    stamp_s=update.stamp_s,
                    times_s=m.NDArray.of(prediction.times_s),
                    particles_m=m.NDArray.of(prediction.particles_m),
                ),
            )

    def _publish_goals(self, name: str, tracker: Perception, stamp_s: float) -> None:
        assert self.bus is not None
        goals = tracker.goals
        self.bus.publish(
            self.bus.keys.goals(name),
            m.GoalModel(
                subject=name,
                stamp_s=stamp_s,
                means_m=m.NDArray.of(goals.means_m),
                covariances_m2=m.NDArray.of(goals.covariances_m2),
                supports=m.NDArray.of(goals.supports),
                goal_ids=goals.ids,
            ),  # rare and stateful: a consumer must not miss one
        )

    def _publish_belief(self, name: str, update: Update) -> None:
        assert self.bus is not None
        v = update.velocity_m_s
        self.bus.publish(
            self.bus.keys.belief(name),
            m.GoalBelief(
                subject=name,
                stamp_s=update.stamp_s,
                probabilities=m.NDArray.of(update.probabilities),
                goal_ids=update.goal_ids,
                most_likely=update.most_likely,
                velocity_m_s=(float(v[0]), float(v[1]), float(v[2])),
                at_goal=update.at_goal,
            ),
        )

    # --- persistence -----------------------------------------------------------------------
    def _persist(self, *, force: bool) -> None:
        now = time.monotonic()
        with self._lock:
            subjects = list(self._subjects.items())
        for name, subject in subjects:
            if not subject.dirty:
                continue
            if not force and now - subject.last_save_s < self.config.persist_interval_s:
                continue
            self._save(name, subject)

    def _save(self, name: str, subject: _Subject) -> None:
        try:
            subject.tracker.save(subject.path)
        except OSError as exc:
            _log.error("perception.save_failed", subject=name, error=str(exc))
            return
        subject.dirty = False
        subject.last_save_s = time.monotonic()
