"""Franka Emika Panda joint limits and the clipping that keeps targets inside them.

Notation: ``q`` joint positions (7,) [rad], ``q̇`` velocities (7,) [rad/s], ``q̈``
accelerations (7,) [rad/s²], ``q⃛`` jerks (7,) [rad/s³]. Values are libfranka's published
limits (see ``../shared/DESIGN.md``). ruckig (community) ignores position limits, so every
target is clipped here before it becomes a motion; the clip functions report which joints
were touched so the sim can count and report it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

__all__ = ["HOME_RAD", "N_JOINTS", "PANDA_LIMITS", "ClipResult", "JointLimits"]

N_JOINTS = 7
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class ClipResult:
    """A clipped array and which joints were changed."""

    value: FloatArray  # (..., 7) clipped copy
    mask: npt.NDArray[np.bool_]  # (7,) joint j was clipped in at least one sample

    @property
    def clipped(self) -> bool:
        return bool(self.mask.any())


def _vec(values: tuple[float, ...], name: str) -> FloatArray:
    a = np.asarray(values, dtype=np.float64)
    if a.shape != (N_JOINTS,):
        raise ValueError(f"{name} must have {N_JOINTS} entries, got {a.shape}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, slots=True)
class JointLimits:
    """Per-joint kinematic limits, each shape (7,)."""

    position_min_rad: tuple[float, ...]
    position_max_rad: tuple[float, ...]
    velocity_max_rad_s: tuple[float, ...]
    acceleration_max_rad_s2: tuple[float, ...]
    jerk_max_rad_s3: tuple[float, ...]
    torque_max_nm: tuple[float, ...]

    def __post_init__(self) -> None:
        lo = _vec(self.position_min_rad, "position_min_rad")
        hi = _vec(self.position_max_rad, "position_max_rad")
        if not np.all(lo < hi):
            raise ValueError("position_min_rad must be below position_max_rad for every joint")
        for name in ("velocity_max_rad_s", "acceleration_max_rad_s2", "jerk_max_rad_s3"):
            if not np.all(_vec(getattr(self, name), name) > 0):
                raise ValueError(f"{name} must be positive")
        _vec(self.torque_max_nm, "torque_max_nm")

    @property
    def q_min(self) -> FloatArray:
        return _vec(self.position_min_rad, "position_min_rad")

    @property
    def q_max(self) -> FloatArray:
        return _vec(self.position_max_rad, "position_max_rad")

    @property
    def v_max(self) -> FloatArray:
        return _vec(self.velocity_max_rad_s, "velocity_max_rad_s")

    @property
    def a_max(self) -> FloatArray:
        return _vec(self.acceleration_max_rad_s2, "acceleration_max_rad_s2")

    @property
    def j_max(self) -> FloatArray:
        return _vec(self.jerk_max_rad_s3, "jerk_max_rad_s3")

    @property
    def tau_max(self) -> FloatArray:
        return _vec(self.torque_max_nm, "torque_max_nm")

    def scaled(self, velocity: float, acceleration: float, jerk: float) -> JointLimits:
        """The same limits with velocity/acceleration/jerk scaled by factors in (0, 1]."""
        for name, f in (("velocity", velocity), ("acceleration", acceleration), ("jerk", jerk)):
            if not 0.0 < f <= 1.0:
                raise ValueError(f"{name} scale must be in (0, 1], got {f}")
        return JointLimits(
            position_min_rad=self.position_min_rad,
            position_max_rad=self.position_max_rad,
            velocity_max_rad_s=tuple(float(v) * velocity for v in self.velocity_max_rad_s),
            acceleration_max_rad_s2=tuple(
                float(a) * acceleration for a in self.acceleration_max_rad_s2
            ),
            jerk_max_rad_s3=tuple(float(j) * jerk for j in self.jerk_max_rad_s3),
            torque_max_nm=self.torque_max_nm,
        )

    def clip_position(self, q_rad: npt.ArrayLike, margin_rad: float = 0.0) -> ClipResult:
        """Clip positions of shape (7,) or (T, 7) into [q_min + margin, q_max - margin].

        The input is not modified; ``mask`` marks the joints clipped in any sample.
        """
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape[-1:] != (N_JOINTS,):
            raise ValueError(f"joint positions must end in {N_JOINTS} values, got {q.shape}")
        lo, hi = self.q_min + margin_rad, self.q_max - margin_rad
        out = np.clip(q, lo, hi)
        changed = out != q
        mask = changed.reshape(-1, N_JOINTS).any(axis=0)
        return ClipResult(value=out, mask=mask)

    def clip_symmetric(self, x: npt.ArrayLike, bound: FloatArray) -> ClipResult:
        """Clip ``x`` of shape (..., 7) into [-bound, bound] (velocities, accelerations)."""
        a = np.asarray(x, dtype=np.float64)
        out = np.clip(a, -bound, bound)
        mask = (out != a).reshape(-1, N_JOINTS).any(axis=0)
        return ClipResult(value=out, mask=mask)


PANDA_LIMITS = JointLimits(
    position_min_rad=(-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973),
    position_max_rad=(2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973),
    velocity_max_rad_s=(2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61),
    acceleration_max_rad_s2=(15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0),
    jerk_max_rad_s3=(7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0),
    torque_max_nm=(87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0),
)

# Franka's "ready" pose: the arm bent over the table, hand pointing down.
HOME_RAD = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)
