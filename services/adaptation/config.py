"""Typed configuration of the adaptation (thesis 3.2.1-3.2.2) and of its service.

The algorithm parameters (:class:`AdapterConfig` and its :class:`TemporalConfig`) are pure
data used by the transport-free modules (:mod:`.adapter`, :mod:`.temporal`);
:class:`AdaptationConfig` nests them and adds the wiring (rates, staleness, plans without a
library), as perception's config does. Loaded from defaults, an optional TOML file (table
``[adaptation]``, sub-tables ``[adaptation.adapter]`` and ``[adaptation.adapter.temporal]``)
and ``--set`` overrides (``--set adapter.eps_o_m=0.25``); constraints are msgspec ``Meta``,
so a bad value fails at load time with one line.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from kobo.common.config import Config
from kobo.common.messages import AdaptationMode

__all__ = ["AdaptationConfig", "AdapterConfig", "TemporalConfig"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
UnitOpen = Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)]
PositiveInt = Annotated[int, msgspec.Meta(ge=1)]


class TemporalConfig(Config, frozen=True, kw_only=True):
    """Temporal scaling, eq. 3.4-3.8 (thesis values where it gives them)."""

    duration_s: Positive = 4.0  # nominal ProMP duration (dz_max = 1 / T); the adapter sets it
    gamma_opt: Positive = 25.0  # desired slow-down length, scaled phase units (of 100)
    gamma_accel: Positive = 20.0  # acceleration length, scaled phase units at nominal speed
    eps_start: UnitOpen = 0.1  # eps_start of eq. 3.4 (thesis: 0.1)
    eps_stop: UnitOpen = 0.1  # eps_stop of eq. 3.6-3.8 (thesis: 0.1)
    gamma_min: Positive = 0.5  # slow-downs shorter than this are hard stops
    restop_tolerance: NonNegative = 2.0  # a stop phase moving less keeps the current slow-down
    clear_hold_s: NonNegative = 0.3  # clear this long before re-accelerating (thesis 3.3.4)


class AdapterConfig(Config, frozen=True, kw_only=True):
    """Spatial deformation (eq. 3.1-3.3), the modes' fallbacks and the output plan."""

    eps_o_m: NonNegative = 0.20  # eps_o: minimum segment-to-particle distance
    eps_w_m: Positive = 0.03  # sqrt(eps_w): largest jump of the current point per replan
    stop_distance_m: NonNegative = 0.22  # temporal: stop before the path comes this close
    min_height_m: float = 0.03  # the deformed path stays above the table
    goal_tolerance_m: Positive = 0.02  # the deformed motion still ends at its goal
    soft_min_tau_m: Positive = 0.003  # soft-minimum temperature of eq. 3.3
    max_iterations: PositiveInt = 40  # SLSQP iterations per replan
    # SLSQP wall-time budget per replan (an unfinished solve is used only when it passes
    # the hard constraint check)
    max_solve_ms: Positive = 8.0
    grid_points: Annotated[int, msgspec.Meta(ge=2)] = 30  # phases checked for height/collision
    goal_hold_s: NonNegative = 0.5  # constrain the goal this long after arrival, not longer
    time_window_steps: Annotated[int, msgspec.Meta(ge=0)] = 3  # temporal: +- steps compared
    # particles backed by < min_support_fraction of their step within the radius are ignored
    # (0: constrain every particle, as in the thesis)
    support_radius_m: Positive = 0.10
    min_support_fraction: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.05
    plan_dt_s: Positive = 0.05  # sample spacing of each output plan
    plan_horizon_s: Positive = 2.0  # length of each output plan
    temporal: TemporalConfig = TemporalConfig()

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.plan_horizon_s < self.plan_dt_s:
            raise ValueError("need plan_dt_s <= plan_horizon_s")


class AdaptationConfig(Config, frozen=True, kw_only=True):
    """The adaptation service: the adapter, its mode at start, rates and staleness."""

    mode: AdaptationMode = "combined"  # at start; switchable at run time (adaptation/mode)
    replan_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=200.0)] = 20.0  # at least
    replan_on_prediction: bool = True  # also replan as soon as a new prediction arrives
    prediction_max_age_s: Positive = 0.5  # older predictions are ignored (stale person)
    stale_after_s: Positive = 0.3  # the sim brakes when no newer plan arrives in time
    # plans received as RobotTrajectory become ProMPs with this weight spread (no library)
    n_basis: Annotated[int, msgspec.Meta(ge=3, le=40)] = 10
    plan_std_m: Positive = 0.08  # prior std of the plan's weights (how far it may deform)
    adapter: AdapterConfig = AdapterConfig()
