"""Damped-least-squares inverse kinematics on MuJoCo site Jacobians.

Notation: joint positions ``q`` (7,) [rad]; end-effector pose ``x`` = position ``p`` (3,) [m]
and orientation quaternion (4,) (w, x, y, z); task error ``e`` (3,) position-only or (6,)
position + rotation vector (world frame, weighted by ``orientation_weight_m_rad``);
geometric Jacobian ``J`` (3, 7) or (6, 7) from ``mj_jacSite``.

One iteration (damped least squares, Wampler 1986 / Nakamura-Hanafusa 1986)::

    Δq = J⁺ e + (I - Jᵀ (J Jᵀ)⁻¹ J) k_ns (q_rest - q),   J⁺ = Jᵀ (J Jᵀ + λ² I)⁻¹

scaled so that ``max |Δq| <= max_step_rad`` and projected onto the joint position limits
after every step (so the solution is always inside them). The null-space term keeps the
redundant 4 (or 1) degrees of freedom near a rest posture instead of drifting to a limit.
Joint velocities for a task velocity ``ẋ`` use the same damped inverse: ``q̇ = J⁺ ẋ``.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt

from kobo.common.panda.limits import N_JOINTS, JointLimits
from kobo.common.panda.model import Kinematics

__all__ = ["DampedLeastSquaresIK", "IKResult", "IKSettings", "rotation_error"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class IKSettings:
    damping: float = 0.05  # λ; larger = more robust near singularities, slower convergence
    max_iterations: int = 200  # for a one-shot target
    tolerance_m: float = 1e-4  # position residual that counts as reached
    tolerance_rad: float = 1e-3  # orientation residual that counts as reached
    max_step_rad: float = 0.2  # per iteration, keeps the linearisation honest
    orientation_weight_m_rad: float = 0.3  # metres of error one radian of rotation is worth
    nullspace_gain: float = 0.05  # k_ns, pull toward the rest posture per iteration


@dataclass(frozen=True, slots=True)
class IKResult:
    q_rad: FloatArray  # (7,) inside the position limits
    position_error_m: float
    orientation_error_rad: float  # 0 when no orientation was asked for
    iterations: int
    converged: bool
    jacobian: FloatArray  # (3, 7) or (6, 7) at q_rad (weighted rows for orientation)


def rotation_error(target_wxyz: FloatArray, current_wxyz: FloatArray) -> FloatArray:
    """Rotation vector (3,) [rad] in the world frame that turns ``current`` into ``target``."""
    inv = np.empty(4)
    mujoco.mju_negQuat(inv, current_wxyz)
    err = np.empty(4)
    mujoco.mju_mulQuat(err, target_wxyz, inv)
    if err[0] < 0:  # q and -q are the same rotation: take the short way round
        err = -err
    vel = np.empty(3)
    mujoco.mju_quat2Vel(vel, err, 1.0)
    return vel


def _spd_solve(a: FloatArray, b: FloatArray, ridge: float) -> FloatArray:
    """Solve ``(a + ridge I) x = b`` for symmetric positive (semi)definite ``a`` (n, n).

    MuJoCo's Cholesky on these 3x3 / 6x6 systems is ~10x cheaper per call than
    numpy.linalg.solve, whose Python overhead dominated the 1 kHz loop.
    """
    m = a + ridge * np.eye(a.shape[0])
    mujoco.mju_cholFactor(m, 0.0)
    x = np.empty(a.shape[0])
    mujoco.mju_cholSolve(x, m, b)
    return x


def _unit_quaternion(q: npt.ArrayLike) -> FloatArray:
    a = np.asarray(q, dtype=np.float64)
    n = float(np.linalg.norm(a))
    if a.shape != (4,) or not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"orientation must be a non-zero quaternion (w, x, y, z), got {a}")
    return a / n


class DampedLeastSquaresIK:
    """DLS IK for the end-effector site; owns a private :class:`Kinematics`."""

    def __init__(
        self, kinematics: Kinematics, limits: JointLimits, settings: IKSettings | None = None
    ) -> None:
        self.kin = kinematics
        self.limits = limits
        self.settings = settings or IKSettings()
        self._q_min = limits.q_min
        self._q_max = limits.q_max

    def _error_and_jacobian(
        self, q: FloatArray, p_target: FloatArray, quat_target: FloatArray | None
    ) -> tuple[FloatArray, FloatArray, float, float]:
        pose, jac6 = self.kin.pose_and_jacobian(q)
        e_p = p_target - pose.position_m
        if quat_target is None:
            return e_p, jac6[:3], float(np.linalg.norm(e_p)), 0.0
        e_r = rotation_error(quat_target, pose.orientation_wxyz)
        w = self.settings.orientation_weight_m_rad
        e = np.concatenate([e_p, w * e_r])
        jac = np.vstack([jac6[:3], w * jac6[3:]])
        return e, jac, float(np.linalg.norm(e_p)), float(np.linalg.norm(e_r))

    def _damped_solve(self, jac: FloatArray, rhs: FloatArray) -> FloatArray:
        """``J⁺ rhs = Jᵀ (J Jᵀ + λ² I)⁻¹ rhs`` (7,) for ``rhs`` of J's row count."""
        return jac.T @ _spd_solve(jac @ jac.T, rhs, self.settings.damping**2)

    @staticmethod
    def nullspace(jac: FloatArray, z: FloatArray) -> FloatArray:
        """``(I - Jᵀ (J Jᵀ)⁻¹ J) z`` (7,): the part of ``z`` that does not move the task.

        The projector must be (nearly) exact: the damped one leaks the posture pull into
        the task and stalls convergence at ~λ² k_ns |q_rest - q|.
        """
        return z - jac.T @ _spd_solve(jac @ jac.T, jac @ z, 1e-9)

    def solve(
        self,
        position_m: npt.ArrayLike,
        q_seed_rad: npt.ArrayLike,
        orientation_wxyz: npt.ArrayLike | None = None,
        max_iterations: int | None = None,
        q_rest_rad: npt.ArrayLike | None = None,
    ) -> IKResult:
        """Joint positions (7,) that put the site at ``position_m`` (3,) [and orientation].

        Starts from ``q_seed_rad`` (7,); ``max_iterations`` overrides the settings (use 1-3
        per control cycle when tracking a moving target from the previous solution).
        ``q_rest_rad`` (7,) switches on the null-space pull toward that posture.
        """
        s = self.settings
        p_target = np.asarray(position_m, dtype=np.float64)
        if p_target.shape != (3,) or not np.all(np.isfinite(p_target)):
            raise ValueError(f"target position must be 3 finite numbers, got {p_target}")
        quat = None if orientation_wxyz is None else _unit_quaternion(orientation_wxyz)
        q = np.clip(np.asarray(q_seed_rad, dtype=np.float64), self._q_min, self._q_max)
        if q.shape != (N_JOINTS,):
            raise ValueError(f"seed must have shape ({N_JOINTS},), got {q.shape}")
        q_rest = None if q_rest_rad is None else np.asarray(q_rest_rad, dtype=np.float64)
        n_max = s.max_iterations if max_iterations is None else max_iterations
        e, jac, err_p, err_r = self._error_and_jacobian(q, p_target, quat)
        iterations = 0
        while iterations < n_max and not self._reached(err_p, err_r, quat is not None):
            dq = self._damped_solve(jac, e)
            if q_rest is not None and s.nullspace_gain > 0:
                dq += self.nullspace(jac, s.nullspace_gain * (q_rest - q))
            step = float(np.max(np.abs(dq)))
            if step > s.max_step_rad:
                dq *= s.max_step_rad / step
            q = np.clip(q + dq, self._q_min, self._q_max)
            e, jac, err_p, err_r = self._error_and_jacobian(q, p_target, quat)
            iterations += 1
        return IKResult(
            q_rad=q,
            position_error_m=err_p,
            orientation_error_rad=err_r,
            iterations=iterations,
            converged=self._reached(err_p, err_r, quat is not None),
            jacobian=jac,
        )

    def _reached(self, err_p: float, err_r: float, with_orientation: bool) -> bool:
        s = self.settings
        return err_p <= s.tolerance_m and (not with_orientation or err_r <= s.tolerance_rad)

    def joint_velocity(self, jacobian: FloatArray, task_velocity: npt.ArrayLike) -> FloatArray:
        """``q̇ = J⁺ ẋ`` (7,) for a task velocity ``ẋ`` of the Jacobian's row count."""
        return self._damped_solve(jacobian, np.asarray(task_velocity, dtype=np.float64))
