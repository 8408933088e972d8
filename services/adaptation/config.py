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

from typing import Annotated, Literal

import msgspec

from kobo.common.bodies import ArmModel
from kobo.common.config import Config
from kobo.common.messages import AdaptationMode
from kobo.common.ssm import SeparationModel
from kobo.scenarios.pickplace import LAYOUT

__all__ = ["AdaptationConfig", "AdapterConfig", "PersonConfig", "SSMConfig", "TemporalConfig"]

Vec3 = tuple[float, float, float]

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


class PersonConfig(Config, frozen=True, kw_only=True):
    """The person's body (kobo.common.bodies.ArmModel): a fixed shoulder and arm capsules.

    The shoulder is the one of the seated person of the fig. 3.5 layout; a stream that
    carries shoulder markers (WristPose.shoulder_m) overrides it per person.
    """

    shoulder_m: Vec3 = LAYOUT.shoulder
    upper_arm_m: Positive = 0.30
    forearm_m: Positive = 0.27
    hand_m: NonNegative = 0.08
    forearm_radius_m: NonNegative = 0.04
    hand_radius_m: NonNegative = 0.05

    def arm(self) -> ArmModel:
        return ArmModel(
            upper_arm_m=self.upper_arm_m,
            forearm_m=self.forearm_m,
            hand_m=self.hand_m,
            forearm_radius_m=self.forearm_radius_m,
            hand_radius_m=self.hand_radius_m,
        )


class SSMConfig(Config, frozen=True, kw_only=True):
    """Speed and separation monitoring (ISO/TS 15066, kobo.common.ssm) in temporal scaling."""

    enabled: bool = True  # temporal and combined keep separation >= S_p while moving
    human_speed_m_s: NonNegative = 1.6  # v_h, the standard's default
    # T_r: mocap frame + prediction + replan period + one sim command (measured end to end
    # about 0.05-0.1 s; issue 12)
    reaction_time_s: NonNegative = 0.1
    uncertainty_m: NonNegative = 0.02  # Z_d + Z_r: marker noise and tracking error

    def model(self) -> SeparationModel:
        return SeparationModel(
            human_speed_m_s=self.human_speed_m_s,
            reaction_time_s=self.reaction_time_s,
            uncertainty_m=self.uncertainty_m,
        )


class AdapterConfig(Config, frozen=True, kw_only=True):
    """Spatial deformation (eq. 3.1-3.3), the modes' fallbacks and the output plan.

    Distances are surface to surface when ``link_geometry`` is on (robot covering spheres
    against the person's forearm and hand capsules), point to point otherwise (TCP against
    predicted wrists, the thesis' setting).
    """

    eps_o_m: NonNegative = 0.06  # eps_o: minimum clearance of each horizon segment
    eps_w_m: Positive = 0.03  # sqrt(eps_w): largest jump of the current point per replan
    stop_distance_m: NonNegative = 0.08  # temporal: stop before the path comes this close
    link_geometry: bool = True  # constrain the robot's last links and the person's arm
    # eps_o is lowered to the clearance there is now only for the first segments (the
    # present); later segments keep the full eps_o
    relax_segments: Annotated[int, msgspec.Meta(ge=1)] = 3
    # back away (a local path shift) while a person comes closer than this (0 speed: never)
    retreat_below_m: NonNegative = 0.08
    retreat_hysteresis_m: NonNegative = 0.04
    # at least this fast, and as fast as the person closes in up to ssm.human_speed_m_s (no
    # parameter of its own: the cap was eps_w per replan, 0.56 m/s, which a person reaching
    # at 1-1.2 m/s outran -- found on the traces of benchmark seed 14; no value was tuned)
    retreat_speed_m_s: NonNegative = 0.3
    retreat_lookahead_steps: Annotated[int, msgspec.Meta(ge=1)] = 5
    max_phase_lead_s: Positive = 0.3  # the plan may run this far ahead of the observed robot
    safety_stop_s: Positive = 0.4  # time to rest on a safety stop (perception lost)
    # the solver sees at most this many pairs (robot capsule x person capsule) per segment,
    # the nearest; every pair is checked at the result
    prefilter_pairs: Annotated[int, msgspec.Meta(ge=1)] = 48
    # broad phase: pairs farther than eps_o + this from the current path are not
    # constrained; a deformation that moves the path more than this is not used
    prune_margin_m: Positive = 0.25
    # a deformation farther than this from mu_w (squared diagonal Mahalanobis) is rejected
    # as unbounded; the learned refill variance is a few cm, so clearing an arm's capsules
    # takes thousands; the path itself may leave the mean's by at most max_deviation_m
    max_mahalanobis: Positive = 1e5
    max_deviation_m: Positive = 0.30
    # particles merged on a grid of this cell (their capsules grow by the half diagonal);
    # 0: every particle separately
    cluster_cell_m: NonNegative = 0.02
    person: PersonConfig = PersonConfig()
    ssm: SSMConfig = SSMConfig()
    min_height_m: float = 0.03  # the deformed path stays above the table
    goal_tolerance_m: Positive = 0.02  # the deformed motion still ends at its goal
    soft_min_tau_m: Positive = 0.003  # soft-minimum temperature of eq. 3.3
    max_iterations: PositiveInt = 40  # SLSQP iterations per replan
    # Convex QP iterations per replan: a real-time iteration scheme (Diehl et al. 2005).
    # Every iterate from a feasible start is feasible and no farther from the mean, and the
    # next replan starts from this one's result, so the optimisation goes on across
    # replans. Chosen on spatial seeds 100-102 (not reported), 3 against 40: the same
    # separations, pieces and deformations found (418 vs 423 infeasible replans on 101),
    # replan CPU p95 11.2 vs 13.6 ms (median over the seeds); per recorded problem of
    # seeds 100-101, the objective 0.9 % above the converged one at p95.
    max_convex_iterations: PositiveInt = 3
    # solver wall-time budget per replan (an unfinished solve is used only when it passes
    # the hard constraint check; every convex iterate from a feasible start does)
    max_solve_ms: Positive = 8.0
    # "convex": sequential convex programming on the hard pair constraints, a QP per
    # iteration (quadprog), every iterate feasible (spatial._solve_convex; elastic QPs from
    # an infeasible start, no SLSQP after it); "vectorised": precomputed pair geometry,
    # SLSQP on the soft minimum with one constraint (issue 10/12's first speed-up);
    # "reference": the generic per-pair formulation before it, kept as the benchmarks'
    # same-run baseline
    # (benchmarks/adaptation_speed.py). Same problem, same parameters: no parameter was
    # changed for them (the solvers' options -- the convex solver's pair margin and cuts
    # -- were compared on the eq. 3.1 problems of seed 10 only; figures are reported on
    # seeds 0-4)
    solver: Literal["convex", "vectorised", "reference"] = "convex"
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
    # between predictions (a periodic replan that would overlap the next prediction waits
    # for it: services/adaptation/schedule.py)
    replan_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=200.0)] = 20.0
    replan_on_prediction: bool = True  # also replan as soon as a new prediction arrives
    prediction_max_age_s: Positive = 0.5  # older predictions are ignored (stale person)
    stale_after_s: Positive = 0.3  # the sim brakes when no newer plan arrives in time
    # How long a replan's command has the machine to itself before the AdaptedTrajectory's
    # predicted clearance (a figure for people, 1-2 ms) is computed: on 2 cores that
    # computation held up the command's own transport (benchmarks/adaptation_latency.py,
    # command delivery p50 / p99 2.8 / 4.3 ms at 0 against 1.0 / 1.9 ms at 1 ms, separate)
    command_lead_s: Annotated[float, msgspec.Meta(ge=0.0, le=0.05)] = 0.001
    # The learned task-space ProMPs by name: the refill F->E / E->F learned from generated
    # demonstrations (refill_seed), plus the skills of this file (save_promps), if given
    skill_library_path: str = ""
    refill_seed: int = 0
    # A plan without a skill name: "refuse" it (PlanResult failed), or "fit" a ProMP to its
    # samples with the fixed weight spread below (no learned variance: it deforms like a
    # tube of plan_std_m around the samples)
    unnamed_plans: Literal["refuse", "fit"] = "refuse"
    n_basis: Annotated[int, msgspec.Meta(ge=3, le=40)] = 10
    plan_std_m: Positive = 0.08  # prior std of a fitted plan's weights (how far it may deform)
    # Fail safe: a person streams (a wrist sample within person_timeout_s) but perception's
    # token is gone or its prediction older than perception_timeout_s -> temporal scaling to
    # rest, until perception is back
    person_timeout_s: Positive = 1.0
    # perception counts as lost when its newest prediction of a streaming person is older
    # (it predicts at 10 Hz: three missed predictions); its token going counts at once
    perception_timeout_s: Positive = 0.3
    adapter: AdapterConfig = AdapterConfig()
