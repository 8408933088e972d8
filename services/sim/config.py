"""Typed configuration of the simulated Panda (``kobo sim --set key=value``)."""

from __future__ import annotations

from typing import Annotated

import msgspec

from kobo.common.config import Config
from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS, JointLimits

__all__ = ["LimitsConfig", "SimConfig"]

Seven = Annotated[tuple[float, ...], msgspec.Meta(min_length=7, max_length=7)]
Fraction = Annotated[float, msgspec.Meta(gt=0.0, le=1.0)]
_L = PANDA_LIMITS


class LimitsConfig(Config, frozen=True, kw_only=True):
    """Franka's published joint limits (libfranka), each 7 values."""

    position_min_rad: Seven = _L.position_min_rad
    position_max_rad: Seven = _L.position_max_rad
    velocity_max_rad_s: Seven = _L.velocity_max_rad_s
    acceleration_max_rad_s2: Seven = _L.acceleration_max_rad_s2
    jerk_max_rad_s3: Seven = _L.jerk_max_rad_s3
    torque_max_nm: Seven = _L.torque_max_nm
    # fractions of velocity / acceleration / jerk limits the reference may use
    velocity_scale: Fraction = 1.0
    acceleration_scale: Fraction = 1.0
    jerk_scale: Fraction = 1.0
    position_margin_rad: Annotated[float, msgspec.Meta(ge=0.0, le=0.1)] = 0.0  # clip inside

    def hard_limits(self) -> JointLimits:
        """The limits themselves (unscaled): what the actual motion keeps."""
        return JointLimits(
            position_min_rad=self.position_min_rad,
            position_max_rad=self.position_max_rad,
            velocity_max_rad_s=self.velocity_max_rad_s,
            acceleration_max_rad_s2=self.acceleration_max_rad_s2,
            jerk_max_rad_s3=self.jerk_max_rad_s3,
            torque_max_nm=self.torque_max_nm,
        )

    def joint_limits(self) -> JointLimits:
        """The scaled limits the reference generator works within."""
        base = self.hard_limits()
        return base.scaled(self.velocity_scale, self.acceleration_scale, self.jerk_scale)


class SimConfig(Config, frozen=True, kw_only=True):
    """The sim service: physics, control, IK, watchdog, pacing and publishing."""

    physics_dt_s: Annotated[float, msgspec.Meta(gt=0.0, le=0.01)] = 0.001  # 1 kHz
    publish_rate_hz: Annotated[float, msgspec.Meta(ge=100.0, le=1000.0)] = 200.0
    limits: LimitsConfig = msgspec.field(default_factory=LimitsConfig)
    initial_position_rad: Seven = tuple(float(q) for q in HOME_RAD)
    # joint PD with inertia feed-forward: q̈ = q̈_r + ω² e + 2ζω ė (computed torque)
    controller_bandwidth_hz: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 20.0
    controller_damping_ratio: Annotated[float, msgspec.Meta(gt=0.0, le=3.0)] = 1.0
    # damped-least-squares IK
    ik_damping: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.05
    ik_max_iterations: Annotated[int, msgspec.Meta(ge=1, le=10000)] = 200  # one-shot targets
    ik_tracking_iterations: Annotated[int, msgspec.Meta(ge=1, le=100)] = 3  # per cycle
    ik_tolerance_m: Annotated[float, msgspec.Meta(gt=0.0)] = 1e-4
    ik_tolerance_rad: Annotated[float, msgspec.Meta(gt=0.0)] = 1e-3
    ik_nullspace_gain: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.05  # per iteration
    # while tracking task paths: null-space pull toward the rest posture [1/s]; without it
    # pseudo-inverse IK drifts (0.25 rad of joint 1 per circle traced) into the limits
    ik_nullspace_rate_per_s: Annotated[float, msgspec.Meta(ge=0.0, le=50.0)] = 2.0
    ik_rest_position_rad: Seven = tuple(float(q) for q in HOME_RAD)
    ik_orientation_weight_m_rad: Annotated[float, msgspec.Meta(gt=0.0)] = 0.3
    # collision reflex: a reference this far from the measured joints means the arm is held
    # back (tracking errors are ~1e-4 rad in free motion): hold where it is, stop pushing
    reflex_tracking_error_rad: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.05
    # watchdog: used for trajectory commands that carry stale_after_s == 0 (0: never brake)
    watchdog_stale_after_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    # pacing on sim time: at most this many physics steps per wall tick, and backlog beyond
    # max_lag_s is dropped (sim time slips) instead of being raced through after a VM stall
    max_catchup_steps_per_tick: Annotated[int, msgspec.Meta(ge=1, le=10000)] = 25
    max_lag_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.25
    rtf_window_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 2.0
    # control (one holder's commands execute, see kobo.common.control): a holder that has not
    # commanded for control_lease_s while the robot rests loses control to the next taker
    control_lease_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 2.0
    # who may command at all (service names); empty: anyone. Stops are obeyed from these.
    allowed_sources: tuple[str, ...] = ()
