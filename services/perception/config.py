"""Typed configuration of human-motion perception (thesis section 3.2.3) and its service.

The algorithm parameters (:class:`TrackerConfig` and its parts) are pure data used by the
transport-free modules; :class:`PerceptionServiceConfig` adds the wiring (rates, state
directory, bounds). Every field has a unit in its name and a one-line comment; constraints
are msgspec ``Meta`` so a bad TOML value or ``--set`` override fails at load time.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from kobo.common.config import Config

__all__ = [
    "BeliefConfig",
    "GateConfig",
    "GoalModelConfig",
    "PerceptionServiceConfig",
    "PredictionConfig",
    "TrackerConfig",
    "ZeroVelocityConfig",
]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
UnitOpen = Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
PositiveInt = Annotated[int, msgspec.Meta(ge=1)]


class GateConfig(Config, frozen=True, kw_only=True):
    """Rejection of physically impossible wrist samples (NaN, teleports, time going back)."""

    max_speed_m_s: Positive = 5.0  # no human wrist moves faster than this
    jump_tolerance_m: NonNegative = 0.05  # marker-noise allowance on top of max_speed * dt
    gap_reset_s: Positive = 0.5  # after a gap this long the velocity window restarts


class ZeroVelocityConfig(Config, frozen=True, kw_only=True):
    """Zero-velocity point detection: speed below a threshold for a minimum time."""

    window_s: Positive = 0.25  # sliding least-squares window of the velocity estimate
    min_window_samples: Annotated[int, msgspec.Meta(ge=2)] = 5  # fewer: speed is unknown
    speed_threshold_m_s: Positive = 0.12  # a stop begins below this smoothed speed
    exit_speed_m_s: Positive = 0.2  # and ends above this one (hysteresis against noise)
    min_duration_s: Positive = 0.3  # a stop this long yields one zero-velocity point

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.exit_speed_m_s < self.speed_threshold_m_s:
            raise ValueError("exit_speed_m_s must be >= speed_threshold_m_s")


class GoalModelConfig(Config, frozen=True, kw_only=True):
    """Incremental GMM over zero-velocity points (eq. 3.9-3.11)."""

    init_std_m: Positive = 0.04  # Sigma_init = init_std_m^2 I of a new goal (eq. 3.11)
    floor_std_m: Positive = 0.01  # variance floor keeping every Sigma_k positive definite
    novelty_quantile: UnitOpen = 0.99  # P_new as a chi-square(3) quantile of the distance
    min_support: NonNegative = 3.0  # s_k^min: goals below it after the lifetime are outliers
    lifetime_points: PositiveInt = 20  # zero-velocity points a goal gets to reach s_k^min
    max_goals: PositiveInt = 32  # hard bound on K


class BeliefConfig(Config, frozen=True, kw_only=True):
    """Belief over the current goal (eq. 3.12-3.13) and goal transitions (eq. 3.14-3.15)."""

    diffusion_m2_s: Positive = 2.4e-3  # sigma_k^2 = D dt of eq. 3.13 (4 mm per frame at 150 Hz)
    prior_mix: Fraction = 0.02  # per frame, blend b_t with the transition prior (re-decide)
    transition_decay: Fraction = 0.1  # beta of eq. 3.15
    transition_floor: Fraction = 0.05  # share of a uniform prior: no transition impossible
    min_speed_m_s: NonNegative = 0.05  # below it a frame says nothing about the goal
    capture_radius_m: NonNegative = 0.05  # near a goal only moving away from it counts


class PredictionConfig(Config, frozen=True, kw_only=True):
    """M particles rolled S steps ahead towards sampled goals."""

    particles: PositiveInt = 50  # M
    steps: PositiveInt = 20  # S
    dt_s: Positive = 0.05  # time between predicted steps
    reach_speed_m_s: Positive = 0.5  # prior of the learned typical reach speed
    dwell_s: NonNegative = 0.5  # prior of the learned mean stay at a goal
    speed_learning_rate: Fraction = 0.02  # EMA rate of the reach speed while moving
    dwell_learning_rate: Fraction = 0.2  # EMA rate of the stay duration per stop
    speed_spread: NonNegative = 0.2  # log-normal spread of particle speeds
    position_noise_m: NonNegative = 0.004  # random-walk noise per step


class TrackerConfig(Config, frozen=True, kw_only=True):
    """Everything one subject's :class:`kobo.services.perception.Perception` needs."""

    gate: GateConfig = GateConfig()
    zero_velocity: ZeroVelocityConfig = ZeroVelocityConfig()
    goals: GoalModelConfig = GoalModelConfig()
    belief: BeliefConfig = BeliefConfig()
    prediction: PredictionConfig = PredictionConfig()
    seed: int = 0  # of the particle sampler


class PerceptionServiceConfig(Config, frozen=True, kw_only=True):
    """The perception service: per subject wrist in; goals, belief, prediction out."""

    tracker: TrackerConfig = TrackerConfig()
    prediction_rate_hz: Positive = 10.0  # HumanPrediction per subject (on the mocap clock)
    publish_belief: bool = True  # GoalBelief every processed frame
    state_dir: str = "runs/perception"  # goal models persisted here, one file per subject
    persist_interval_s: NonNegative = 1.0  # at most one save per subject this often
    max_subjects: PositiveInt = 64  # frames of further subjects are dropped and counted
    # a subject without a frame this long makes room for a new one when max_subjects are
    # tracked (its state is saved first): strangers cannot lock real people out
    subject_idle_s: Positive = 10.0
    poll_timeout_s: Positive = 0.1  # main-loop wait for fresh frames
