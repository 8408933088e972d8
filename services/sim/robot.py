"""The simulated Panda: MuJoCo physics, ruckig references, joint control, commands.

Notation (shapes in brackets): joint positions ``q`` (7,) [rad], measured by the physics;
the ruckig reference ``r = (q_r, q̇_r, q̈_r)`` (7,) each (see :mod:`kobo.services.sim.motion`);
the physics step ``Δt`` (``physics_dt_s``, 1 ms). One :meth:`PandaSim.step`:

1. the active motion gives a target state: a clipped joint target, the PCHIP path of a
   joint trajectory one cycle ahead (``τ + Δt``, see :mod:`~kobo.services.sim.motion`), or the
   DLS-IK solution of a task path there (:mod:`~kobo.services.sim.ik`); a streamed trajectory
   that went stale (no newer command within ``stale_after_s``) switches to braking;
2. ruckig advances ``r`` by ``Δt`` toward the target, within v/a/j limits; ``q_r`` is
   clipped to the position limits as a last guard (counted) before it reaches the physics;
3. computed-torque joint PD (``mj_step1`` → ``mj_step2`` so the law sees the current state),
   limited so that the *actual* motion keeps Franka's limits, not only the reference
   (``v̄, ā`` Franka's velocity and acceleration limits, ``q_min, q_max`` the positions)::

       v_d = clip(q̇_r + (ω / 2ζ) (q_r - q), -v_lo, v_hi)           desired velocity
       v_hi = min(v̄, sqrt(2 ā (q_max - q))),  v_lo likewise to q_min   room to stop
       u = clip(q̈_r + 2ζω (v_d - q̇), -ā, ā)                          acceleration
       u = clip(u, (-v_lo - q̇) / Δt, (v_hi - q̇) / Δt)                 next q̇ inside
       τ = M(q) u + c(q, q̇) - f_passive(q, q̇)

   Unsaturated this is exactly ``q̈_r + ω² (q_r - q) + 2ζω (q̇_r - q̇)``; saturated it moves
   no joint faster than ``v̄``, no faster toward a position limit than it can stop at with
   ``ā``, and asks no more than ``ā`` (except to pull a velocity that something else
   raised, e.g. a contact, back under ``v̄``). ``M`` comes from ``mj_mulM``,
   ``c = qfrc_bias`` (Coriolis + gravity) and ``f_passive`` (joint damping + gravity
   compensation of the MJCF); ``τ`` is clipped to Franka's torque limits (the MJCF's
   ``ctrlrange`` too). Before the law had these limits, a TaskTarget into the table wound
   up the tracking error against the contact and released it at 3.5x ``v̄`` (joint 4), and
   ±100 rad targets overshot the position limits by 12.5 mrad. While contacts or joint
   limits are active the constraint forces are solved with the planned torque first and
   the excess velocity taken out (up to three passes); when the arm is held back all the
   same (tracking error above ``reflex_tracking_error_rad``) the sim holds where the arm
   is, like Franka's collision reflex (``reflex_stops``).
4. the measured motion is checked against Franka's limits every step: cycles in which a
   joint's velocity, acceleration or position exceeds them are counted
   (:class:`SimCounters`, ``SimStatus.*_violations``) and the worst ratios kept.

Commands are applied at the current sim time; trajectory times are relative to it.
Not thread-safe: one thread owns a :class:`PandaSim`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
import numpy.typing as npt

from kobo.common import messages as m
from kobo.common.errors import KoboError
from kobo.common.panda.limits import N_JOINTS, JointLimits
from kobo.common.panda.model import Kinematics, Pose, load_model
from kobo.services.sim.config import SimConfig
from kobo.services.sim.ik import DampedLeastSquaresIK, IKResult, IKSettings
from kobo.services.sim.motion import (
    OrientationPath,
    ReferenceGenerationError,
    ReferenceGenerator,
    SampledPath,
)

__all__ = ["InvalidCommandError", "Mode", "PandaSim", "SimCounters"]

FloatArray = npt.NDArray[np.float64]
Mode = Literal["idle", "joint", "task", "braking"]
_ROUND_OFF_RAD = 1e-9
# The law aims this fraction below v̄: the implicit integration of the joint damping makes
# one step's velocity change differ from u Δt by ~1e-4 relative.
_VELOCITY_MARGIN = 1e-3
# Measured excursions smaller than these are round-off, not violations (mrad, 1 %).
_POSITION_TOLERANCE_RAD = 1e-4
_RATE_TOLERANCE = 0.01
_WATCH_SHARE = 0.98  # below this share of every limit a step needs no closer look
_CONSTRAINT_PASSES = 3  # constraint solves per step while contacts or limits are active


class InvalidCommandError(KoboError, ValueError):
    """A command that cannot be executed (wrong shape, non-finite, bad times); one line."""


@dataclass
class SimCounters:
    commands_accepted: int = 0
    commands_rejected: int = 0
    targets_clipped: int = 0  # accepted commands whose target had to be clipped/changed
    reference_clips: int = 0  # cycles where the last guard clipped q_r (should stay 0)
    watchdog_brakes: int = 0
    ik_failures: int = 0  # tracking cycles whose IK did not reach the tolerance
    reference_errors: int = 0  # cycles where ruckig refused every target (then: brake)
    # physics steps whose measured motion exceeded Franka's limits (should stay 0)
    velocity_violations: int = 0
    acceleration_violations: int = 0  # contacts can cause these: impacts are not commanded
    position_violations: int = 0
    reflex_stops: int = 0  # holds because the arm was held back (tracking error too large)
    max_velocity_ratio: float = 0.0  # worst |q̇| / v̄ over the joints since start
    max_position_excess_rad: float = 0.0  # worst excursion beyond a position limit


@dataclass
class _Motion:
    """What the reference is following; ``start_s`` is the sim time of acceptance."""

    mode: Mode
    command_id: int
    start_s: float
    target_q: FloatArray | None = None  # fixed joint target (JointTarget, TaskTarget, hold)
    joint_path: SampledPath | None = None
    task_path: SampledPath | None = None
    orientation_path: OrientationPath | None = None
    stale_after_s: float = 0.0
    ik_q: FloatArray | None = None  # previous IK solution (warm start)

    @property
    def end_s(self) -> float:
        path = self.joint_path or self.task_path
        return self.start_s + (path.end_s if path is not None else 0.0)


def _kind(cmd: m.SimCommand) -> str:
    return type(cmd).__struct_config__.tag.split("@")[0]  # type: ignore[union-attr]


def _joints(mask: npt.NDArray[np.bool_]) -> str:
    return ",".join(str(j + 1) for j in np.flatnonzero(mask))


def _array(nd: m.NDArray, name: str, shape: tuple[int | None, ...]) -> FloatArray:
    try:
        a = np.asarray(nd.to_numpy(), dtype=np.float64)
    except (ValueError, TypeError) as exc:
        raise InvalidCommandError(f"{name}: {exc}") from exc
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    ):
        want = "x".join("T" if s is None else str(s) for s in shape)
        raise InvalidCommandError(f"{name} must have shape ({want}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidCommandError(f"{name} must be finite")
    return a


class PandaSim:
    """In-process simulated Panda; see the package docstring for the API."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = config or SimConfig()
        c = self.config
        self.limits: JointLimits = c.limits.joint_limits()
        self.model = load_model(c.physics_dt_s)
        self.data = mujoco.MjData(self.model)
        self.dt_s = c.physics_dt_s
        self._fk = Kinematics(self.model)
        self.ik = DampedLeastSquaresIK(
            Kinematics(self.model),
            self.limits,
            IKSettings(
                damping=c.ik_damping,
                max_iterations=c.ik_max_iterations,
                tolerance_m=c.ik_tolerance_m,
                tolerance_rad=c.ik_tolerance_rad,
                orientation_weight_m_rad=c.ik_orientation_weight_m_rad,
                nullspace_gain=c.ik_nullspace_gain,
            ),
        )
        self.reference = ReferenceGenerator(self.limits, self.dt_s)
        omega = 2 * np.pi * c.controller_bandwidth_hz
        self._kp = omega**2
        self._kd = 2 * c.controller_damping_ratio * omega
        self._tau_max = self.limits.tau_max
        # Franka's limits (unscaled): what the actual motion must keep, whatever the command
        self.hard_limits: JointLimits = c.limits.hard_limits()
        hard = self.hard_limits
        self._v_bar = hard.v_max * (1.0 - _VELOCITY_MARGIN)
        self._a_bar = hard.a_max
        self._neg_a_bar = -hard.a_max
        self._neg_tau_max = -self._tau_max
        self._v_ratio = self._kp / self._kd  # ω / 2ζ [1/s]: position error -> velocity
        self._inv_dt = 1.0 / self.dt_s
        self._brake_half_step = 0.5 * hard.a_max * self.dt_s  # ā Δt / 2
        self._brake_k = 8.0 / (hard.a_max * self.dt_s**2)  # 8 / (ā Δt²)
        self._inv_v_max = 1.0 / hard.v_max
        self._inv_dv_max = 1.0 / (hard.a_max * self.dt_s * (1.0 + _RATE_TOLERANCE))
        self._hard_q_min, self._hard_q_max = hard.q_min, hard.q_max
        self._reflex_rad = c.reflex_tracking_error_rad
        self._q_min = self.limits.q_min + c.limits.position_margin_rad
        self._q_max = self.limits.q_max - c.limits.position_margin_rad
        self._mu = np.zeros(N_JOINTS)
        self._q_rest = np.array(c.ik_rest_position_rad, dtype=np.float64)
        self._ns_rate = c.ik_nullspace_rate_per_s
        self.counters = SimCounters()
        self._motion = _Motion(mode="idle", command_id=0, start_s=0.0)
        self.reset(c.initial_position_rad)

    # --- state -----------------------------------------------------------------------------
    @property
    def sim_time_s(self) -> float:
        return float(self.data.time)

    @property
    def mode(self) -> Mode:
        return self._motion.mode

    @property
    def command_id(self) -> int:
        return self._motion.command_id

    def position(self) -> FloatArray:
        """Measured joint positions ``q`` (7,) [rad] (a copy)."""
        return np.array(self.data.qpos, dtype=np.float64)

    def velocity(self) -> FloatArray:
        """Measured joint velocities ``q̇`` (7,) [rad/s] (a copy)."""
        return np.array(self.data.qvel, dtype=np.float64)

    def ee_pose(self) -> Pose:
        """End-effector (TCP site) pose at the current joint positions."""
        return self._fk.pose(self.data.qpos)

    def ee_position(self) -> FloatArray:
        """End-effector position (3,) [m] in the base frame."""
        return self.ee_pose().position_m

    def forward_kinematics(self, q_rad: npt.ArrayLike) -> Pose:
        """End-effector pose for any joint positions ``q`` (7,); does not touch the physics."""
        return self._fk.pose(q_rad)

    def state(self, stamp_s: float | None = None) -> m.JointState:
        """The current :class:`~kobo.common.messages.JointState` (``stamp_s`` defaults to now)."""
        pose = self.ee_pose()
        p, quat = pose.position_m, pose.orientation_wxyz
        return m.JointState(
            sim_time_s=self.sim_time_s,
            stamp_s=time.time() if stamp_s is None else stamp_s,
            position_rad=tuple(self.data.qpos.tolist()),
            velocity_rad_s=tuple(self.data.qvel.tolist()),
            acceleration_rad_s2=tuple(self.reference.acceleration.tolist()),
            ee_position_m=(float(p[0]), float(p[1]), float(p[2])),
            ee_orientation_wxyz=(float(quat[0]), float(quat[1]), float(quat[2]), float(quat[3])),
            mode=self.mode,
            command_id=self.command_id,
        )

    def status(self, real_time_factor: float = 0.0) -> m.SimStatus:
        c = self.counters
        return m.SimStatus(
            sim_time_s=self.sim_time_s,
            real_time_factor=real_time_factor,
            mode=self.mode,
            commands_accepted=c.commands_accepted,
            commands_rejected=c.commands_rejected,
            targets_clipped=c.targets_clipped,
            watchdog_brakes=c.watchdog_brakes,
            position_rad=tuple(self.data.qpos.tolist()),
            velocity_violations=c.velocity_violations,
            acceleration_violations=c.acceleration_violations,
            position_violations=c.position_violations,
        )

    # --- control ---------------------------------------------------------------------------
    def reset(self, q_rad: npt.ArrayLike | None = None) -> m.SimStatus:
        """Put the robot at rest at ``q`` (default: the configured initial pose), idle.

        Keeps the sim clock and counters; an out-of-limit ``q`` is clipped (and counted).
        """
        q = np.asarray(self.config.initial_position_rad if q_rad is None else q_rad, float)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise InvalidCommandError(f"reset position must be {N_JOINTS} finite numbers")
        clip = self.limits.clip_position(q, self.config.limits.position_margin_rad)
        if clip.clipped:
            self.counters.targets_clipped += 1
        self.data.qpos[:] = clip.value
        self.data.qvel[:] = 0.0
        self.data.qacc[:] = 0.0
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.reference.reset(clip.value)
        self._motion = _Motion(mode="idle", command_id=0, start_s=self.sim_time_s)
        self._motion.target_q = clip.value.copy()
        return self.status()

    def command(self, cmd: m.SimCommand) -> m.ExecutedCommand:
        """Accept a command now; returns what will be executed, raises InvalidCommandError."""
        try:
            executed = self._accept(cmd)
        except InvalidCommandError:
            self.counters.commands_rejected += 1
            raise
        self.counters.commands_accepted += 1
        if executed.clipped:
            self.counters.targets_clipped += 1
        return executed

    def stop(self, command_id: int = 0) -> m.ExecutedCommand:
        """Brake to rest within the jerk limits (same as a SimStop command)."""
        return self.command(m.SimStop(command_id=command_id))

    def _executed(self, cmd: m.SimCommand, clipped: bool, detail: str) -> m.ExecutedCommand:
        return m.ExecutedCommand(
            command_id=cmd.command_id,
            kind=_kind(cmd),
            clipped=clipped,
            detail=detail,
            sim_time_s=self.sim_time_s,
        )

    def _accept(self, cmd: m.SimCommand) -> m.ExecutedCommand:
        now = self.sim_time_s
        margin = self.config.limits.position_margin_rad
        if isinstance(cmd, m.SimStop):
            self._motion = _Motion(mode="braking", command_id=cmd.command_id, start_s=now)
            return self._executed(cmd, False, "braking to rest")
        if isinstance(cmd, m.JointTarget):
            q = np.asarray(cmd.position_rad, dtype=np.float64)
            if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
                raise InvalidCommandError(f"joint target must be {N_JOINTS} finite numbers")
            clip = self.limits.clip_position(q, margin)
            self._motion = _Motion(
                mode="joint", command_id=cmd.command_id, start_s=now, target_q=clip.value
            )
            detail = f"joints {_joints(clip.mask)} clipped to limits" if clip.clipped else ""
            return self._executed(cmd, clip.clipped, detail)
        if isinstance(cmd, m.JointTrajectory):
            times = _array(cmd.times_s, "times_s", (None,))
            q_path = _array(cmd.positions_rad, "positions_rad", (times.size, N_JOINTS))
            clip = self.limits.clip_position(q_path, margin)
            try:
                path = SampledPath(times, clip.value)
            except ValueError as exc:
                raise InvalidCommandError(str(exc)) from exc
            self._motion = _Motion(
                mode="joint",
                command_id=cmd.command_id,
                start_s=now,
                joint_path=path,
                stale_after_s=cmd.stale_after_s or self.config.watchdog_stale_after_s,
            )
            detail = f"{times.size} samples over {path.end_s:.3f} s"
            if clip.clipped:
                detail += f"; joints {_joints(clip.mask)} clipped to limits"
            return self._executed(cmd, clip.clipped, detail)
        if isinstance(cmd, m.TaskTarget):
            p = np.asarray(cmd.position_m, dtype=np.float64)
            if not np.all(np.isfinite(p)):
                raise InvalidCommandError("task target position must be finite")
            try:
                result = self.ik.solve(
                    p,
                    self.reference.position,
                    orientation_wxyz=cmd.orientation_wxyz,
                    q_rest_rad=self._q_rest,  # the null space keeps the arm near its rest pose
                )
            except ValueError as exc:
                raise InvalidCommandError(str(exc)) from exc
            self._motion = _Motion(
                mode="task", command_id=cmd.command_id, start_s=now, target_q=result.q_rad
            )
            return self._executed(cmd, not result.converged, _ik_detail(result))
        if isinstance(cmd, m.TaskTrajectory):
            times = _array(cmd.times_s, "times_s", (None,))
            x_path = _array(cmd.positions_m, "positions_m", (times.size, 3))
            try:
                path = SampledPath(times, x_path)
                orient = (
                    None
                    if cmd.orientations_wxyz is None
                    else OrientationPath(
                        times, _array(cmd.orientations_wxyz, "orientations_wxyz", (times.size, 4))
                    )
                )
            except ValueError as exc:
                raise InvalidCommandError(str(exc)) from exc
            # Reachability of the first sample decides whether the command is "clipped": a
            # full IK now also gives the tracking IK a converged warm start.
            first_quat = None if orient is None else orient.sample(0.0)[0]
            first = self.ik.solve(
                x_path[0], self.reference.position, first_quat, q_rest_rad=self._q_rest
            )
            self._motion = _Motion(
                mode="task",
                command_id=cmd.command_id,
                start_s=now,
                task_path=path,
                orientation_path=orient,
                stale_after_s=cmd.stale_after_s or self.config.watchdog_stale_after_s,
                ik_q=first.q_rad,
            )
            detail = f"{times.size} samples over {path.end_s:.3f} s; first " + _ik_detail(first)
            return self._executed(cmd, not first.converged, detail)
        raise InvalidCommandError(f"unknown command type {type(cmd).__name__}")

    # --- time ------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps of ``physics_dt_s``."""
        for _ in range(n):
            self._step_once()

    def advance(self, dt_s: float) -> None:
        """Advance the sim clock by ``dt_s`` (rounded to whole physics steps)."""
        self.step(max(0, round(dt_s / self.dt_s)))

    def step_until(self, sim_time_s: float) -> None:
        """Step until the sim clock reaches ``sim_time_s`` (no-op if already past)."""
        n = int(np.ceil((sim_time_s - self.sim_time_s) / self.dt_s - 1e-9))
        self.step(max(0, n))

    def _target(self, motion: _Motion, tau_s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        zero = np.zeros(N_JOINTS)
        if motion.joint_path is not None:
            s = motion.joint_path.sample(tau_s)
            return s.position, s.velocity, s.acceleration
        if motion.task_path is not None:
            return self._task_target(motion, tau_s)
        assert motion.target_q is not None
        return motion.target_q, zero, zero

    def _task_target(
        self, motion: _Motion, tau_s: float
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        assert motion.task_path is not None and motion.ik_q is not None
        s = motion.task_path.sample(tau_s)
        quat = None
        xdot = s.velocity
        if motion.orientation_path is not None:
            quat, omega = motion.orientation_path.sample(tau_s)
            w = self.config.ik_orientation_weight_m_rad
            xdot = np.concatenate([s.velocity, w * omega])
        result = self.ik.solve(
            s.position,
            motion.ik_q,
            orientation_wxyz=quat,
            max_iterations=self.config.ik_tracking_iterations,
            # No per-iteration posture pull here (q_rest None): k_ns per cycle would move the
            # target through the null space at ~k_ns/Δt without ruckig knowing; the pull is
            # added below as a rate instead.
            q_rest_rad=None,
        )
        if not result.converged:
            self.counters.ik_failures += 1
        # Posture regulation in the null space, as a velocity that ruckig is told about:
        # q̇_ns = (I - J⁺J) k (q_rest - q). It keeps repeated motions from drifting.
        qd_ns = self.ik.nullspace(result.jacobian, self._ns_rate * (self._q_rest - result.q_rad))
        q = np.clip(result.q_rad + qd_ns * self.dt_s, self._q_min, self._q_max)
        motion.ik_q = q
        qd = self.ik.joint_velocity(result.jacobian, xdot) + qd_ns
        # At a limit, a velocity pointing outward would carry the reference past it.
        qd[(q <= self._q_min) & (qd < 0)] = 0.0
        qd[(q >= self._q_max) & (qd > 0)] = 0.0
        return q, qd, np.zeros(N_JOINTS)

    def _step_once(self) -> None:
        motion = self._motion
        now = self.sim_time_s
        streamed = motion.joint_path is not None or motion.task_path is not None
        if streamed and motion.stale_after_s > 0 and now - motion.start_s > motion.stale_after_s:
            # No newer command arrived in time: the commander is gone or stuck.
            self.counters.watchdog_brakes += 1
            motion = self._motion = _Motion(
                mode="braking", command_id=motion.command_id, start_s=now
            )
        ref = self.reference
        try:
            if motion.mode == "braking":
                if ref.brake():
                    self._hold(motion.command_id)
            else:
                # The state the path has when the new reference holds (one cycle ahead).
                q_t, qd_t, qdd_t = self._target(motion, now + self.dt_s - motion.start_s)
                moving = motion.joint_path is not None or motion.task_path is not None
                reached = ref.track(q_t, qd_t, qdd_t, synchronized=not moving)
                if reached and motion.mode != "idle" and now + self.dt_s >= motion.end_s:
                    self._hold(motion.command_id)
        except ReferenceGenerationError:
            # Not seen in testing; if ruckig ever refuses, stop safely instead of crashing
            # the physics loop: brake, and if even braking fails, hold where the robot is.
            self.counters.reference_errors += 1
            if motion.mode == "braking":
                ref.reset(self.data.qpos)
                self._hold(motion.command_id)
            else:
                self._motion = _Motion(mode="braking", command_id=motion.command_id, start_s=now)
        if float(np.abs(ref.position - self.data.qpos).max()) > self._reflex_rad:
            # The arm is held back (a contact: the table, itself): like Franka's collision
            # reflex, stop pushing -- hold where it is instead of winding up the error.
            self.counters.reflex_stops += 1
            ref.reset(self.data.qpos)
            self._hold(motion.command_id)
        q_r = ref.position
        qd_r = ref.velocity
        outside = (q_r < self._q_min) | (q_r > self._q_max)
        if outside.any():
            # ruckig ignores position limits; never let an overshoot reach the physics.
            # Arriving at a target on the limit lands within round-off of it: not counted.
            overshoot = np.maximum(self._q_min - q_r, q_r - self._q_max).max()
            if overshoot > _ROUND_OFF_RAD:
                self.counters.reference_clips += 1
            q_r = np.clip(q_r, self._q_min, self._q_max)
            qd_r = np.where(outside, 0.0, qd_r)
        self._control(q_r, qd_r, ref.acceleration)

    def _hold(self, command_id: int) -> None:
        self._motion = _Motion(
            mode="idle",
            command_id=command_id,
            start_s=self.sim_time_s,
            target_q=np.clip(self.reference.position, self._q_min, self._q_max),
        )

    def _control(self, q_r: FloatArray, qd_r: FloatArray, qdd_r: FloatArray) -> None:
        # ufuncs on precomputed constants only: np.clip's Python wrapper and the limits'
        # array properties cost more than the law itself at 1 kHz
        d = self.data
        mujoco.mj_step1(self.model, d)
        q, qd = d.qpos, d.qvel
        v_hi = self._stop_speed(np.subtract(self._q_max, q))
        v_lo = self._stop_speed(np.subtract(q, self._q_min))
        np.negative(v_lo, out=v_lo)  # the lower bound, <= 0
        v_d = np.minimum(np.maximum(qd_r + self._v_ratio * (q_r - q), v_lo), v_hi)
        u = np.minimum(np.maximum(qdd_r + self._kd * (v_d - qd), self._neg_a_bar), self._a_bar)
        u = np.minimum(np.maximum(u, (v_lo - qd) * self._inv_dt), (v_hi - qd) * self._inv_dt)
        d.ctrl[:] = self._torque(u)
        for _ in range(_CONSTRAINT_PASSES if d.nefc else 0):
            # Contacts and joint-limit constraints add forces the law above did not see (an
            # arm pressed on the table, a link on the base). Solve them with this torque and
            # take out whatever would carry the next velocity outside the bounds; the
            # constraint forces answer the change, hence a few passes.
            mujoco.mj_fwdActuation(self.model, d)
            mujoco.mj_fwdAcceleration(self.model, d)
            mujoco.mj_fwdConstraint(self.model, d)
            qd_next = qd + d.qacc * self.dt_s
            excess = qd_next - np.minimum(np.maximum(qd_next, v_lo), v_hi)
            if not excess.any():
                break
            u = u - excess * self._inv_dt
            d.ctrl[:] = self._torque(u)
        qd_before = qd.copy()
        mujoco.mj_step2(self.model, d)
        self._check_limits(qd_before)

    def _stop_speed(self, room_rad: FloatArray) -> FloatArray:
        """Fastest speed (7,), at most v̄, from which braking at ā in steps of Δt stops
        within ``room`` (a fresh array; ``room`` is overwritten).

        n steps of braking from v = n ā Δt cover ā Δt² n (n + 1) / 2, hence
        v = (ā Δt / 2) (sqrt(1 + 8 room / (ā Δt²)) - 1); the continuous sqrt(2 ā room)
        would ask for more than ā in the last steps before a limit.
        """
        room = np.maximum(room_rad, 0.0, out=room_rad)
        np.multiply(room, self._brake_k, out=room)
        room += 1.0
        np.sqrt(room, out=room)
        room -= 1.0
        room *= self._brake_half_step
        return np.minimum(room, self._v_bar, out=room)

    def _torque(self, u: FloatArray) -> FloatArray:
        """τ = M(q) u + c(q, q̇) - f_passive, clipped to the torque limits."""
        d = self.data
        mujoco.mj_mulM(self.model, d, self._mu, u)
        tau: FloatArray = self._mu + d.qfrc_bias - d.qfrc_passive
        return np.minimum(np.maximum(tau, self._neg_tau_max), self._tau_max, out=tau)

    def _check_limits(self, qd_before: FloatArray) -> None:
        """Count steps whose measured motion exceeded Franka's limits (see step 4).

        One reduction per step in the common case: each quantity as a share of its limit
        (velocity, velocity change per step, position excess per tolerance); only a step
        above ``_WATCH_SHARE`` of a limit is looked at in detail (the worst velocity ratio
        is thus kept from 0.98 up).
        """
        d = self.data
        v_share = np.multiply(np.abs(d.qvel), self._inv_v_max)
        share = np.maximum(v_share, np.multiply(np.abs(d.qvel - qd_before), self._inv_dv_max))
        excess = np.maximum(self._hard_q_min - d.qpos, d.qpos - self._hard_q_max)
        np.maximum(share, excess * (1.0 / _POSITION_TOLERANCE_RAD), out=share)
        if float(share.max()) <= _WATCH_SHARE:
            return
        c = self.counters
        v_ratio = float(v_share.max())
        c.max_velocity_ratio = max(c.max_velocity_ratio, v_ratio)
        if v_ratio > 1.0:
            c.velocity_violations += 1
        if float(np.multiply(np.abs(d.qvel - qd_before), self._inv_dv_max).max()) > 1.0:
            c.acceleration_violations += 1
        worst = float(excess.max())
        c.max_position_excess_rad = max(c.max_position_excess_rad, worst)
        if worst > _POSITION_TOLERANCE_RAD:
            c.position_violations += 1


def _ik_detail(result: IKResult) -> str:
    text = f"ik residual {result.position_error_m * 1e3:.2f} mm"
    if result.orientation_error_rad:
        text += f", {np.degrees(result.orientation_error_rad):.2f} deg"
    text += f" after {result.iterations} iterations"
    return text if result.converged else text + " (target not reachable: closest pose used)"
