"""The shared-workspace pick-and-place of thesis fig. 3.5 (section 3.3.1).

A person seated at A assembles parts taken from the boxes D and E (in free order) in the
assembly area B and delivers the assembled piece to C; meanwhile the robot refills E from
its supply F. The wrist rests at each goal while grasping, assembling or placing (the
zero-velocity points of eq. 3.9 from which the goal GMM is learned) and moves between goals
with goal-directed minimum-jerk reaches (bell-shaped speed, the motion model of eq. 3.12).

Layout (:data:`LAYOUT`, the one place these coordinates are defined): robot base frame,
metres, x away from the robot towards the person, z up, table top at z = 0, the Panda
mounted on the table at the origin. The person sits across the table at x ~ 1.05.

========  ======================  =====================================================
name      position (x, y, z) m    role
========  ======================  =====================================================
A         (0.95,  0.00, 0.10)     seated wrist rest (start of the stream; not a goal)
B         (0.65,  0.00, 0.05)     assembly area in front of the person
C         (0.75, -0.40, 0.05)     delivery area
D         (0.80,  0.35, 0.08)     parts box on the person's side (human only)
E         (0.50,  0.25, 0.08)     shared parts box, refilled by the robot
F         (0.30,  0.55, 0.10)     robot-side parts supply (robot only)
shoulder  (1.12,  0.12, 0.30)     the seated person's right shoulder (body geometry)
========  ======================  =====================================================

The person's arm (:class:`kobo.common.bodies.ArmModel`): the shoulder is fixed for the seated
person, the elbow follows from the two-link arm; reaches beyond arm's length (E, C) make the
person lean in (the shoulder moves towards the wrist).

E and F are 0.56 m and 0.63 m from the robot base (the Panda reaches 0.855 m); the robot's
F->E refill and the person's reaches to E meet in the shared region around E.

Per visit the wrist target is the goal plus N(0, goal_jitter_m^2) per axis (parts lie at
different places in a box), so the true goal of table 3.1 is the layout position and the
learned goals should be within 5 cm of it. Dwell times: D/E 0.5-0.9 s, B 1.5-2.5 s,
C 0.4-0.8 s. Reach duration ``(0.45 + 1.1 d) / speed * exp(N(0, 0.08^2))`` s for a
distance ``d`` m (Fitts-like), with a 4 cm lift at mid-reach.

Step-by-step use (e.g. a reactive simulated human)::

    human = PickPlaceHuman(rng)
    goal = human.next_goal()                         # task logic: D/E, then B, then C
    seg = human.reach(current_m, goal, t_now_s)      # a Segment; seg.position_at(times)
    hold = human.dwell(goal, seg.end_m, seg.t_end_s)
    wait = human.rest(current_m, t_now_s, 0.5)       # e.g. pause while the robot blocks
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.common.bodies import ArmModel
from kobo.common.formats import WristStream
from kobo.scenarios.motion import (
    RATE_HZ,
    MarkerNoise,
    SampledStream,
    Segment,
    StreamSampler,
)

__all__ = [
    "GOALS",
    "LAYOUT",
    "GoalVisit",
    "PickPlaceHuman",
    "PickPlaceLayout",
    "PickPlaceScenario",
    "pickplace_stream",
    "visits_of",
]

FloatArray = npt.NDArray[np.float64]
Vec3 = tuple[float, float, float]

GOALS: tuple[str, ...] = ("D", "E", "B", "C")  # the four human motion goals (table 3.1)


@dataclass(frozen=True, slots=True)
class PickPlaceLayout:
    """Named positions of the task (robot base frame, metres); see the module table."""

    A: Vec3 = (0.95, 0.00, 0.10)
    B: Vec3 = (0.65, 0.00, 0.05)
    C: Vec3 = (0.75, -0.40, 0.05)
    D: Vec3 = (0.80, 0.35, 0.08)
    E: Vec3 = (0.50, 0.25, 0.08)
    F: Vec3 = (0.30, 0.55, 0.10)
    shoulder: Vec3 = (1.12, 0.12, 0.30)  # seated person's right shoulder (not a goal)

    def position(self, name: str) -> FloatArray:
        if name not in ("A", "B", "C", "D", "E", "F"):
            raise ValueError(f"unknown pick-and-place location {name!r}")
        return np.asarray(getattr(self, name), dtype=np.float64)

    def goals(self) -> dict[str, FloatArray]:
        """The human motion goals D, E, B, C -> position (3,)."""
        return {g: self.position(g) for g in GOALS}


LAYOUT = PickPlaceLayout()

_DWELL_S: dict[str, tuple[float, float]] = {
    "D": (0.5, 0.9),
    "E": (0.5, 0.9),
    "B": (1.5, 2.5),
    "C": (0.4, 0.8),
}
_LIFT_M = 0.04


@dataclass(frozen=True, slots=True, eq=False)
class GoalVisit:
    """The wrist rested at ``goal`` from ``arrive_s`` to ``leave_s`` around ``position_m``."""

    goal: str
    arrive_s: float
    leave_s: float
    position_m: FloatArray  # (3,) the visit's target (goal + per-visit jitter)


class PickPlaceHuman:
    """Step-by-step generator of the person's motion (task logic + reach/dwell segments).

    Stateful only in the task logic (which goal comes next) and the random generator; the
    segments it returns are immutable and start wherever the caller says, so a reactive
    human can interrupt, pause (:meth:`rest`) and re-plan from its current position.
    """

    def __init__(
        self,
        rng: np.random.Generator | int | None,
        *,
        layout: PickPlaceLayout = LAYOUT,
        speed: float = 1.0,
        goal_jitter_m: float = 0.015,
        p_d_first: float = 0.5,
    ) -> None:
        if speed <= 0 or goal_jitter_m < 0 or not 0 <= p_d_first <= 1:
            raise ValueError("need speed > 0, goal_jitter_m >= 0, 0 <= p_d_first <= 1")
        self.rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        self.layout = layout
        self.speed = speed
        self.goal_jitter_m = goal_jitter_m
        self.p_d_first = p_d_first
        self._plan: list[str] = []

    def next_goal(self) -> str:
        """The next goal of the task: the two part boxes in random order, then B, then C."""
        if not self._plan:
            first, second = ("D", "E") if self.rng.random() < self.p_d_first else ("E", "D")
            self._plan = [first, second, "B", "C"]
        return self._plan.pop(0)

    def target_for(self, goal: str) -> FloatArray:
        """Where the wrist goes on this visit of ``goal`` (3,): the goal plus jitter."""
        return self.layout.position(goal) + self.rng.normal(0.0, self.goal_jitter_m, 3)

    def reach_duration_s(self, distance_m: float) -> float:
        return (0.45 + 1.1 * distance_m) / self.speed * math.exp(self.rng.normal(0.0, 0.08))

    def reach(
        self,
        start_m: npt.ArrayLike,
        goal: str,
        t_start_s: float,
        target_m: npt.ArrayLike | None = None,
    ) -> Segment:
        """A goal-directed reach from ``start_m`` towards ``goal`` (target drawn if None)."""
        start = np.asarray(start_m, dtype=np.float64)
        target = self.target_for(goal) if target_m is None else np.asarray(target_m, dtype=float)
        distance = float(np.linalg.norm(target - start))
        return Segment(
            "reach",
            goal,
            t_start_s,
            self.reach_duration_s(distance),
            start,
            target,
            np.array([0.0, 0.0, _LIFT_M]),
        )

    def dwell(self, goal: str, position_m: npt.ArrayLike, t_start_s: float) -> Segment:
        """Rest at ``goal`` (grasp, assemble, place) for a goal-specific random time."""
        lo, hi = _DWELL_S[goal]
        duration = float(self.rng.uniform(lo, hi)) / self.speed
        at = np.asarray(position_m, dtype=np.float64)
        return Segment("dwell", goal, t_start_s, duration, at, at)

    def rest(self, position_m: npt.ArrayLike, t_start_s: float, duration_s: float) -> Segment:
        """Hold still at ``position_m`` (not at a goal: waiting, e.g. for the robot)."""
        at = np.asarray(position_m, dtype=np.float64)
        return Segment("rest", "rest", t_start_s, duration_s, at, at)

    def segments(self, t_start_s: float = 0.0, rest_s: float = 1.0) -> Iterator[Segment]:
        """Endless task: rest at A for ``rest_s``, then reach/dwell through the goals."""
        position = self.layout.position("A")
        t = t_start_s
        if rest_s > 0:
            first = self.rest(position, t, rest_s)
            yield first
            t = first.t_end_s
        while True:
            goal = self.next_goal()
            move = self.reach(position, goal, t)
            yield move
            hold = self.dwell(goal, move.end_m, move.t_end_s)
            yield hold
            t, position = hold.t_end_s, move.end_m


@dataclass(frozen=True, slots=True, eq=False)
class PickPlaceScenario:
    """A generated pick-and-place recording with its ground truth."""

    sampled: SampledStream  # noisy stream, clean positions, segments
    goals_m: dict[str, FloatArray]  # D, E, B, C -> (3,) true goal positions
    visits: tuple[GoalVisit, ...]  # in time order

    def with_arm(self, arm: ArmModel | None = None) -> WristStream:
        """The noisy stream with clean shoulder and elbow markers (two-link arm, layout
        shoulder): what a mocap system with three markers per arm would record."""
        model = arm or ArmModel()
        stream = self.sampled.stream
        shoulders, elbows, _, _ = model.segments(
            self.sampled.clean_positions_m, np.asarray(LAYOUT.shoulder, dtype=np.float64)
        )
        return WristStream.of(
            stream.times_s, stream.positions_m, stream.quats_wxyz,
            elbows_m=elbows, shoulders_m=shoulders,
        )  # fmt: skip


def visits_of(sampled: SampledStream) -> tuple[GoalVisit, ...]:
    """The goal visits (dwell segments) of a sampled stream, clipped to its end."""
    end = float(sampled.stream.times_s[-1])
    visits = []
    for seg in sampled.segments:
        if isinstance(seg, Segment) and seg.kind == "dwell" and seg.t_start_s <= end:
            visits.append(GoalVisit(seg.label, seg.t_start_s, min(seg.t_end_s, end), seg.end_m))
    return tuple(visits)


def pickplace_stream(
    rng: np.random.Generator | int | None,
    duration_s: float,
    *,
    layout: PickPlaceLayout = LAYOUT,
    speed: float = 1.0,
    noise_std_m: float = 0.01,
    goal_jitter_m: float = 0.015,
    rate_hz: float = RATE_HZ,
) -> PickPlaceScenario:
    """``duration_s`` of the task at ``rate_hz`` with marker noise, plus goals and visits."""
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    # Separate child generators: the motion does not depend on the noise settings.
    motion_rng, noise_rng = gen.spawn(2)
    human = PickPlaceHuman(motion_rng, layout=layout, speed=speed, goal_jitter_m=goal_jitter_m)
    noise = MarkerNoise(
        noise_rng, std_m=noise_std_m, white_std_m=min(0.002, noise_std_m), rate_hz=rate_hz
    )
    sampled = StreamSampler(noise, rate_hz).collect(human.segments(), duration_s)
    return PickPlaceScenario(sampled=sampled, goals_m=layout.goals(), visits=visits_of(sampled))
