"""The salad task of thesis section 2.3.2 (figs. 2.6-2.8): coupled human-robot demonstrations.

A seated person makes a salad; the robot assists with five cooperative skills
(:data:`SKILLS`): ``board`` (hand over the cutting board once the human grasped the knife),
``tomato`` and ``bowl`` (pass them when the human reaches for them), ``dressing`` (fetch it
from the shelf) and ``standup`` (support the person standing up). Each demonstration couples
the human wrist trajectory :math:`\\tau^h` (T, 3), motion capture at 150 Hz with 1 cm marker
noise, with the robot's kinesthetically taught joint trajectory :math:`\\tau^r` (T, 7).

Frame and layout (robot base frame, metres; x away from the robot, z up, table top at
z = 0): the person sits across the table facing the robot, the resting wrist at
``SubjectProfile.start_m`` (about (0.95, 0, 0.10)). Skill goals are offsets from that start
(:data:`SKILL_OFFSETS_M`), scaled by the subject's workspace size ``scale`` and shifted by
a personal bias (how this person places things), plus per-demonstration goal variability.

Human motion: a minimum-jerk reach (bell-shaped speed, see ``motion.py``) from a jittered
start to the jittered goal, with a per-skill via offset (an arc over the table; the stand-up
first dips forward-down, pushing on the table, then rises backwards) and per-demonstration
duration ``T = T_skill / speed * exp(N(0, 0.1^2))``.

Robot motion: from the home configuration :data:`~kobo.common.panda.limits.HOME_RAD` to a
skill-specific handover configuration that depends linearly (so continuously) on where the
human's hand goes, ``q_h = Q_HANDOVER_RAD[k] + J_k (g - g_ref,k)`` with a fixed sensitivity
``J_k`` (7, 3) rad/m and ``g_ref,k`` the goal of the reference subject. This human-robot
correlation is what Interaction ProMPs learn and what conditioning on a partial human motion
(eq. 2.14) exploits. The robot starts after a short reaction lag (10 % of the reach),
follows a minimum-jerk profile with a per-skill joint-space via offset (``dressing`` swings past the
shelf) and a small smooth per-demonstration deviation (kinesthetic teaching is never
identical), at no more than 40 % of the Panda's velocity limits: when the robot needs longer
than the reach, the person holds still at the goal until the handover. Everything stays
inside the Panda position limits (DESIGN.md) with a margin.

Calibration (eq. 2.15 context): per subject, a recording of one half circle in the x-y
plane (in front of the body, spanning the x and y range of the personal workspace) and one
in the y-z plane whose top overshoots the workspace height so that 90 % of its z range is
the subject's actual z range (the thesis: people stretch more when calibrating, so only 90 %
of the z boundaries is used).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from kobo.common.formats import Demonstration, WristStream
from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS
from kobo.scenarios.motion import (
    RATE_HZ,
    MarkerNoise,
    Piece,
    SampledStream,
    Segment,
    StreamSampler,
    min_jerk,
)

__all__ = [
    "DEFAULT_START_M",
    "Q_HANDOVER_RAD",
    "ROBOT_COLUMNS",
    "SKILLS",
    "SKILL_OFFSETS_M",
    "Arc",
    "LabeledDemonstration",
    "SubjectProfile",
    "calibration_stream",
    "handover_configuration",
    "salad_demonstration",
    "salad_demonstrations",
    "salad_segments",
    "salad_stream",
    "salad_subjects",
]

FloatArray = npt.NDArray[np.float64]

SKILLS: tuple[str, ...] = ("board", "tomato", "bowl", "dressing", "standup")
ROBOT_COLUMNS: tuple[str, ...] = tuple(f"q{i}" for i in range(1, 8))

DEFAULT_START_M = (0.95, 0.0, 0.10)

# Goal offsets from the seated start at scale 1 (metres, robot base frame: -x is towards
# the robot). The knife lies at the person's side, tomato and bowl on the table in front,
# the dressing on a shelf up to the side; stand-up moves the wrist up and back.
SKILL_OFFSETS_M: dict[str, tuple[float, float, float]] = {
    "board": (-0.15, 0.30, 0.03),
    "tomato": (-0.35, -0.20, 0.04),
    "bowl": (-0.45, 0.05, 0.06),
    "dressing": (-0.20, -0.40, 0.40),
    "standup": (0.15, 0.05, 0.45),
}
_SKILL_VIA_M: dict[str, tuple[float, float, float]] = {
    "board": (0.0, 0.0, 0.06),
    "tomato": (0.0, 0.0, 0.08),
    "bowl": (0.0, 0.0, 0.08),
    "dressing": (0.05, 0.0, 0.05),
    "standup": (-0.12, 0.0, -0.10),
}
_SKILL_DURATION_S: dict[str, float] = {
    "board": 1.2,
    "tomato": 1.3,
    "bowl": 1.4,
    "dressing": 1.6,
    "standup": 2.0,
}

_Q_MARGIN_RAD = 0.1  # handovers stay this far inside the Panda's position limits
Q_HANDOVER_RAD: dict[str, tuple[float, ...]] = {
    "board": (0.35, 0.30, 0.0, -1.90, 0.0, 2.20, 0.785),
    "tomato": (-0.30, 0.45, 0.10, -1.70, 0.0, 2.15, 0.60),
    "bowl": (0.05, 0.60, 0.0, -1.40, 0.0, 2.00, 0.785),
    "dressing": (-0.90, 0.10, -0.20, -1.60, 0.10, 1.70, 0.785),
    "standup": (0.0, 0.20, 0.0, -2.00, 0.0, 2.20, 0.785),
}
# Joint-space via offsets: the dressing trajectory swings past the shelf first.
_Q_VIA_RAD: dict[str, tuple[float, ...]] = {
    "board": (0.0,) * 7,
    "tomato": (0.0,) * 7,
    "bowl": (0.0,) * 7,
    "dressing": (-0.40, -0.30, 0.0, 0.30, 0.0, -0.30, 0.0),
    "standup": (0.0, -0.15, 0.0, -0.15, 0.0, 0.0, 0.0),
}
# Handover sensitivity to the human goal (rad per metre): q1 follows the azimuth (y), the
# shoulder/elbow/wrist pitch joints follow reach (x) and height (z).
_J_BASE = np.array(
    [
        [0.0, 1.5, 0.0],
        [0.8, 0.0, -0.5],
        [0.0, 0.3, 0.0],
        [1.2, 0.0, 0.6],
        [0.0, -0.2, 0.0],
        [-0.5, 0.0, 0.8],
        [0.0, 0.5, 0.0],
    ]
)
_J_SKILL_GAIN = {"board": 1.0, "tomato": 0.9, "bowl": 1.1, "dressing": 0.8, "standup": 0.7}

_GOAL_JITTER_M = 0.04  # per-demonstration goal std per axis (at scale 1)
_START_JITTER_M = 0.015  # per-demonstration start std per axis
_DURATION_LOG_STD = 0.1
_VIA_REL_STD = 0.2
_ROBOT_START_STD_RAD = 0.005
_ROBOT_DEVIATION_STD_RAD = 0.015
_ROBOT_HANDOVER_STD_RAD = 0.005
_ROBOT_LAG_FRACTION = 0.1


@dataclass(frozen=True, slots=True)
class SubjectProfile:
    """One person of the salad task.

    Attributes:
        name: subject name (a key chunk, e.g. ``subject1``).
        start_m: (3,) seated resting wrist position, metres.
        scale: workspace size factor (arm length / reach), 1 = reference subject.
        speed: movement speed factor; nominal durations are divided by it.
        bias_m: per skill (in :data:`SKILLS` order) personal goal offset (3,) at scale 1;
            empty = none.
    """

    name: str
    start_m: tuple[float, float, float] = DEFAULT_START_M
    scale: float = 1.0
    speed: float = 1.0
    bias_m: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if not (self.scale > 0 and self.speed > 0):
            raise ValueError(f"{self.name}: scale and speed must be > 0")
        if self.bias_m and len(self.bias_m) != len(SKILLS):
            raise ValueError(f"{self.name}: bias_m needs one offset per skill {SKILLS}")

    def nominal_goal_m(self, skill: str) -> FloatArray:
        """Goal (3,) of ``skill`` for this subject without per-demonstration variability."""
        offset = np.asarray(SKILL_OFFSETS_M[_check_skill(skill)], dtype=np.float64)
        if self.bias_m:
            offset = offset + np.asarray(self.bias_m[SKILLS.index(skill)])
        return np.asarray(self.start_m) + self.scale * offset

    def workspace_m(self) -> tuple[FloatArray, FloatArray]:
        """(min (3,), max (3,)) of the personal workspace: what the calibration spans."""
        s = self.scale
        start = np.asarray(self.start_m)
        lo = start + np.array([-0.55 * s, -0.45 * s, -0.02])
        hi = start + np.array([0.05 * s, 0.45 * s, 0.50 * s])
        return lo, hi


@dataclass(frozen=True, slots=True, eq=False)
class LabeledDemonstration:
    """A generated demonstration with its ground truth (labels are for evaluation only)."""

    subject: str
    label: str
    index: int
    demo: Demonstration
    goal_m: FloatArray = field(default_factory=lambda: np.zeros(3))  # (3,) true human goal


def _check_skill(skill: str) -> str:
    if skill not in SKILLS:
        raise ValueError(f"unknown salad skill {skill!r}; known: {', '.join(SKILLS)}")
    return skill


def _rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def salad_subjects(n: int, rng: np.random.Generator | int | None) -> list[SubjectProfile]:
    """``n`` subjects ``subject1`` .. ``subjectN`` with their own workspace, start and speed."""
    if n < 1:
        raise ValueError(f"need at least one subject, got {n}")
    gen = _rng(rng)
    subjects = []
    for i in range(1, n + 1):
        start = np.asarray(DEFAULT_START_M) + gen.normal(0.0, [0.03, 0.05, 0.02])
        bias = gen.normal(0.0, 0.03, size=(len(SKILLS), 3))
        subjects.append(
            SubjectProfile(
                name=f"subject{i}",
                start_m=(float(start[0]), float(start[1]), float(start[2])),
                scale=float(gen.uniform(0.85, 1.15)),
                speed=float(gen.uniform(0.8, 1.25)),
                bias_m=tuple((float(b[0]), float(b[1]), float(b[2])) for b in bias),
            )
        )
    return subjects


def _reference_goal_m(skill: str) -> FloatArray:
    return SubjectProfile(name="reference").nominal_goal_m(skill)


def handover_configuration(skill: str, goal_m: npt.ArrayLike) -> FloatArray:
    """Handover joint configuration (7,) for a human reaching to ``goal_m`` (3,)."""
    delta = np.asarray(goal_m, dtype=np.float64) - _reference_goal_m(_check_skill(skill))
    q = np.asarray(Q_HANDOVER_RAD[skill]) + _J_SKILL_GAIN[skill] * (_J_BASE @ delta)
    return _clip_q(q)


def _clip_q(q: FloatArray) -> FloatArray:
    lo = np.asarray(PANDA_LIMITS.position_min_rad) + _Q_MARGIN_RAD
    hi = np.asarray(PANDA_LIMITS.position_max_rad) - _Q_MARGIN_RAD
    return np.clip(q, lo, hi)


def _human_reach(
    profile: SubjectProfile, skill: str, gen: np.random.Generator, start_m: FloatArray, t0: float
) -> Segment:
    goal = profile.nominal_goal_m(skill) + gen.normal(0.0, _GOAL_JITTER_M * profile.scale, 3)
    via = np.asarray(_SKILL_VIA_M[skill]) * profile.scale * (1 + gen.normal(0, _VIA_REL_STD))
    duration = (
        _SKILL_DURATION_S[skill] / profile.speed * math.exp(gen.normal(0.0, _DURATION_LOG_STD))
    )
    return Segment("reach", skill, t0, duration, start_m, goal, via)


def _jittered_start(profile: SubjectProfile, gen: np.random.Generator) -> FloatArray:
    return np.asarray(profile.start_m) + gen.normal(0.0, _START_JITTER_M, 3)


def salad_demonstration(
    profile: SubjectProfile,
    skill: str,
    rng: np.random.Generator | int | None,
    *,
    noise_std_m: float = 0.01,
    rate_hz: float = RATE_HZ,
) -> tuple[Demonstration, FloatArray]:
    """One coupled demonstration of ``skill`` and its true human goal (3,).

    The demonstration has T samples at ``t_n = n / rate_hz`` (n = 0 .. T-1), covering the
    reach and, if the robot is slower, the hold until the handover; human (T, 3) metres
    with marker noise, robot (T, 7) radians.
    """
    gen = _rng(rng)
    reach = _human_reach(profile, _check_skill(skill), gen, _jittered_start(profile, gen), 0.0)
    q0 = np.asarray(HOME_RAD) + gen.normal(0.0, _ROBOT_START_STD_RAD, 7)
    q1 = handover_configuration(skill, reach.end_m) + gen.normal(0.0, _ROBOT_HANDOVER_STD_RAD, 7)
    via = np.asarray(_Q_VIA_RAD[skill]) + gen.normal(0.0, _ROBOT_DEVIATION_STD_RAD, 7)
    # The robot starts after a reaction lag and moves no faster than 40 % of the Panda's
    # velocity limits; when that takes longer than the reach, the person holds the pose
    # at the goal until the handover (the demonstration ends when both are done).
    lag_s = _ROBOT_LAG_FRACTION * reach.duration_s
    # Peak speed bound: min-jerk 15/8 |dq| / T plus the bump's max slope 3.08 |via| / T.
    peak = (1.875 * np.abs(q1 - q0) + 3.08 * np.abs(via)) / (
        0.4 * np.asarray(PANDA_LIMITS.velocity_max_rad_s)
    )
    robot_s = max((1 - _ROBOT_LAG_FRACTION) * reach.duration_s, float(peak.max()))
    n = round((lag_s + robot_s) * rate_hz) + 1
    times = np.arange(n) / rate_hz
    noise = MarkerNoise(
        gen, std_m=noise_std_m, white_std_m=min(0.002, noise_std_m), rate_hz=rate_hz
    )
    human = reach.position_at(times) + noise.sample(n)
    s = np.clip((times - lag_s) / (times[-1] - lag_s), 0, 1)
    bump = 16.0 * s**2 * (1.0 - s) ** 2
    robot = _clip_q(q0 + np.outer(min_jerk(s), q1 - q0) + np.outer(bump, via))
    demo = Demonstration(
        times_s=times,
        human=human,
        human_columns=("x", "y", "z"),
        robot=robot,
        robot_columns=ROBOT_COLUMNS,
    )
    return demo, reach.end_m


def salad_demonstrations(
    profile: SubjectProfile,
    per_skill: int,
    rng: np.random.Generator | int | None,
    *,
    skills: Sequence[str] = SKILLS,
    noise_std_m: float = 0.01,
) -> list[LabeledDemonstration]:
    """``per_skill`` demonstrations of every skill in ``skills`` (grouped by skill)."""
    if per_skill < 1:
        raise ValueError(f"per_skill must be >= 1, got {per_skill}")
    gen = _rng(rng)
    out = []
    for skill in skills:
        for i in range(per_skill):
            demo, goal = salad_demonstration(profile, skill, gen, noise_std_m=noise_std_m)
            out.append(LabeledDemonstration(profile.name, skill, i, demo, goal))
    return out


# --- calibration -------------------------------------------------------------------------


@dataclass(frozen=True, slots=True, eq=False)
class Arc:
    """A half ellipse ``c + a cos(theta) e1 + b sin(theta) e2``, theta = pi m(s), over time.

    Attributes: ``center_m``, ``axis1_m``, ``axis2_m`` (3,) metres (axis vectors include
    their lengths); theta runs from 0 to pi with the minimum-jerk profile.
    """

    kind: str
    label: str
    t_start_s: float
    duration_s: float
    center_m: FloatArray
    axis1_m: FloatArray
    axis2_m: FloatArray

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    def point(self, theta: float) -> FloatArray:
        return self.center_m + math.cos(theta) * self.axis1_m + math.sin(theta) * self.axis2_m

    def position_at(self, times_s: npt.ArrayLike) -> FloatArray:
        s = (np.asarray(times_s, dtype=np.float64) - self.t_start_s) / self.duration_s
        theta = math.pi * min_jerk(s)
        out: FloatArray = (
            self.center_m
            + np.outer(np.cos(theta), self.axis1_m)
            + np.outer(np.sin(theta), self.axis2_m)
        )
        return out


def _calibration_pieces(profile: SubjectProfile, gen: np.random.Generator) -> list[Piece]:
    lo, hi = profile.workspace_m()
    start = np.asarray(profile.start_m)
    y_mid = 0.5 * (lo[1] + hi[1])
    half_y = 0.5 * (hi[1] - lo[1])
    arc_s = 3.0 / profile.speed
    # x-y: from the right (+y) through the front (x_min) to the left, at resting height.
    xy = Arc(
        kind="calibration",
        label="xy",
        t_start_s=0.0,
        duration_s=arc_s,
        center_m=np.array([hi[0], y_mid, start[2]]),
        axis1_m=np.array([0.0, half_y, 0.0]),
        axis2_m=np.array([lo[0] - hi[0], 0.0, 0.0]),
    )
    # y-z: in front of the body, from the right up to the top and down to the left; the top
    # overshoots so that 90 % of the recorded z range is the workspace's.
    z_top = lo[2] + (hi[2] - lo[2]) / 0.9
    x_yz = start[0] - 0.2 * profile.scale
    yz = Arc(
        kind="calibration",
        label="yz",
        t_start_s=0.0,
        duration_s=arc_s,
        center_m=np.array([x_yz, y_mid, lo[2]]),
        axis1_m=np.array([0.0, half_y, 0.0]),
        axis2_m=np.array([0.0, 0.0, z_top - lo[2]]),
    )
    pieces: list[Piece] = []
    t = 0.0
    position = start

    def add_move(target: FloatArray, label: str) -> None:
        nonlocal t, position
        distance = float(np.linalg.norm(target - position))
        duration = (0.5 + 1.2 * distance) / profile.speed
        pieces.append(Segment("reach", label, t, duration, position, target))
        t += duration
        position = target

    def add_rest(duration: float) -> None:
        nonlocal t
        pieces.append(Segment("rest", "rest", t, duration, position, position))
        t += duration

    add_rest(float(gen.uniform(0.4, 0.8)))
    for arc in (xy, yz):
        add_move(arc.point(0.0), "to_" + arc.label)
        placed = Arc(arc.kind, arc.label, t, arc.duration_s, arc.center_m, arc.axis1_m, arc.axis2_m)
        pieces.append(placed)
        t += arc.duration_s
        position = arc.point(math.pi)
        add_move(start, "return")
        add_rest(float(gen.uniform(0.3, 0.6)))
    return pieces


def calibration_stream(
    profile: SubjectProfile,
    rng: np.random.Generator | int | None,
    *,
    noise_std_m: float = 0.01,
    rate_hz: float = RATE_HZ,
) -> WristStream:
    """The personal-workspace calibration recording of ``profile`` (wrist stream, 150 Hz)."""
    gen = _rng(rng)
    pieces = _calibration_pieces(profile, gen)
    noise = MarkerNoise(
        gen, std_m=noise_std_m, white_std_m=min(0.002, noise_std_m), rate_hz=rate_hz
    )
    sampled = StreamSampler(noise, rate_hz).collect(pieces, pieces[-1].t_end_s)
    return sampled.stream


# --- continuous stream for injection ---------------------------------------------------


def salad_segments(
    profile: SubjectProfile,
    rng: np.random.Generator | int | None,
    *,
    skills: Sequence[str] = SKILLS,
    t_start_s: float = 0.0,
) -> Iterator[Segment]:
    """Endless salad activity: rest, reach for a random skill, hold, return, rest, ...

    Reaches out carry the skill as ``label`` (kind ``reach``); holds are ``dwell`` with the
    skill label; returns are ``reach`` labelled ``return``; rests are ``rest``.
    """
    gen = _rng(rng)
    for skill in skills:
        _check_skill(skill)
    t = t_start_s
    position = np.asarray(profile.start_m, dtype=np.float64)
    while True:
        rest = Segment("rest", "rest", t, float(gen.uniform(0.8, 2.0)), position, position)
        yield rest
        t = rest.t_end_s
        skill = skills[int(gen.integers(len(skills)))]
        reach = _human_reach(profile, skill, gen, position, t)
        yield reach
        hold = Segment(
            "dwell", skill, reach.t_end_s, float(gen.uniform(0.4, 1.0)), reach.end_m, reach.end_m
        )
        yield hold
        home = _jittered_start(profile, gen)
        back_s = 0.9 * _SKILL_DURATION_S[skill] / profile.speed
        back = Segment(
            "reach", "return", hold.t_end_s, back_s, reach.end_m, home, -0.5 * reach.via_m
        )
        yield back
        t, position = back.t_end_s, back.end_m


def salad_stream(
    profile: SubjectProfile,
    rng: np.random.Generator | int | None,
    duration_s: float,
    *,
    skills: Sequence[str] = SKILLS,
    noise_std_m: float = 0.01,
    rate_hz: float = RATE_HZ,
) -> SampledStream:
    """``duration_s`` of :func:`salad_segments` sampled at ``rate_hz`` with marker noise."""
    # Separate child generators: the motion does not depend on the noise settings.
    motion_rng, noise_rng = _rng(rng).spawn(2)
    noise = MarkerNoise(
        noise_rng, std_m=noise_std_m, white_std_m=min(0.002, noise_std_m), rate_hz=rate_hz
    )
    return StreamSampler(noise, rate_hz).collect(
        salad_segments(profile, motion_rng, skills=skills), duration_s
    )
