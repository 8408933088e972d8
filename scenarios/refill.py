"""The robot's refill task of the shared workspace (thesis 3.3.1, figs. 3.5-3.6), pure.

The robot refills the shared box E from its supply F, over and over: F->E, a grasp time at E
(a piece delivered), E->F, a grasp time at F, and again. Three pieces, used by the benchmark
harness (:mod:`kobo.bench.sharedspace`, on sim time) and the bus driver of ``kobo demo``
(:mod:`kobo.cli.refill`, on wall time) alike:

* :func:`refill_demonstrations` -- generated kinesthetic-style demonstrations of one motion;
* :func:`learn_refill_promps` -- the task-space ProMPs ``"F->E"`` and ``"E->F"`` from them;
* :class:`RefillTask` -- the sequence as a state machine: which motion is due, when a grasp
  ends, how many pieces were delivered.

Demonstrations: one moves the end effector from ``start_m`` to ``goal_m`` (F -> E or E -> F)
on a minimum-jerk time law, through a lifted via point. Most demonstrations arc straight
over the table (``direct``); a fraction ``avoid_fraction`` swings away from the human's
region (``human_m``: the via point is pushed away from it in the horizontal plane and
raised), as the thesis' demonstrations "did also include trajectories that avoid potential
positions of the human in the robot's workspace". A teacher's hand is not perfectly
repeatable: durations vary by ``duration_jitter``, via points by a few centimetres, and a
smooth low-frequency wobble of ~3 mm is added. Sampled at ``rate_hz``.

Output: a list of ``(times_s (T,), positions_m (T, 3))``.

State machine (``now_s`` on any clock, non-decreasing)::

    task = RefillTask(grasp_s=0.5)
    task.leg                    # "F->E": the motion to execute now
    task.finish_motion(now_s)   # the motion arrived: grasp until now_s + grasp_s
    task.poll(now_s)            # True once the grasp is over and the next motion is due
    task.pieces, task.grasping
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from kobo.common.promp.task import TaskProMP
from kobo.scenarios.motion import min_jerk
from kobo.scenarios.pickplace import PickPlaceLayout

__all__ = [
    "LEGS",
    "Leg",
    "RefillDemoConfig",
    "RefillTask",
    "learn_refill_promps",
    "refill_demonstrations",
]

FloatArray = npt.NDArray[np.float64]
Leg = Literal["F->E", "E->F"]  # a refill motion
LEGS: tuple[Leg, Leg] = ("F->E", "E->F")


@dataclass(frozen=True)
class RefillDemoConfig:
    """Shape of the generated demonstrations.

    Attributes:
        n_direct: demonstrations over the table.
        n_avoid: demonstrations that swing away from the human.
        duration_s: mean duration of one motion.
        duration_jitter: relative standard deviation of the duration.
        lift_m: mean height of the via point above the straight line.
        avoid_offset_m: how far an avoiding via point moves away from the human (horizontal).
        avoid_lift_m: extra height of an avoiding via point.
        via_jitter_m: standard deviation of the via point.
        wobble_m: amplitude of the smooth hand wobble.
        rate_hz: sampling rate.
    """

    n_direct: int = 8
    n_avoid: int = 6
    duration_s: float = 3.0
    duration_jitter: float = 0.08
    lift_m: float = 0.12
    avoid_offset_m: float = 0.22
    avoid_lift_m: float = 0.12
    via_jitter_m: float = 0.02
    wobble_m: float = 0.003
    rate_hz: float = 100.0

    def __post_init__(self) -> None:
        if self.n_direct + self.n_avoid < 2 or self.n_direct < 0 or self.n_avoid < 0:
            raise ValueError("need at least 2 demonstrations")
        if self.duration_s <= 0.0 or self.rate_hz <= 0.0:
            raise ValueError("duration_s and rate_hz must be positive")


def _path(start: FloatArray, goal: FloatArray, via: FloatArray, s: FloatArray) -> FloatArray:
    """Quadratic Bezier-like blend through ``via`` at progress ``s`` (T,) -> (T, 3).

    ``line(s) + 4 s (1 - s) (via - midpoint)``: passes through ``via`` at ``s = 1/2`` and
    leaves/arrives along the bump's tangent, smooth in ``s``.
    """
    line = start + np.outer(s, goal - start)
    bump = 4.0 * s * (1.0 - s)
    out: FloatArray = line + np.outer(bump, via - 0.5 * (start + goal))
    return out


def refill_demonstrations(
    start_m: npt.ArrayLike,
    goal_m: npt.ArrayLike,
    human_m: npt.ArrayLike,
    rng: np.random.Generator,
    config: RefillDemoConfig | None = None,
) -> list[tuple[FloatArray, FloatArray]]:
    """Demonstrations from ``start_m`` (3,) to ``goal_m`` (3,) with ``human_m`` (3,) to avoid."""
    cfg = config or RefillDemoConfig()
    start = np.asarray(start_m, dtype=np.float64).reshape(3)
    goal = np.asarray(goal_m, dtype=np.float64).reshape(3)
    human = np.asarray(human_m, dtype=np.float64).reshape(3)
    mid = 0.5 * (start + goal)
    away = mid[:2] - human[:2]
    norm = float(np.linalg.norm(away))
    away_dir = np.append(away / norm if norm > 1e-9 else np.array([1.0, 0.0]), 0.0)
    demos: list[tuple[FloatArray, FloatArray]] = []
    for k in range(cfg.n_direct + cfg.n_avoid):
        avoid = k >= cfg.n_direct
        duration = cfg.duration_s * float(np.exp(cfg.duration_jitter * rng.standard_normal()))
        n = max(round(duration * cfg.rate_hz) + 1, 3)
        times = np.linspace(0.0, duration, n)
        s = min_jerk(times / duration)
        via = mid + np.array([0.0, 0.0, cfg.lift_m]) + cfg.via_jitter_m * rng.standard_normal(3)
        if avoid:
            spread = rng.uniform(0.7, 1.3)
            via = via + spread * cfg.avoid_offset_m * away_dir
            via = via + np.array([0.0, 0.0, spread * cfg.avoid_lift_m])
        path = _path(start, goal, via, s)
        # Smooth wobble that vanishes at both ends (the teacher starts and ends at rest).
        freq = rng.uniform(0.5, 1.5, size=3)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=3)
        envelope = np.sin(np.pi * s)[:, None]
        wobble = cfg.wobble_m * envelope * np.sin(2.0 * np.pi * np.outer(s, freq) + phase)
        demos.append((times, path + wobble))
    return demos


def learn_refill_promps(
    layout: PickPlaceLayout, rng: np.random.Generator, config: RefillDemoConfig | None = None
) -> dict[Leg, TaskProMP]:
    """ProMPs ``"F->E"`` and ``"E->F"`` from generated kinesthetic-style demonstrations.

    The avoiding demonstrations swing away from the seated person at A.
    """
    f, e, a = layout.position("F"), layout.position("E"), layout.position("A")
    return {
        "F->E": TaskProMP.fit("F->E", refill_demonstrations(f, e, a, rng, config)),
        "E->F": TaskProMP.fit("E->F", refill_demonstrations(e, f, a, rng, config)),
    }


@dataclass
class RefillTask:
    """F->E, grasp, E->F, grasp, ... (see the module docstring).

    Attributes:
        grasp_s: time at E and at F between two motions (grasping or releasing a part).
        motions: motions finished so far; the current leg is ``LEGS[motions % 2]``.
        pieces: parts delivered into E (one per finished F->E).
    """

    grasp_s: float = 0.5
    motions: int = 0
    pieces: int = 0
    _grasp_until_s: float = field(default=-math.inf, repr=False)
    _grasping: bool = field(default=False, repr=False)

    def __post_init__(self) -> None:
        if self.grasp_s < 0.0:
            raise ValueError("grasp_s must be >= 0")

    @property
    def leg(self) -> Leg:
        """The motion being executed, or due next while grasping."""
        return LEGS[self.motions % 2]

    @property
    def grasping(self) -> bool:
        return self._grasping

    def finish_motion(self, now_s: float) -> None:
        """The current motion arrived at ``now_s``: count the piece and start grasping."""
        if self._grasping:
            raise RuntimeError("finish_motion while grasping")
        if self.leg == "F->E":
            self.pieces += 1  # the part goes into E during the grasp time
        self.motions += 1
        self._grasping = True
        self._grasp_until_s = now_s + self.grasp_s

    def end_grasp(self) -> None:
        """End the grasp now (a person reaches into the box): the next poll starts the leg."""
        if self._grasping:
            self._grasp_until_s = -math.inf

    def poll(self, now_s: float) -> bool:
        """True once (at the first call after) the grasp is over: ``leg`` is due now."""
        if self._grasping and now_s >= self._grasp_until_s:
            self._grasping = False
            return True
        return False
