"""Simulated people for the shared-workspace task of thesis fig. 3.5: reactive or oblivious.

The person sits at A, takes parts from D and E in free order, assembles them at B and
delivers to C (task logic and reach/dwell motions from
:class:`kobo.scenarios.pickplace.PickPlaceHuman`). Reactive rule, checked
whenever the person is about to start a reach: if the robot's end effector is within
``block_radius_m`` of the straight reach from the wrist to the target (the robot "blocks
the next reach"), the person waits ``wait_step_s`` and checks again; the waiting time is
the person's idle time (thesis fig. 3.8). A reach, once started, is carried out -- people
commit to their reaches, which is why an unreactive robot can collide with them.

Oblivious (``reactive=False``, :func:`oblivious_human`): the person never waits for the
robot, as in the thesis' simulated evaluation -- the robot alone must keep its distance.

Body: the person's arm as the body geometry sees it (:class:`kobo.common.bodies.ArmModel`):
the seated person's shoulder of the layout, the elbow from the two-link arm;
:meth:`ReactiveHuman.arm_at` returns ``(shoulder, elbow, wrist)``, what a mocap system with
three markers would stream.

Use: ``human = ReactiveHuman(rng)``; each frame ``human.position_at(t, robot_m)`` with
non-decreasing ``t`` returns the noise-free wrist position (3,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.common.bodies import ArmModel
from kobo.scenarios.motion import Segment
from kobo.scenarios.pickplace import LAYOUT, PickPlaceHuman, PickPlaceLayout

__all__ = ["HumanStats", "ReactiveHuman", "oblivious_human", "point_segment_distance"]

FloatArray = npt.NDArray[np.float64]


def point_segment_distance(point_m: FloatArray, start_m: FloatArray, end_m: FloatArray) -> float:
    """Euclidean distance of ``point_m`` (3,) to the closed segment ``start_m``-``end_m``."""
    v = end_m - start_m
    length2 = float(v @ v)
    s = 0.0 if length2 < 1e-18 else float(np.clip((point_m - start_m) @ v / length2, 0.0, 1.0))
    return float(np.linalg.norm(start_m + s * v - point_m))


@dataclass
class HumanStats:
    """Counters of the person's task."""

    idle_s: float = 0.0  # waiting because the robot blocked the next reach
    reaches: int = 0
    assemblies: int = 0  # deliveries at C
    waits: int = 0  # reaches that had to wait at least once


class ReactiveHuman:
    """The pick-and-place person with the blocking rule (see the module docstring)."""

    def __init__(
        self,
        rng: np.random.Generator | int | None,
        *,
        layout: PickPlaceLayout = LAYOUT,
        block_radius_m: float = 0.15,
        wait_step_s: float = 0.1,
        start_rest_s: float = 0.5,
        speed: float = 1.0,
        reactive: bool = True,
        arm: ArmModel | None = None,
    ) -> None:
        if block_radius_m < 0.0 or wait_step_s <= 0.0:
            raise ValueError("need block_radius_m >= 0 and wait_step_s > 0")
        self.task = PickPlaceHuman(rng, layout=layout, speed=speed)
        self.reactive = reactive
        self.arm = arm or ArmModel()
        self.shoulder_m = np.asarray(layout.shoulder, dtype=np.float64)
        self._wrist: FloatArray = layout.position("A")
        self.block_radius_m = block_radius_m
        self.wait_step_s = wait_step_s
        self.stats = HumanStats()
        start = layout.position("A")
        self._segment: Segment = self.task.rest(start, 0.0, start_rest_s)
        self._pending_goal: str | None = None
        self._pending_target: FloatArray | None = None
        self._waited = False

    @property
    def segment(self) -> Segment:
        """The piece of motion the person is in (reach, dwell or rest)."""
        return self._segment

    @property
    def next_goal(self) -> str | None:
        """The goal of the reach the person is about to make or making."""
        if self._segment.kind == "reach":
            return self._segment.label
        return self._pending_goal

    def _advance(self, robot_m: FloatArray) -> None:
        """Start the piece that follows the finished ``self._segment``."""
        seg = self._segment
        t0 = seg.t_end_s
        if seg.kind == "reach":
            self._segment = self.task.dwell(seg.label, seg.end_m, t0)
            if seg.label == "C":
                self.stats.assemblies += 1
            return
        if self._pending_goal is None:
            self._pending_goal = self.task.next_goal()
            self._pending_target = self.task.target_for(self._pending_goal)
            self._waited = False
        assert self._pending_target is not None
        here = np.asarray(seg.end_m, dtype=np.float64)
        blocked = point_segment_distance(robot_m, here, self._pending_target) < self.block_radius_m
        if self.reactive and blocked:
            self._segment = self.task.rest(here, t0, self.wait_step_s)
            self.stats.idle_s += self.wait_step_s
            if not self._waited:
                self.stats.waits += 1
                self._waited = True
            return
        self._segment = self.task.reach(here, self._pending_goal, t0, self._pending_target)
        self.stats.reaches += 1
        self._pending_goal = None
        self._pending_target = None

    def position_at(self, t_s: float, robot_m: npt.ArrayLike) -> FloatArray:
        """Noise-free wrist position (3,) at ``t_s``, given the robot's end effector (3,)."""
        robot = np.asarray(robot_m, dtype=np.float64).reshape(3)
        guard = 0
        while t_s >= self._segment.t_end_s:
            self._advance(robot)
            guard += 1
            if guard > 10_000:
                raise RuntimeError("simulated human is not advancing (zero-length pieces)")
        out: FloatArray = self._segment.position_at(np.array([t_s]))[0]
        self._wrist = out
        return out

    def arm_at(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(shoulder, elbow, wrist)`` (3,) each, of the last :meth:`position_at`."""
        shoulder, elbow, wrist, _ = self.arm.segments(self._wrist, self.shoulder_m)
        return shoulder, elbow, wrist


def oblivious_human(
    rng: np.random.Generator | int | None, *, layout: PickPlaceLayout = LAYOUT
) -> ReactiveHuman:
    """The pick-and-place person who never waits for the robot."""
    return ReactiveHuman(rng, layout=layout, reactive=False)
