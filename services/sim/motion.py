"""Jerk-limited reference generation (ruckig) and sampled command paths.

Notation: the reference state ``r = (q_r, q̇_r, q̈_r)``, each (7,), is what the joint
controller tracks; it is only ever changed by ruckig, one control cycle ``Δt`` at a time, so
|q̇_r| <= v_max, |q̈_r| <= a_max and |q⃛_r| <= j_max hold by construction (ruckig's
time-optimal online trajectory generation, Berscheid & Kröger 2021). ruckig (community)
ignores position limits: callers clip targets with :class:`~kobo.common.panda.limits.JointLimits`.

Tracking a timed trajectory (a moving target): every cycle the target handed to ruckig is
the path's state one cycle ahead, ``s(τ + Δt) = (p, ṗ, p̈)``, with ``τ`` the path time now.
Joints are not time-synchronised while tracking (see :meth:`ReferenceGenerator.track`).
On a feasible path the reference then follows it within about one cycle of lag (the PCHIP
acceleration jumps at the knots, which a jerk-limited reference can only approach); after
a jump (a plan that starts elsewhere or faster than the robot moves) ruckig chases the
path time-optimally from the current state and locks on once it has matched its velocity.
We tried intercepting instead (aiming ``d`` ahead, ``d`` the time left in ruckig's last
plan, with ``minimum_duration = d``): it closes a jump faster at first but keeps
re-planning long intercepts near the path, with 10x the error after lock-on, so the simple
one-cycle target is used.

Paths are shape-preserving piecewise-cubic Hermite (PCHIP) interpolants: C¹, and never
overshooting the samples, so a path through clipped samples stays inside the position
limits. Orientation paths are slerp between samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import numpy.typing as npt
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
)
from scipy.interpolate import PchipInterpolator

from kobo.common.errors import KoboError
from kobo.common.panda.limits import N_JOINTS, JointLimits

__all__ = [
    "OrientationPath",
    "PathSample",
    "ReferenceGenerationError",
    "ReferenceGenerator",
    "SampledPath",
    "check_times",
]

FloatArray = npt.NDArray[np.float64]
_TINY = 1e-9  # rad/s, rad/s²: below this a reference rate is round-off


class ReferenceGenerationError(KoboError, RuntimeError):
    """ruckig refused every fallback target (should not happen with clipped inputs)."""


@dataclass(frozen=True, slots=True)
class PathSample:
    position: FloatArray  # (D,)
    velocity: FloatArray  # (D,)
    acceleration: FloatArray  # (D,)


def check_times(times_s: FloatArray) -> None:
    """Raise ValueError unless ``times_s`` (T,) is finite, starts at >= 0 and increases."""
    if times_s.ndim != 1 or times_s.size == 0:
        raise ValueError(f"times_s must have shape (T,) with T >= 1, got {times_s.shape}")
    if not np.all(np.isfinite(times_s)):
        raise ValueError("times_s must be finite")
    if times_s[0] < 0:
        raise ValueError(f"times_s must start at >= 0, got {times_s[0]}")
    if times_s.size > 1 and not np.all(np.diff(times_s) > 0):
        raise ValueError("times_s must be strictly increasing")


class SampledPath:
    """A PCHIP path through timed samples ``times_s`` (T,) and ``values`` (T, D).

    Before the first sample it holds the first value, after the last one the last value,
    both at rest.
    """

    def __init__(self, times_s: npt.ArrayLike, values: npt.ArrayLike) -> None:
        t = np.array(times_s, dtype=np.float64)
        x = np.array(values, dtype=np.float64)
        check_times(t)
        if x.ndim != 2 or x.shape[0] != t.size:
            raise ValueError(f"values must have shape ({t.size}, D), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("path values must be finite")
        self.times_s = t
        self.values = x
        self._zero = np.zeros(x.shape[1])
        if t.size >= 2:
            # PCHIP coefficients c (4, T-1, D): p(t) = Σ_k c[k] (t - t_i)^(3-k) on [t_i, t_i+1].
            # Evaluated by hand below: three scipy PPoly calls cost ~30 µs per cycle.
            self._c = PchipInterpolator(t, x, axis=0).c

    @property
    def start_s(self) -> float:
        return float(self.times_s[0])

    @property
    def end_s(self) -> float:
        return float(self.times_s[-1])

    def sample(self, t_s: float) -> PathSample:
        """Path state at relative time ``t_s``; shapes (D,)."""
        if self.times_s.size < 2 or t_s <= self.start_s or t_s >= self.end_s:
            value = self.values[0] if t_s <= self.start_s else self.values[-1]
            return PathSample(value.copy(), self._zero.copy(), self._zero.copy())
        i = int(np.searchsorted(self.times_s, t_s, side="right")) - 1
        h = t_s - float(self.times_s[i])
        c0, c1, c2, c3 = self._c[:, i, :]
        return PathSample(
            ((c0 * h + c1) * h + c2) * h + c3,
            (3.0 * c0 * h + 2.0 * c1) * h + c2,
            6.0 * c0 * h + 2.0 * c1,
        )


class OrientationPath:
    """Spherical-linear interpolation through timed orientations ``quats_wxyz`` (T, 4).

    On segment i the angular velocity ω_i (3,) [rad/s] (world frame) is constant:
    ``ω_i = log(q_{i+1} q_i⁻¹) / (t_{i+1} - t_i)``; it is zero outside the samples.
    """

    def __init__(self, times_s: npt.ArrayLike, quats_wxyz: npt.ArrayLike) -> None:
        t = np.array(times_s, dtype=np.float64)
        q = np.array(quats_wxyz, dtype=np.float64)
        check_times(t)
        if q.shape != (t.size, 4):
            raise ValueError(f"orientations must have shape ({t.size}, 4), got {q.shape}")
        norms = np.linalg.norm(q, axis=1)
        if not np.all(np.isfinite(norms)) or np.any(norms < 1e-9):
            raise ValueError("orientations must be finite non-zero quaternions")
        q = q / norms[:, None]
        # Same hemisphere as the previous sample, so every segment takes the short way.
        for i in range(1, len(q)):
            if np.dot(q[i], q[i - 1]) < 0:
                q[i] = -q[i]
        self.times_s = t
        self.quats_wxyz = q
        omegas = np.zeros((max(t.size - 1, 0), 3))
        for i in range(t.size - 1):
            inv = np.empty(4)
            mujoco.mju_negQuat(inv, q[i])
            rel = np.empty(4)
            mujoco.mju_mulQuat(rel, q[i + 1], inv)
            mujoco.mju_quat2Vel(omegas[i], rel, float(t[i + 1] - t[i]))
        self._omegas = omegas

    def sample(self, t_s: float) -> tuple[FloatArray, FloatArray]:
        """Orientation (4,) wxyz at ``t_s`` and angular velocity (3,) [rad/s] (world frame)."""
        t = self.times_s
        if t.size < 2 or t_s <= t[0] or t_s >= t[-1]:
            quat = self.quats_wxyz[0] if t_s <= t[0] else self.quats_wxyz[-1]
            return quat.copy(), np.zeros(3)
        i = int(np.searchsorted(t, t_s, side="right")) - 1
        u = (t_s - float(t[i])) / float(t[i + 1] - t[i])
        q0, q1 = self.quats_wxyz[i], self.quats_wxyz[i + 1]
        cos_theta = min(1.0, float(np.dot(q0, q1)))
        theta = float(np.arccos(cos_theta))
        if theta < 1e-9:
            quat = q0.copy()
        else:
            s = float(np.sin(theta))
            quat = (np.sin((1 - u) * theta) / s) * q0 + (np.sin(u * theta) / s) * q1
        return quat, self._omegas[i].copy()


class ReferenceGenerator:
    """ruckig in online mode: advances the reference ``r`` by one cycle per call."""

    def __init__(self, limits: JointLimits, cycle_s: float) -> None:
        self.limits = limits
        self.cycle_s = cycle_s
        self._otg = Ruckig(N_JOINTS, cycle_s)
        self._inp = InputParameter(N_JOINTS)
        self._out = OutputParameter(N_JOINTS)
        self._inp.max_velocity = limits.v_max.tolist()
        self._inp.max_acceleration = limits.a_max.tolist()
        self._inp.max_jerk = limits.j_max.tolist()
        self._v_max = limits.v_max
        self._a_max = limits.a_max
        self._zero = [0.0] * N_JOINTS
        self.time_to_target_s = 0.0  # remaining time of the last plan, from the reference
        self.position = np.zeros(N_JOINTS)
        self.velocity = np.zeros(N_JOINTS)
        self.acceleration = np.zeros(N_JOINTS)
        self.reset(self.position)

    def reset(self, q_rad: npt.ArrayLike) -> None:
        """Put the reference at rest at ``q`` (7,)."""
        self.position = np.array(q_rad, dtype=np.float64)
        self.velocity = np.zeros(N_JOINTS)
        self.acceleration = np.zeros(N_JOINTS)
        self.time_to_target_s = 0.0
        self._otg.reset()

    def _load_current(self) -> None:
        # Round-off residues (|q̇| ~ 1e-16) make ruckig's time synchronisation fail for
        # joints that are at rest on their target: snap them to exact zeros.
        v = np.where(np.abs(self.velocity) < _TINY, 0.0, self.velocity)
        a = np.where(np.abs(self.acceleration) < _TINY, 0.0, self.acceleration)
        self._inp.current_position = self.position.tolist()
        self._inp.current_velocity = v.tolist()
        self._inp.current_acceleration = a.tolist()

    def _take_output(self) -> None:
        # Remaining plan time as seen from the new reference state (one cycle later).
        self.time_to_target_s = max(0.0, float(self._out.trajectory.duration) - self.cycle_s)
        self.position = np.array(self._out.new_position)
        self.velocity = np.array(self._out.new_velocity)
        self.acceleration = np.array(self._out.new_acceleration)

    def track(
        self,
        position: FloatArray,
        velocity: FloatArray,
        acceleration: FloatArray,
        synchronized: bool = True,
    ) -> bool:
        """One cycle toward the target state; True when the target is reached (at rest or
        moving with it). The target must already be inside the position limits.

        ``synchronized``: all joints arrive together (a straight line in joint space, for a
        fixed target). For a moving target pass False, so each joint tracks its own target
        as fast as it can: time synchronisation let one slow joint's profile switch stretch
        every joint's plan, which cost up to 18 mm of end-effector error on a task circle
        (1.5 mm without; ``benchmarks/sim_rtf.py``).
        """
        self._inp.synchronization = Synchronization.Time if synchronized else Synchronization.No
        v = np.clip(velocity, -self._v_max, self._v_max)
        a = np.clip(acceleration, -self._a_max, self._a_max)
        self._load_current()
        self._inp.control_interface = ControlInterface.Position
        self._inp.target_position = position.tolist()
        # A target acceleration near the limits together with a fast target velocity can be
        # unreachable for ruckig; fall back to dropping the acceleration, then the velocity.
        for tv, ta in ((v, a), (v, None), (None, None)):
            self._inp.target_velocity = self._zero if tv is None else tv.tolist()
            self._inp.target_acceleration = self._zero if ta is None else ta.tolist()
            try:
                result = self._otg.update(self._inp, self._out)
            except RuckigError as exc:  # numerical corner cases raise instead of returning
                result = exc
            if result in (Result.Working, Result.Finished):
                self._take_output()
                return bool(result == Result.Finished)
        raise ReferenceGenerationError(f"ruckig rejected the target: {result}")

    def brake(self) -> bool:
        """One cycle of braking to rest (velocity interface, target q̇ = q̈ = 0); True at rest."""
        self._load_current()
        # Every joint stops as fast as its own limits allow: the shortest stop.
        self._inp.synchronization = Synchronization.No
        self._inp.control_interface = ControlInterface.Velocity
        self._inp.target_velocity = self._zero
        self._inp.target_acceleration = self._zero
        try:
            result = self._otg.update(self._inp, self._out)
        except RuckigError as exc:
            raise ReferenceGenerationError(f"ruckig cannot brake: {exc}") from exc
        if result not in (Result.Working, Result.Finished):
            raise ReferenceGenerationError(f"ruckig cannot brake: {result}")
        self._take_output()
        return bool(result == Result.Finished)
