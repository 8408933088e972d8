"""Generated kinesthetic-style demonstrations of the refill motions (thesis 3.3.1, fig. 3.6).

A demonstration moves the end effector from ``start_m`` to ``goal_m`` (F -> E or E -> F)
on a minimum-jerk time law, through a lifted via point. Most demonstrations arc straight
over the table (``direct``); a fraction ``avoid_fraction`` swings away from the human's
region (``human_m``: the via point is pushed away from it in the horizontal plane and
raised), as the thesis' demonstrations "did also include trajectories that avoid potential
positions of the human in the robot's workspace". A teacher's hand is not perfectly
repeatable: durations vary by ``duration_jitter``, via points by a few centimetres, and a
smooth low-frequency wobble of ~3 mm is added. Sampled at ``rate_hz``.

Output: a list of ``(times_s (T,), positions_m (T, 3))``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["RefillDemoConfig", "minimum_jerk", "refill_demonstrations"]

FloatArray = npt.NDArray[np.float64]


def minimum_jerk(s: npt.ArrayLike) -> FloatArray:
    """Minimum-jerk progress ``10 s^3 - 15 s^4 + 6 s^5`` for ``s`` in [0, 1], same shape."""
    x = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    out: FloatArray = x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    return out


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
        s = minimum_jerk(times / duration)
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
