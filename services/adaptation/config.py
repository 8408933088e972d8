"""Typed configuration of the adaptation service (thesis 3.2.1-3.2.2).

:class:`AdaptationConfig` is loaded from defaults, an optional TOML file (table
``[adaptation]``) and ``--set`` overrides (``kobo.common.config``); constraints are msgspec
``Meta`` so a bad value fails at load time with one line. :meth:`AdaptationConfig.adapter`
turns it into the pure :class:`~kobo.services.adaptation.adapter.AdapterConfig`.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from kobo.services.adaptation.adapter import AdapterConfig
from kobo.services.adaptation.temporal import TemporalConfig

__all__ = ["AdaptationConfig"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
UnitOpen = Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)]
PositiveInt = Annotated[int, msgspec.Meta(ge=1)]


class AdaptationConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The adaptation service: modes, eq. 3.1 / 3.4-3.8 parameters, rates, staleness."""

    mode: Literal["none", "spatial", "temporal", "combined"] = "combined"  # at start
    replan_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=200.0)] = 20.0  # at least
    replan_on_prediction: bool = True  # also replan as soon as a new prediction arrives
    prediction_max_age_s: Positive = 0.5  # older predictions are ignored (stale person)
    stale_after_s: Positive = 0.3  # the sim brakes when no newer plan arrives in time
    # spatial deformation (eq. 3.1-3.3)
    eps_o_m: NonNegative = 0.20  # segment-to-particle distance
    eps_w_m: Positive = 0.03  # largest jump of the current point per replan
    goal_tolerance_m: Positive = 0.02  # the deformed motion still ends at its goal
    min_height_m: float = 0.03  # stay above the table
    soft_min_tau_m: Positive = 0.003  # smoothing of eq. 3.3
    max_iterations: PositiveInt = 40  # SLSQP iterations per replan
    max_solve_ms: Positive = 8.0  # SLSQP wall-time budget per replan
    goal_hold_s: NonNegative = 0.5  # constrain the goal this long after arrival, not longer
    time_window_steps: Annotated[int, msgspec.Meta(ge=0)] = 3  # temporal: +- steps compared
    # particles: ignore those backed by < min_support_fraction of their step within the radius
    support_radius_m: Positive = 0.10
    min_support_fraction: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.05
    # temporal scaling (eq. 3.4-3.8)
    stop_distance_m: NonNegative = 0.22  # stop before the path comes this close to a particle
    gamma_opt: Positive = 25.0  # desired slow-down length, scaled phase units (of 100)
    gamma_accel: Positive = 20.0  # acceleration length, scaled phase units at nominal speed
    eps_start: UnitOpen = 0.1  # thesis value
    eps_stop: UnitOpen = 0.1  # thesis value
    clear_hold_s: NonNegative = 0.3  # clear this long before re-accelerating
    # plans received as RobotTrajectory become ProMPs with this weight spread (no library)
    n_basis: Annotated[int, msgspec.Meta(ge=3, le=40)] = 10
    plan_std_m: Positive = 0.08  # prior std of the plan's weights (how far it may deform)
    plan_horizon_s: Positive = 2.0  # length of each streamed plan
    plan_dt_s: Positive = 0.05  # sample spacing of each streamed plan

    def adapter(self) -> AdapterConfig:
        """The pure adapter parameters."""
        return AdapterConfig(
            eps_o_m=self.eps_o_m,
            eps_w_m=self.eps_w_m,
            stop_distance_m=self.stop_distance_m,
            min_height_m=self.min_height_m,
            goal_tolerance_m=self.goal_tolerance_m,
            soft_min_tau_m=self.soft_min_tau_m,
            max_iterations=self.max_iterations,
            max_solve_ms=self.max_solve_ms,
            goal_hold_s=self.goal_hold_s,
            time_window_steps=self.time_window_steps,
            support_radius_m=self.support_radius_m,
            min_support_fraction=self.min_support_fraction,
            plan_dt_s=self.plan_dt_s,
            plan_horizon_s=max(self.plan_horizon_s, self.plan_dt_s),
            temporal=TemporalConfig(
                gamma_opt=self.gamma_opt,
                gamma_accel=self.gamma_accel,
                eps_start=self.eps_start,
                eps_stop=self.eps_stop,
                clear_hold_s=self.clear_hold_s,
            ),
        )
