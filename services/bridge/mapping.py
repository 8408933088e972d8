"""From bus messages to Rerun log calls (transport-free: no zenoh, no recording stream).

:class:`RerunMapper` turns one decoded message (any member of :data:`kobo.common.messages.Message`)
into a :class:`LogFrame`: the times to log at and a tuple of ``(entity_path, archetype)``
entries. The service applies frames to a ``rerun.RecordingStream`` on one thread.

Timelines
---------
``wall_time``  timestamp: the producer's ``stamp_s`` (epoch seconds) when it is plausible:
               finite, after 2001 and at most ``_MAX_FUTURE_S`` (1 h) ahead of its receive
               time. Any other stamp (missing, 0, a relative clock, NaN, inf, 1e12) places
               the message at its receive time, and is counted in
               :attr:`MappingStats.restamped`.
``sim_time``   duration: ``JointState.sim_time_s`` (also ``ExecutedCommand`` and
               ``SimStatus``, which carry it) when finite and within
               ``[0, _MAX_SIM_TIME_S]`` (~31 years, far inside Rerun's int64 nanoseconds);
               otherwise, and for every other message, the timeline is unset (counted in
               ``restamped`` when a sim time was given but unusable).

Entity paths (``<s>`` subject, ``<g>`` goal id, ``<k>`` component index, ``<i>`` = 1..7)
------------------------------------------------------------------------------------------
Each line: entity -- archetype -- what it shows (rate bound from :class:`MappingConfig`).

mocap
    ``mocap/<s>/wrist`` -- Points3D (1) -- WristPose.position_m (``wrist_rate_hz``)
    ``mocap/<s>/arm`` -- Capsules3D (upper arm, forearm) + ``mocap/<s>/arm/markers``
    Points3D -- when the WristPose carries ``shoulder_m`` / ``elbow_m`` (``arm_rate_hz``)
    ``mocap/<s>/trail`` -- LineStrips3D (1 strip of <= ``trail_length`` points) -- the last
    wrist samples, every sample kept (``trail_rate_hz``)
robot (sim)
    ``robot/joint_state`` -- Scalars (7 series q1..q7, one plot) -- JointState.position_rad
    (``joint_state_rate_hz``)
    ``robot/links`` -- Capsules3D (the MJCF's capsule geoms posed by forward kinematics,
    :mod:`kobo.services.bridge.robot`) (``links_rate_hz``)
    ``robot/ee`` -- Points3D (1) -- JointState.ee_position_m (same rate)
    ``robot/ee_path`` -- LineStrips3D -- the last ``ee_path_length`` ee points
    ``robot/mode`` -- TextLog -- JointState.mode, on change
    ``robot/trajectory`` -- LineStrips3D -- RobotTrajectory from skills, task space (T, 3)
    ``robot/trajectory/joints`` -- LineStrips2D (Dr curves (t, q_i)) -- joint space (T, 7)
    ``sim/command`` -- TextLog (DEBUG) -- every SimCommand and SimReset, summarised
    ``sim/command/target`` / ``sim/command/path`` -- Points3D / LineStrips3D -- TaskTarget,
    TaskTrajectory
    ``sim/executed`` -- TextLog (WARN when clipped) -- ExecutedCommand (+ sim_time, sender)
    ``sim/control`` -- TextLog -- ControlState: who commands the robot, on change
    ``sim/status/<counter>`` -- Scalars -- SimStatus (real_time_factor, commands_rejected,
    targets_clipped, watchdog_brakes)
    ``task/events`` -- TextLog -- TaskEvent
perception (thesis ch. 3)
    ``perception/<s>/goals`` -- Points3D (K, labelled ``<s> goal <g>``: labels never clash
    between people) -- GoalModel means
    ``perception/<s>/goals/extent`` -- Ellipsoids3D (K) -- covariances (eq. 3.9-3.11), half
    axes ``goal_sigma`` standard deviations
    ``perception/<s>/belief`` -- Scalars (one series per goal, named ``<s> goal <g>``) --
    GoalBelief p(g | x) (eq. 3.12-3.13) (``belief_rate_hz``)
    ``perception/<s>/speed_m_s`` -- Scalars -- |GoalBelief.velocity_m_s|
    ``perception/<s>/prediction`` -- Points3D (<= ``max_prediction_points`` of M x S) --
    HumanPrediction particles (eq. 3.14-3.15) (``prediction_rate_hz``)
    ``perception/<s>/prediction/mean`` -- LineStrips3D (1 strip, S points) -- particle mean
skills (thesis ch. 2)
    ``skills/<s>/activation`` -- TextLog -- SkillActivation state / skill id, on change
    ``skills/<s>/activation/responsibility`` -- Scalars (one series per skill k) -- r_k
    (eq. 2.13)
    ``skills/<s>/activation/phase`` -- Scalars -- estimated phase z (``activation_rate_hz``)
    ``skills/demonstrations`` -- TextLog -- Demonstration summary
    ``skills/demonstrations/human`` -- LineStrips3D -- x, y, z of the latest demonstration
    ``skills/library`` -- TextLog -- LibrarySummary
    ``skills/demonstration_ack`` -- TextLog -- DemonstrationAck (WARN when refused)
adaptation
    ``adaptation/plan`` (+ ``/joints``) -- as ``robot/trajectory`` -- RobotTrajectory on the
    adaptation/plan key
    ``adaptation/trajectory`` -- LineStrips3D -- AdaptedTrajectory.positions_m (T, 3)
    ``adaptation/{phase,phase_velocity,solve_time_ms,min_predicted_distance_m}`` -- Scalars
    ``adaptation/safety`` -- Scalars (series "separation m", "S_p m"; NaN when not given) --
    body-to-body clearance and ISO/TS 15066 S_p of AdaptedTrajectory;
    ``adaptation/safety/events`` -- TextLog (WARN) -- AdaptedTrajectory.safety, on change
    ``adaptation/fallback`` -- TextLog (WARN) -- a fallback taken or an infeasible plan
    ``adaptation/status/{replans,infeasible_replans}`` -- Scalars -- AdaptationStatus
learner (thesis ch. 4)
    ``learner/{proposal,decision,input,input_error,episode}`` -- TextLog -- RLProposal,
    RLDecision (with the robot's message), TeacherInput, InputError, EpisodeResult
    ``learner/confidence`` -- Scalars -- RLProposal.confidence (self-confidence beta)
    ``learner/reward`` -- Scalars -- RLDecision.reward
    ``learner/feedback_window`` -- Scalars (1 open, 0 closed) -- FeedbackWindow
    ``learner/episode/{total_reward,steps}`` -- Scalars -- EpisodeResult
bridge (its own counters, written by the service every ``stats_period_s``)
    ``bridge/{received,malformed,queue_dropped,backlog,errors,chunks_sent,send_lag_s}`` -- Scalars

Query requests (``SimStatusRequest``, ``ControlRequest``, ``LibraryRequest``,
``AdaptationModeRequest``) are
counted as ignored; so is any type added to the union before it is given a mapping here.

Scalars of one source share one entity, a series per value (joint state, belief,
responsibilities, safety): a live viewer's cost grows with the number of plotted entities
(``benchmarks/bridge_viewer_lag.py``).

Decimation (to keep up with 150 Hz wrist streams per subject and >= 100 Hz joint state
while the recording stays small): every ``*_rate_hz`` of :class:`MappingConfig` bounds how
often a stream is logged, measured on the stream's own clock, so a recording does not depend
on delivery jitter. Text logs of state changes are never decimated. Skipped messages are
counted in :attr:`MappingStats.decimated`.

Bad content in a well-typed message (an :class:`~kobo.common.messages.NDArray` whose bytes and
shape disagree, a trajectory of the wrong width, non-finite joint positions) is counted in
:attr:`MappingStats.invalid` and yields no frame; the mapper never raises for a decoded
message. Points, strips and capsules keep only finite coordinates within
``_MAX_COORD_M`` (1 km) of the base, so that one wild value cannot throw the 3D view's
bounds to infinity; scalars pass as they are (a plot shows NaN as a gap).
"""

from __future__ import annotations

import collections
import math
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import rerun as rr
from scipy.spatial.transform import Rotation

from kobo.common import messages as m
from kobo.common.keys import Keys
from kobo.services.bridge.config import MappingConfig
from kobo.services.bridge.robot import RobotCapsules

__all__ = [
    "SIM_TIMELINE",
    "WALL_TIMELINE",
    "Entry",
    "LogFrame",
    "MappingStats",
    "RerunMapper",
    "goal_label",
    "plausible_sim",
    "plausible_wall",
    "static_entries",
]

WALL_TIMELINE = "wall_time"
SIM_TIMELINE = "sim_time"
_EPOCH_2001_S = 978_307_200.0  # stamps before this are relative clocks, not wall time
_MAX_FUTURE_S = 3600.0  # a stamp further ahead of its receive time is not trusted
_MAX_SIM_TIME_S = 1e9  # ~31 years: far inside Rerun's int64 nanoseconds (~292 years)
_MAX_COORD_M = 1000.0  # points further from the base than this are not drawn
_TIME_EPS_S = 1e-6  # float slack when comparing stream times with a decimation grid

Entry = tuple[str, rr.AsComponents]

# A colour-blind-safe palette (Okabe-Ito); subjects get a stable colour from their name.
_PALETTE: tuple[tuple[int, int, int], ...] = (
    (0, 114, 178),
    (230, 159, 0),
    (0, 158, 115),
    (204, 121, 167),
    (86, 180, 233),
    (213, 94, 0),
    (240, 228, 66),
)
_ROBOT_COLOR = (80, 80, 80)
_LINK_COLOR = (200, 200, 210, 160)
_JOINT_PATH = "robot/joint_state"
_LINKS_PATH = "robot/links"
# Drawn radii of a person's arm segments (an adult's upper arm and forearm, roughly).
_UPPER_ARM_RADIUS_M = 0.05
_FOREARM_RADIUS_M = 0.04
_PLAN_COLOR = (0, 158, 115)
_ADAPTED_COLOR = (213, 94, 0)


@dataclass(frozen=True, slots=True)
class LogFrame:
    """What to log for one message: its times and entries (path, archetype).

    ``static`` entries are logged once without time: the styling (colours, radii) of a
    high-rate entity, sent the first time it appears so that each sample carries only
    positions (a colour costs ~20 us per archetype to build).
    """

    wall_time_s: float
    sim_time_s: float | None
    entries: tuple[Entry, ...]
    static: tuple[Entry, ...] = ()


@dataclass
class MappingStats:
    """Counters per message tag (``wrist_pose@1``, ...)."""

    mapped: collections.Counter[str] = field(default_factory=collections.Counter)
    decimated: collections.Counter[str] = field(default_factory=collections.Counter)
    ignored: collections.Counter[str] = field(default_factory=collections.Counter)
    invalid: collections.Counter[str] = field(default_factory=collections.Counter)
    restamped: collections.Counter[str] = field(default_factory=collections.Counter)


class _RateGate:
    """Lets a stream through at most ``rate_hz`` times per second of its own clock.

    The next due time advances on a fixed grid (so a 200 Hz stream gated at 50 Hz keeps
    every 4th sample), restarts when the stream skips ahead by more than one period or
    its clock goes backwards (sim reset, replay restart).
    """

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz if rate_hz > 0.0 else 0.0
        self._next_s: dict[str, float] = {}

    def forget(self, stream: str) -> None:
        self._next_s.pop(stream, None)

    def due(self, stream: str, t_s: float) -> bool:
        if self.period_s == 0.0:
            return True
        next_s = self._next_s.get(stream)
        if next_s is not None and next_s - self.period_s - _TIME_EPS_S <= t_s:
            if t_s + _TIME_EPS_S < next_s:
                return False
            if t_s < next_s + self.period_s:
                self._next_s[stream] = next_s + self.period_s
                return True
        self._next_s[stream] = t_s + self.period_s
        return True


def plausible_wall(stamp_s: float, received_s: float) -> bool:
    """Whether ``stamp_s`` can stand for the wall time of a message received at ``received_s``."""
    return _EPOCH_2001_S <= stamp_s <= received_s + _MAX_FUTURE_S  # False for NaN


def plausible_sim(sim_time_s: float) -> bool:
    """Whether ``sim_time_s`` fits the sim timeline (finite, >= 0, < ~31 years)."""
    return 0.0 <= sim_time_s <= _MAX_SIM_TIME_S  # False for NaN


def _finite_points(points: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Rows of ``points`` (..., 3) that are finite and within ``_MAX_COORD_M`` of the base."""
    with np.errstate(invalid="ignore"):
        keep = np.all(np.abs(points) <= _MAX_COORD_M, axis=-1)  # False for NaN and inf
    return points[keep]


def _drawable(point: tuple[float, ...]) -> bool:
    return all(abs(v) <= _MAX_COORD_M for v in point)  # False for NaN and inf


def _color(subject: str) -> tuple[int, int, int]:
    return _PALETTE[zlib.crc32(subject.encode()) % len(_PALETTE)]


def _array(value: m.NDArray, ndim: int, width: int | None = None) -> npt.NDArray[np.float64]:
    """The payload as float64 of ``ndim`` dimensions (last of size ``width``); ValueError."""
    a = np.asarray(value.to_numpy(), dtype=np.float64)
    if a.ndim != ndim or (width is not None and a.shape[-1] != width):
        want = f"{ndim}-d" + (f" with last dimension {width}" if width is not None else "")
        raise ValueError(f"expected a {want} array, got shape {a.shape}")
    return a


def _segments(
    starts_m: npt.NDArray[np.float64], ends_m: npt.NDArray[np.float64]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Rerun capsule poses for segments ``starts -> ends`` (N, 3): translations (N, 3),
    quaternions (N, 4) ``(x, y, z, w)`` turning +z onto each segment, lengths (N,)."""
    d = ends_m - starts_m
    lengths = np.linalg.norm(d, axis=1)
    u = d / np.where(lengths > 0.0, lengths, 1.0)[:, None]
    # The half-way quaternion between z and u: (z x u, 1 + z . u), normalised.
    q = np.column_stack((-u[:, 1], u[:, 0], np.zeros(len(u)), 1.0 + u[:, 2]))
    norms = np.linalg.norm(q, axis=1)
    flipped = norms < 1e-9  # u = -z (or a zero segment): half a turn about x
    q[flipped] = (1.0, 0.0, 0.0, 0.0)
    q[~flipped] /= norms[~flipped, None]
    q[lengths == 0.0] = (0.0, 0.0, 0.0, 1.0)
    return starts_m.copy(), q, lengths


def _arm_style(s: str, color: tuple[int, int, int]) -> list[Entry]:
    capsules = rr.Capsules3D.from_fields(
        radii=[_UPPER_ARM_RADIUS_M, _FOREARM_RADIUS_M], colors=[color], fill_mode="solid"
    )
    markers = rr.Points3D.from_fields(colors=[color], radii=[0.012])
    return [(f"mocap/{s}/arm", capsules), (f"mocap/{s}/arm/markers", markers)]


def goal_label(subject: str, goal_id: int) -> str:
    """The label of a person's goal: names the person, so two people's goals never clash."""
    return f"{subject or '?'} goal {goal_id}"


def _goal_labels(goal_ids: tuple[int, ...], k: int) -> list[int]:
    return list(goal_ids) if len(goal_ids) == k else list(range(k))


def ellipsoid_axes(
    covariances_m2: npt.NDArray[np.float64], sigma: float
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Half-axes and orientation of the ``sigma``-std ellipsoids of covariances (K, 3, 3).

    Returns ``half_sizes_m`` (K, 3) = sigma * sqrt(eigenvalues) and quaternions (K, 4) in
    Rerun's ``(x, y, z, w)`` order rotating the unit axes onto the eigenvectors.
    """
    symmetric = 0.5 * (covariances_m2 + np.swapaxes(covariances_m2, -1, -2))
    eigenvalues, eigenvectors = np.linalg.eigh(symmetric)
    # eigh may return a reflection; flip one axis so that it is a proper rotation.
    flip = np.linalg.det(eigenvectors) < 0.0
    eigenvectors = eigenvectors.copy()
    eigenvectors[flip, :, 2] *= -1.0
    half_sizes = sigma * np.sqrt(np.clip(eigenvalues, 0.0, None))
    quaternions = Rotation.from_matrix(eigenvectors).as_quat()  # scalar last
    return half_sizes, np.asarray(quaternions, dtype=np.float64)


def static_entries() -> tuple[Entry, ...]:
    """Entries logged once, statically: the world frame (robot base, z up)."""
    return (("", rr.ViewCoordinates.RIGHT_HAND_Z_UP),)


class RerunMapper:
    """Stateful mapping (trails, decimation clocks, last modes) from messages to frames.

    Not thread-safe: the bridge calls :meth:`map` from one thread.
    """

    def __init__(self, config: MappingConfig | None = None, keys: Keys | None = None) -> None:
        self.config = config or MappingConfig()
        self.keys = keys or Keys()
        self.stats = MappingStats()
        c = self.config
        self._joint_gate = _RateGate(c.joint_state_rate_hz)
        self._wrist_gate = _RateGate(c.wrist_rate_hz)
        self._trail_gate = _RateGate(c.trail_rate_hz)
        self._belief_gate = _RateGate(c.belief_rate_hz)
        self._activation_gate = _RateGate(c.activation_rate_hz)
        self._prediction_gate = _RateGate(c.prediction_rate_hz)
        self._links_gate = _RateGate(c.links_rate_hz)
        self._command_gate = _RateGate(c.command_text_rate_hz)
        self._arm_gate = _RateGate(c.arm_rate_hz)
        self._arm_styled: set[str] = set()
        self._robot = RobotCapsules() if c.robot_links else None
        self._tag = ""
        self._safety_text = ""
        self._series_named: dict[str, tuple[str, ...]] = {}
        self._trails: dict[str, collections.deque[tuple[float, float, float]]] = {}
        self._ee_path: collections.deque[tuple[float, float, float]] = collections.deque(
            maxlen=c.ee_path_length
        )
        self._robot_mode: str | None = None
        self._activation_state: dict[str, tuple[str, int]] = {}
        self._subject_paths: collections.OrderedDict[str, str] = collections.OrderedDict()
        self._handlers: dict[type[Any], Callable[[Any, str, float], LogFrame | None]] = {
            m.WristPose: self._wrist,
            m.JointState: self._joint_state,
            m.JointTarget: self._sim_command,
            m.JointTrajectory: self._sim_command,
            m.TaskTarget: self._sim_command,
            m.TaskTrajectory: self._sim_command,
            m.SimStop: self._sim_command,
            m.SimReset: self._sim_command,
            m.ExecutedCommand: self._executed,
            m.SimStatus: self._sim_status,
            m.ControlState: self._control,
            m.TaskEvent: self._task_event,
            m.GoalModel: self._goal_model,
            m.GoalBelief: self._goal_belief,
            m.HumanPrediction: self._prediction,
            m.Demonstration: self._demonstration,
            m.SkillActivation: self._activation,
            m.DemonstrationRequest: self._demo_request,
            m.DemonstrationAck: self._demo_ack,
            m.RobotTrajectory: self._robot_trajectory,
            m.LibrarySummary: self._library,
            m.AdaptedTrajectory: self._adapted,
            m.PlanResult: self._plan_result,
            m.AdaptationStatus: self._adaptation_status,
            m.RLProposal: self._proposal,
            m.TeacherInput: self._teacher_input,
            m.InputError: self._input_error,
            m.RLDecision: self._decision,
            m.FeedbackWindow: self._feedback_window,
            m.EpisodeResult: self._episode,
        }

    # --- entry point ----------------------------------------------------------------------
    def map(self, message: Any, key: str, received_s: float) -> LogFrame | None:
        """The frame for ``message`` received on ``key`` at wall time ``received_s``.

        None when the message is decimated, ignored (requests) or has invalid content;
        each case is counted in :attr:`stats` under the message's tag.
        """
        tag = _tag(message)
        handler = self._handlers.get(type(message))
        if handler is None:
            self.stats.ignored[tag] += 1
            return None
        self._tag = tag
        try:
            frame = handler(message, key, received_s)
        except Exception:  # content no handler foresaw must not end the bridge's drain loop
            self.stats.invalid[tag] += 1
            return None
        if frame is None:
            self.stats.decimated[tag] += 1
        else:
            self.stats.mapped[tag] += 1
        return frame

    def _names(self, path: str, names: list[str]) -> tuple[Entry, ...]:
        """Static series names of a plot entity, when new or changed (goals learned)."""
        key = tuple(names)
        if self._series_named.get(path) == key:
            return ()
        self._series_named[path] = key
        return ((path, rr.SeriesLines(names=names)),)

    def _wall(self, stamp_s: float, received_s: float) -> float:
        if plausible_wall(stamp_s, received_s):
            return stamp_s
        if stamp_s != 0.0:  # 0 means "not stamped"; anything else was a bad stamp
            self.stats.restamped[self._tag] += 1
        return received_s

    def _sim(self, sim_time_s: float) -> float | None:
        if plausible_sim(sim_time_s):
            return sim_time_s
        self.stats.restamped[self._tag] += 1
        return None

    def _subject(self, subject: str) -> str:
        path = self._subject_paths.get(subject)
        if path is None:
            path = self._subject_paths[subject] = rr.escape_entity_path_part(subject or "_")
            if len(self._subject_paths) > self.config.max_subjects:
                self._forget(next(iter(self._subject_paths)))
        else:
            self._subject_paths.move_to_end(subject)
        return path

    def _forget(self, subject: str) -> None:
        """Drop the state kept for the least recently seen subject (bounded memory: a
        stream of strangers' names cannot grow the bridge)."""
        s = self._subject_paths.pop(subject)
        self._trails.pop(s, None)
        self._activation_state.pop(s, None)
        self._arm_styled.discard(s)
        for gate in (self._wrist_gate, self._trail_gate, self._belief_gate):
            gate.forget(s)
        for gate in (self._activation_gate, self._prediction_gate, self._arm_gate):
            gate.forget(s)
        prefixes = (f"perception/{s}/", f"skills/{s}/")
        self._series_named = {
            p: names for p, names in self._series_named.items() if not p.startswith(prefixes)
        }

    @property
    def tracked_subjects(self) -> int:
        return len(self._subject_paths)

    # --- mocap ----------------------------------------------------------------------------
    def _wrist(self, msg: m.WristPose, _key: str, received_s: float) -> LogFrame | None:
        s = self._subject(msg.subject)
        wall_s = self._wall(msg.stamp_s, received_s)
        if not _drawable(msg.position_m):
            raise ValueError("wrist position not finite or out of the scene")
        static: list[Entry] = []
        trail = self._trails.get(s)
        if trail is None:
            trail = self._trails[s] = collections.deque(maxlen=self.config.trail_length)
            color = [_color(msg.subject)]
            static += [
                (f"mocap/{s}/wrist", rr.Points3D.from_fields(colors=color, radii=[0.01])),
                (f"mocap/{s}/trail", rr.LineStrips3D.from_fields(colors=color)),
            ]
        # The trail keeps every sample, even decimated ones, so it stays smooth.
        trail.append(msg.position_m)
        entries: list[Entry] = []
        if self._wrist_gate.due(s, wall_s):
            entries.append((f"mocap/{s}/wrist", rr.Points3D([msg.position_m])))
        if len(trail) >= 2 and self._trail_gate.due(s, wall_s):
            entries.append((f"mocap/{s}/trail", rr.LineStrips3D([np.array(trail)])))
        arm = self._arm(msg)
        if arm is not None and self._arm_gate.due(s, wall_s):
            if s not in self._arm_styled:
                self._arm_styled.add(s)
                static += _arm_style(s, _color(msg.subject))
            entries += arm(s)
        if not entries and not static:
            return None
        return LogFrame(wall_s, None, tuple(entries), tuple(static))

    @staticmethod
    def _arm(msg: m.WristPose) -> Callable[[str], list[Entry]] | None:
        """The arm of ``msg`` from its shoulder and elbow markers (None without them)."""
        markers = [p for p in (msg.shoulder_m, msg.elbow_m) if p is not None]
        if len(markers) < 2 or not all(_drawable(p) for p in markers):
            return None
        joints = np.array([msg.shoulder_m, msg.elbow_m, msg.position_m], dtype=np.float64)

        def entries(s: str) -> list[Entry]:
            starts, ends = joints[:-1], joints[1:]
            translations, quaternions, lengths = _segments(starts, ends)
            capsules = rr.Capsules3D.from_fields(
                translations=translations, quaternions=quaternions, lengths=lengths
            )
            return [(f"mocap/{s}/arm", capsules), (f"mocap/{s}/arm/markers", rr.Points3D(joints))]

        return entries

    # --- sim ------------------------------------------------------------------------------
    def _joint_state(self, msg: m.JointState, _key: str, received_s: float) -> LogFrame | None:
        entries: list[Entry] = []
        static: tuple[Entry, ...] = ()
        sim_s = self._sim(msg.sim_time_s)
        wall_s = self._wall(msg.stamp_s, received_s)
        clock_s = wall_s if sim_s is None else sim_s  # decimation runs on the stream's clock
        if self._robot_mode is None:
            color = [_ROBOT_COLOR]
            static = (
                ("robot/ee", rr.Points3D.from_fields(colors=color, radii=[0.015])),
                ("robot/ee_path", rr.LineStrips3D.from_fields(colors=color)),
                (_JOINT_PATH, rr.SeriesLines(names=[f"q{i}" for i in range(1, 8)])),
            )
            if self._robot is not None:
                links = rr.Capsules3D.from_fields(
                    lengths=self._robot.lengths_m,
                    radii=self._robot.radii_m,
                    colors=[_LINK_COLOR],
                    fill_mode="solid",
                )
                static += ((_LINKS_PATH, links),)
        if msg.mode != self._robot_mode:
            self._robot_mode = msg.mode
            entries.append(("robot/mode", rr.TextLog(f"mode: {msg.mode}", level="INFO")))
        if self._joint_gate.due("joint_state", clock_s):
            entries.append((_JOINT_PATH, rr.Scalars(np.asarray(msg.position_rad, dtype=float))))
            ee = msg.ee_position_m
            if _drawable(ee):
                entries.append(("robot/ee", rr.Points3D([ee])))
                self._ee_path.append(ee)
            if len(self._ee_path) >= 2 and self._trail_gate.due("robot/ee", clock_s):
                entries.append(("robot/ee_path", rr.LineStrips3D([np.array(self._ee_path)])))
        if self._robot is not None and self._links_gate.due("links", clock_s):
            try:
                translations, quaternions = self._robot.pose(msg.position_rad)
            except ValueError:
                self.stats.invalid[self._tag] += 1  # the rest of the state is still shown
            else:
                posed = rr.Capsules3D.from_fields(
                    translations=translations, quaternions=quaternions
                )
                entries.append((_LINKS_PATH, posed))
        if not entries and not static:
            return None
        return LogFrame(wall_s, sim_s, tuple(entries), static)

    def _sim_command(self, msg: Any, _key: str, received_s: float) -> LogFrame | None:
        entries: list[Entry] = []
        if isinstance(msg, m.JointTarget):
            text = f"joint target #{msg.command_id}: " + _fmt(msg.position_rad)
        elif isinstance(msg, m.JointTrajectory):
            times = _array(msg.times_s, 1)
            _array(msg.positions_rad, 2, 7)
            text = f"joint trajectory #{msg.command_id}: {times.size} samples"
            text += f" over {_duration(times):.2f} s"
        elif isinstance(msg, m.TaskTarget):
            text = f"task target #{msg.command_id}: " + _fmt(msg.position_m)
            entries.append(("sim/command/target", rr.Points3D([msg.position_m], radii=[0.02])))
        elif isinstance(msg, m.TaskTrajectory):
            times = _array(msg.times_s, 1)
            path = _finite_points(_array(msg.positions_m, 2, 3))
            text = f"task trajectory #{msg.command_id}: {times.size} samples"
            text += f" over {_duration(times):.2f} s"
            entries.append(("sim/command/path", rr.LineStrips3D([path], colors=[_PLAN_COLOR])))
        elif isinstance(msg, m.SimStop):
            text = f"stop #{msg.command_id}"
        else:  # SimReset
            text = "reset" + ("" if msg.position_rad is None else " to " + _fmt(msg.position_rad))
        # Adaptation replans at 20 Hz: a text line per command would flood the log view, so
        # targets and trajectories are summarised at most command_text_rate_hz times a
        # second (their paths are drawn every time); stops and resets always.
        repeating = isinstance(
            msg, (m.JointTarget, m.JointTrajectory, m.TaskTarget, m.TaskTrajectory)
        )
        if not repeating or self._command_gate.due("sim/command", received_s):
            entries.append(("sim/command", rr.TextLog(text, level="DEBUG")))
        return LogFrame(received_s, None, tuple(entries)) if entries else None

    def _executed(self, msg: m.ExecutedCommand, _key: str, received_s: float) -> LogFrame:
        text = f"executed #{msg.command_id} {msg.kind}" + (" (clipped)" if msg.clipped else "")
        if msg.source:
            text += f" from {msg.source}"
        if msg.detail:
            text += f": {msg.detail}"
        level = "WARN" if msg.clipped else "INFO"
        sim_s = self._sim(msg.sim_time_s) if msg.sim_time_s != 0.0 else None
        return LogFrame(received_s, sim_s, (("sim/executed", rr.TextLog(text, level=level)),))

    def _control(self, msg: m.ControlState, _key: str, received_s: float) -> LogFrame | None:
        if not msg.reason:  # the periodic re-announcement: only changes are logged
            return None
        text = f"control: {msg.holder or 'free'}"
        if msg.previous:
            text += f" (was {msg.previous})"
        text += f" -- {msg.reason}"
        sim_s = self._sim(msg.sim_time_s) if msg.sim_time_s != 0.0 else None
        return LogFrame(received_s, sim_s, (("sim/control", rr.TextLog(text)),))

    def _sim_status(self, msg: m.SimStatus, _key: str, received_s: float) -> LogFrame:
        entries: tuple[Entry, ...] = (
            ("sim/status/real_time_factor", rr.Scalars(msg.real_time_factor)),
            ("sim/status/commands_rejected", rr.Scalars(float(msg.commands_rejected))),
            ("sim/status/targets_clipped", rr.Scalars(float(msg.targets_clipped))),
            ("sim/status/watchdog_brakes", rr.Scalars(float(msg.watchdog_brakes))),
        )
        return LogFrame(received_s, self._sim(msg.sim_time_s), entries)

    def _task_event(self, msg: m.TaskEvent, _key: str, received_s: float) -> LogFrame:
        text = msg.name + (f" [{msg.source}]" if msg.source else "")
        if msg.detail:
            text += " " + ", ".join(f"{k}={v}" for k, v in sorted(msg.detail.items()))
        entry = ("task/events", rr.TextLog(text, level="INFO"))
        return LogFrame(self._wall(msg.stamp_s, received_s), None, (entry,))

    # --- perception -----------------------------------------------------------------------
    def _goal_model(self, msg: m.GoalModel, _key: str, received_s: float) -> LogFrame:
        s = self._subject(msg.subject)
        means = _array(msg.means_m, 2, 3)
        k = means.shape[0]
        covariances = _array(msg.covariances_m2, 3, 3)
        if covariances.shape != (k, 3, 3):
            raise ValueError(f"covariances shape {covariances.shape} does not match {k} means")
        labels = [goal_label(msg.subject, g) for g in _goal_labels(msg.goal_ids, k)]
        color = _color(msg.subject)
        entries: list[Entry] = [
            (f"perception/{s}/goals", rr.Points3D(means, labels=labels, colors=[color]))
        ]
        if k and np.all(np.isfinite(covariances)):
            half_sizes, quaternions = ellipsoid_axes(covariances, self.config.goal_sigma)
            extent = rr.Ellipsoids3D(
                centers=means,
                half_sizes=half_sizes,
                quaternions=quaternions,
                colors=[color],
                labels=labels,
            )
            entries.append((f"perception/{s}/goals/extent", extent))
        return LogFrame(self._wall(msg.stamp_s, received_s), None, tuple(entries))

    def _goal_belief(self, msg: m.GoalBelief, _key: str, received_s: float) -> LogFrame | None:
        s = self._subject(msg.subject)
        wall_s = self._wall(msg.stamp_s, received_s)
        probabilities = _array(msg.probabilities, 1)
        if not self._belief_gate.due(s, wall_s):
            return None
        goals = _goal_labels(msg.goal_ids, probabilities.size)
        entries: list[Entry] = [
            (f"perception/{s}/belief", rr.Scalars(probabilities)),
            (f"perception/{s}/speed_m_s", rr.Scalars(math.hypot(*msg.velocity_m_s))),
        ]
        static = self._names(f"perception/{s}/belief", [goal_label(msg.subject, g) for g in goals])
        static += self._names(f"perception/{s}/speed_m_s", [f"{msg.subject} speed m/s"])
        return LogFrame(wall_s, None, tuple(entries), static)

    def _prediction(self, msg: m.HumanPrediction, _key: str, received_s: float) -> LogFrame | None:
        s = self._subject(msg.subject)
        wall_s = self._wall(msg.stamp_s, received_s)
        particles = _array(msg.particles_m, 3, 3)  # (M, S, 3)
        if not self._prediction_gate.due(s, wall_s):
            return None
        points = particles.reshape(-1, 3)
        stride = math.ceil(points.shape[0] / self.config.max_prediction_points)
        color = _color(msg.subject)
        entries: list[Entry] = [
            (
                f"perception/{s}/prediction",
                rr.Points3D(points[::stride], colors=[color], radii=[0.004]),
            )
        ]
        if particles.shape[0] and particles.shape[1] >= 2:
            mean = _finite_points(particles.mean(axis=0))
            entries.append(
                (f"perception/{s}/prediction/mean", rr.LineStrips3D([mean], colors=[color]))
            )
        return LogFrame(wall_s, None, tuple(entries))

    # --- skills ---------------------------------------------------------------------------
    def _demonstration(self, msg: m.Demonstration, _key: str, received_s: float) -> LogFrame:
        times = _array(msg.times_s, 1)
        human = _array(msg.human, 2)
        if human.shape != (times.size, len(msg.human_columns)):
            raise ValueError(f"human shape {human.shape} does not match times and columns")
        who = f" ({msg.subject})" if msg.subject else ""
        text = f"demonstration {msg.demo_id}{who}: {times.size} samples"
        text += f" over {_duration(times):.2f} s"
        entries: list[Entry] = [("skills/demonstrations", rr.TextLog(text, level="INFO"))]
        columns = list(msg.human_columns)
        if all(c in columns for c in ("x", "y", "z")):
            xyz = human[:, [columns.index("x"), columns.index("y"), columns.index("z")]]
            strip = rr.LineStrips3D([_finite_points(xyz)], colors=[_color(msg.subject)])
            entries.append(("skills/demonstrations/human", strip))
        return LogFrame(received_s, None, tuple(entries))

    def _activation(self, msg: m.SkillActivation, _key: str, received_s: float) -> LogFrame | None:
        s = self._subject(msg.subject)
        wall_s = self._wall(msg.stamp_s, received_s)
        base = f"skills/{s}/activation"
        responsibilities = None if msg.responsibilities is None else _array(msg.responsibilities, 1)
        entries: list[Entry] = []
        state = (msg.state, msg.skill_id)
        if self._activation_state.get(s) != state:
            self._activation_state[s] = state
            text = msg.state + (f": skill {msg.skill_id}" if msg.state == "skill" else "")
            level = "WARN" if msg.state == "unknown" else "INFO"
            entries.append((base, rr.TextLog(text, level=level)))
        if self._activation_gate.due(s, wall_s):
            static = self._names(f"{base}/phase", [f"{msg.subject} phase"])
            if responsibilities is not None:
                entries.append((f"{base}/responsibility", rr.Scalars(responsibilities)))
                names = [f"{msg.subject} skill {k}" for k in range(responsibilities.size)]
                static += self._names(f"{base}/responsibility", names)
            entries.append((f"{base}/phase", rr.Scalars(msg.phase)))
            return LogFrame(wall_s, None, tuple(entries), static)
        return LogFrame(wall_s, None, tuple(entries)) if entries else None

    def _robot_trajectory(self, msg: m.RobotTrajectory, key: str, received_s: float) -> LogFrame:
        base = "adaptation/plan" if key == self.keys.adaptation_plan.key else "robot/trajectory"
        times = _array(msg.times_s, 1)
        positions = _array(msg.positions, 2)
        if positions.shape[0] != times.size:
            raise ValueError(f"{positions.shape[0]} positions for {times.size} times")
        label = f"plan {msg.plan_id}" + (f" skill {msg.skill_id}" if msg.skill_id >= 0 else "")
        entry: Entry
        if msg.space == "task":
            if positions.shape[1] != 3:
                raise ValueError(f"task-space trajectory of width {positions.shape[1]}")
            strip3 = rr.LineStrips3D(
                [_finite_points(positions)], colors=[_PLAN_COLOR], labels=[label]
            )
            entry = (base, strip3)
        else:
            # Joint plans are drawn as curves (t, q_i): the bridge has no forward kinematics.
            curves = [np.column_stack((times, positions[:, i])) for i in range(positions.shape[1])]
            names = [f"q{i + 1}" for i in range(positions.shape[1])]
            entry = (f"{base}/joints", rr.LineStrips2D(curves, labels=names))
        return LogFrame(self._wall(msg.stamp_s, received_s), None, (entry,))

    def _library(self, msg: m.LibrarySummary, _key: str, received_s: float) -> LogFrame:
        text = f"library: {msg.components} components, {msg.demonstrations} demonstrations"
        return LogFrame(received_s, None, (("skills/library", rr.TextLog(text, level="INFO")),))

    # --- adaptation -----------------------------------------------------------------------
    def _adapted(self, msg: m.AdaptedTrajectory, _key: str, received_s: float) -> LogFrame:
        times = _array(msg.times_s, 1)
        positions = _array(msg.positions_m, 2, 3)
        if positions.shape[0] != times.size:
            raise ValueError(f"{positions.shape[0]} positions for {times.size} times")
        strip = rr.LineStrips3D(
            [_finite_points(positions)], colors=[_ADAPTED_COLOR], labels=[msg.mode]
        )
        entries: list[Entry] = [
            ("adaptation/trajectory", strip),
            ("adaptation/phase", rr.Scalars(msg.phase)),
            ("adaptation/phase_velocity", rr.Scalars(msg.phase_velocity)),
            ("adaptation/solve_time_ms", rr.Scalars(msg.solve_time_ms)),
        ]
        if math.isfinite(msg.min_predicted_distance_m):
            entries.append(
                ("adaptation/min_predicted_distance_m", rr.Scalars(msg.min_predicted_distance_m))
            )
        static: tuple[Entry, ...] = ()
        separation = msg.min_separation_m if math.isfinite(msg.min_separation_m) else math.nan
        s_p = msg.protective_distance_m if msg.protective_distance_m > 0.0 else math.nan
        if not (math.isnan(separation) and math.isnan(s_p)):  # NaN: a gap in the plot
            entries.append(("adaptation/safety", rr.Scalars([separation, s_p])))
            static = self._names("adaptation/safety", ["separation m", "S_p m"])
        if msg.safety != self._safety_text:
            self._safety_text = msg.safety
            text = msg.safety or "no safety limit in force"
            level = "WARN" if msg.safety else "INFO"
            entries.append(("adaptation/safety/events", rr.TextLog(text, level=level)))
        if msg.fallback or not msg.feasible:
            text = f"plan {msg.plan_id}: " + ("infeasible" if not msg.feasible else "feasible")
            text += f", fallback {msg.fallback}" if msg.fallback else ""
            text += f": {msg.reason}" if msg.reason else ""
            entries.append(("adaptation/fallback", rr.TextLog(text, level="WARN")))
        return LogFrame(self._wall(msg.stamp_s, received_s), None, tuple(entries), static)

    def _adaptation_status(self, msg: m.AdaptationStatus, _key: str, received_s: float) -> LogFrame:
        entries: tuple[Entry, ...] = (
            ("adaptation/status/replans", rr.Scalars(float(msg.replans))),
            ("adaptation/status/infeasible_replans", rr.Scalars(float(msg.infeasible_replans))),
        )
        return LogFrame(received_s, None, entries)

    # --- learner --------------------------------------------------------------------------
    def _proposal(self, msg: m.RLProposal, _key: str, received_s: float) -> LogFrame:
        name = _action_name(msg.action_names, msg.available_actions, msg.proposed_action)
        text = f"episode {msg.episode} step {msg.step}: propose {name}"
        text += f" (confidence {msg.confidence:.2f})" + (f": {msg.reason}" if msg.reason else "")
        entries: tuple[Entry, ...] = (
            ("learner/proposal", rr.TextLog(text, level="INFO")),
            ("learner/confidence", rr.Scalars(msg.confidence)),
        )
        return LogFrame(self._wall(msg.stamp_s, received_s), None, entries)

    def _teacher_input(self, msg: m.TeacherInput, _key: str, received_s: float) -> LogFrame:
        text = f"episode {msg.episode} step {msg.step}: {msg.kind}"
        if msg.kind == "suggest":
            text += f" action {msg.action}"
        elif msg.kind == "feedback":
            text += f" {msg.feedback:+d}"
        text += f" from {msg.teacher}" if msg.teacher else ""
        return LogFrame(received_s, None, (("learner/input", rr.TextLog(text, level="INFO")),))

    def _demo_request(self, msg: m.DemonstrationRequest, _key: str, received_s: float) -> LogFrame:
        text = (
            f"I don't know this one -- show me ({msg.subject}, motion "
            f"{msg.motion_start_s:.2f}-{msg.motion_end_s:.2f} s)"
        )
        entry = (f"skills/{msg.subject}/demo_request", rr.TextLog(text, level="WARN"))
        return LogFrame(self._wall(msg.stamp_s, received_s), None, (entry,))

    def _demo_ack(self, msg: m.DemonstrationAck, _key: str, received_s: float) -> LogFrame:
        if msg.accepted:
            text, level = f"{msg.demo_id}: logged as record {msg.sequence}", "INFO"
        else:
            text, level = f"{msg.demo_id}: refused: {msg.error}", "WARN"
        entry = ("skills/demonstration_ack", rr.TextLog(text, level=level))
        return LogFrame(received_s, None, (entry,))

    def _plan_result(self, msg: m.PlanResult, _key: str, received_s: float) -> LogFrame:
        level = "INFO" if msg.outcome == "done" else "WARN"
        text = f"plan {msg.plan_id}" + (f" ({msg.skill})" if msg.skill else "")
        text += f": {msg.outcome}" + (f": {msg.reason}" if msg.reason else "")
        entry = ("adaptation/result", rr.TextLog(text, level=level))
        return LogFrame(self._wall(msg.stamp_s, received_s), None, (entry,))

    def _input_error(self, msg: m.InputError, _key: str, received_s: float) -> LogFrame:
        text = f"episode {msg.episode} step {msg.step}: {msg.message}"
        entry = ("learner/input_error", rr.TextLog(text, level="WARN"))
        return LogFrame(self._wall(msg.stamp_s, received_s), None, (entry,))

    def _decision(self, msg: m.RLDecision, _key: str, received_s: float) -> LogFrame:
        text = f"episode {msg.episode} step {msg.step}: {msg.action_name} by {msg.source}"
        text += f", reward {msg.reward:g}" + (f": {msg.reason}" if msg.reason else "")
        if msg.robot_message:
            text += f' -- robot: "{msg.robot_message}"'
        entries: tuple[Entry, ...] = (
            ("learner/decision", rr.TextLog(text, level="INFO")),
            ("learner/reward", rr.Scalars(msg.reward)),
        )
        return LogFrame(self._wall(msg.stamp_s, received_s), None, entries)

    def _feedback_window(self, msg: m.FeedbackWindow, _key: str, received_s: float) -> LogFrame:
        entry = ("learner/feedback_window", rr.Scalars(1.0 if msg.open else 0.0))
        return LogFrame(received_s, None, (entry,))

    def _episode(self, msg: m.EpisodeResult, _key: str, received_s: float) -> LogFrame:
        text = f"episode {msg.episode}: {msg.outcome} after {msg.steps} steps"
        text += f", return {msg.total_reward:g}"
        level = "INFO" if msg.outcome == "success" else "WARN"
        entries: tuple[Entry, ...] = (
            ("learner/episode", rr.TextLog(text, level=level)),
            ("learner/episode/total_reward", rr.Scalars(msg.total_reward)),
            ("learner/episode/steps", rr.Scalars(float(msg.steps))),
        )
        return LogFrame(self._wall(msg.stamp_s, received_s), None, entries)


def _tag(message: Any) -> str:
    config = getattr(type(message), "__struct_config__", None)
    tag = getattr(config, "tag", None)
    return str(tag) if tag is not None else type(message).__name__


def _fmt(values: tuple[float, ...]) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in values) + ")"


def _duration(times_s: npt.NDArray[np.float64]) -> float:
    return float(times_s[-1] - times_s[0]) if times_s.size else 0.0


def _action_name(names: tuple[str, ...], available: tuple[int, ...], action: int) -> str:
    if len(names) == len(available) and action in available:
        return names[available.index(action)]
    if 0 <= action < len(names):
        return names[action]
    return f"action {action}"
