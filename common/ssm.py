"""Speed and separation monitoring (ISO/TS 15066, 5.5.4): the protective separation distance.

Pure arithmetic, used by the adaptation (to slow or stop the robot) and the shared-space
benchmark (to report the time the separation was below it).

Notation (ISO/TS 15066 eq. 1, constant speeds, metres and seconds)::

    S_p = S_h + S_r + S_s + C + Z_d + Z_r
    S_h = v_h (T_r + T_s)     the person moves towards the robot while it reacts and stops
    S_r = v_r T_r             the robot moves on while the system reacts (sensing latency)
    S_s = v_r T_s / 2         the robot's stopping distance (speed falling ~linearly to 0)
    C                         intrusion distance (0: the person's body is modelled as capsules)
    Z_d + Z_r                 position uncertainty of the person (marker noise) and robot

``v_h`` is the person's speed towards the robot (1.6 m/s, the standard's default for a
walking person's arm), ``v_r`` the robot's speed towards the person, ``T_r`` the reaction
time (sensing latency: mocap -> prediction -> plan -> sim), ``T_s`` the stopping time.

Stopping time from the Panda's limits (:mod:`kobo.common.panda.limits`): a jerk-limited stop
of joint ``j`` from speed ``|qd_j|`` takes ``|qd_j| / a_j + a_j / j_j`` (acceleration ramp at
the jerk limit, deceleration at the acceleration limit); the joints brake synchronised, so
``T_s = max_j``. For a motion whose joint speed scales with a speed factor ``sigma``
(temporal scaling), ``T_s(sigma) = sigma k + t_j`` with ``k = max_j |qd_j| / a_j`` at
nominal speed and ``t_j = max_j a_j / j_j``.

A robot at rest violates nothing: :func:`violated` counts separation below ``S_p`` only while
the robot moves (ISO/TS 15066 allows contact with a stopped robot; SSM then is a protective
stop). :func:`max_speed_fraction` inverts ``S_p(sigma) <= separation`` for ``sigma``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.common.panda.limits import PANDA_LIMITS, JointLimits

__all__ = [
    "SeparationModel",
    "max_speed_fraction",
    "protective_distance_m",
    "stopping_time_s",
    "violated",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SeparationModel:
    """The constants of ``S_p`` (see the module docstring).

    Attributes:
        human_speed_m_s: ``v_h`` (ISO/TS 15066 default 1.6 m/s).
        reaction_time_s: ``T_r``, the sensing and reaction latency.
        intrusion_m: ``C``.
        uncertainty_m: ``Z_d + Z_r``.
        moving_m_s: speeds below this count as "at rest" for :func:`violated`.
    """

    human_speed_m_s: float = 1.6
    reaction_time_s: float = 0.1
    intrusion_m: float = 0.0
    uncertainty_m: float = 0.02
    moving_m_s: float = 0.02

    def __post_init__(self) -> None:
        if min(self.human_speed_m_s, self.reaction_time_s, self.intrusion_m) < 0.0:
            raise ValueError("SSM constants must be >= 0")
        if self.uncertainty_m < 0.0 or self.moving_m_s < 0.0:
            raise ValueError("SSM constants must be >= 0")


def stopping_time_s(joint_speed_rad_s: npt.ArrayLike, limits: JointLimits = PANDA_LIMITS) -> float:
    """``T_s`` of a synchronised jerk-limited stop from joint speeds (7,)."""
    qd = np.abs(np.asarray(joint_speed_rad_s, dtype=np.float64))
    a, j = limits.a_max, limits.j_max
    return float(np.max(qd / a + a / j))


def protective_distance_m(
    robot_speed_m_s: float, stopping_time: float, model: SeparationModel
) -> float:
    """``S_p`` for the robot's speed towards the person (< 0 counts as 0) and ``T_s``."""
    v_r = max(robot_speed_m_s, 0.0)
    return (
        model.human_speed_m_s * (model.reaction_time_s + stopping_time)
        + v_r * model.reaction_time_s
        + 0.5 * v_r * stopping_time
        + model.intrusion_m
        + model.uncertainty_m
    )


def max_speed_fraction(
    separation_m: float,
    approach_speed_m_s: float,
    stop_per_speed_s: float,
    jerk_time_s: float,
    model: SeparationModel,
) -> float:
    """Largest ``sigma`` in [0, 1] with ``S_p(sigma) <= separation`` (0: stop, 1: no limit).

    Args:
        separation_m: the clearance now.
        approach_speed_m_s: the robot's speed towards the person at full speed (``sigma = 1``);
            <= 0 (moving away) never limits.
        stop_per_speed_s: ``k`` of ``T_s(sigma) = sigma k + t_j``.
        jerk_time_s: ``t_j``.
    """
    if approach_speed_m_s <= 0.0:
        return 1.0
    v_h, t_r = model.human_speed_m_s, model.reaction_time_s
    # S_p(sigma) = A sigma^2 + B sigma + C0 with v_r = sigma u and T_s = sigma k + t_j.
    u, k = approach_speed_m_s, stop_per_speed_s
    a = 0.5 * u * k
    b = v_h * k + u * t_r + 0.5 * u * jerk_time_s
    c = v_h * (t_r + jerk_time_s) + model.intrusion_m + model.uncertainty_m - separation_m
    if c >= 0.0:
        return 0.0  # too close even at rest: stop
    if a <= 1e-12:
        root = -c / b if b > 0.0 else math.inf
    else:
        root = (-b + math.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    return float(min(max(root, 0.0), 1.0))


def violated(
    separation_m: float, protective_m: float, robot_speed_m_s: float, model: SeparationModel
) -> bool:
    """The robot moves while closer than ``S_p`` (a stopped robot violates nothing)."""
    return separation_m < protective_m and robot_speed_m_s > model.moving_m_s
