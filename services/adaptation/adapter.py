"""Online adaptation of one executed task-space ProMP to predicted people (thesis 3.2.1-3.2.2).

One :class:`Adapter` follows one motion (a :class:`~.promp_task.TaskProMP`) from phase 0
to 1. Each :meth:`Adapter.replan` advances the phase ``z`` to the current time (eq. 3.5),
turns the newest human predictions (``M`` particles x ``S`` steps, eq. 3.14-3.15) into the
obstacles ``O_t`` of the horizon segments, and adapts according to the mode:

``none``
    the ProMP mean at nominal speed (the thesis' mode N).
``spatial``
    deform the weights (eq. 3.1-3.3, :mod:`.spatial`); when infeasible, stop (hard stop of
    the temporal scaler) and re-accelerate once a deformation is feasible again (mode D);
    stopped on a path a retreat shifted, relax it towards the mean meanwhile.
``temporal``
    keep the path, scale the phase velocity (eq. 3.4-3.8, :mod:`.temporal`) (mode T).
``combined``
    deform; when infeasible, scale time along the last feasible path (thesis future work);
    a path that a retreat shifted is not one: it is first relaxed towards the mean, as in
    ``temporal``.

Horizon: prediction step ``s`` at time ``tau_s`` after now (``tau_1 < ... < tau_S``) is
matched with the robot's planned point at ``tau_s``; segment ``s`` joins the planned points
at ``tau_{s-1}`` and ``tau_s`` (``tau_0 = 0``, the robot now) and must keep ``eps_o`` from
the particles of step ``s`` (``O_t`` of eq. 3.1). Temporal scaling looks for the first
horizon step at which the robot, going on at full speed, would be within ``stop_distance_m``
of a particle of the steps around that time (:func:`timed_distances`), and stops one step
before it (:func:`~.temporal.stop_phase`). Both ignore the horizon ``goal_hold_s`` after the
motion reaches its goal (the robot leaves then) and particles without support
(:func:`supported_particles`); a person closer than ``eps_o`` already only forbids getting
closer still.

Body geometry (``link_geometry``, issue 10): the person is the forearm and hand capsules
around each predicted wrist (:class:`kobo.common.bodies.ArmModel`, the shoulder fixed per
person or carried by the stream), the robot a few spheres covering its last links and gripper
that move with the TCP (:mod:`.links`); every distance above is then a clearance, surface to
surface. Without it, points against the TCP (the thesis).

Speed and separation monitoring (``ssm``, ISO/TS 15066, :mod:`kobo.common.ssm`): each replan
computes the clearance now (robot spheres against the capsules of the first prediction step)
and the protective separation distance ``S_p`` for the robot's speed towards the person; in
``temporal`` and ``combined`` the phase velocity is capped so that ``S_p`` stays below the
clearance (at rest when even a stopped robot would be too close).

Closed loop: :meth:`Adapter.replan` takes the robot's observed TCP (from joint states) and
projects it onto the path; the plan's phase may run at most ``max_phase_lead_s`` (nominal
time) ahead of it, so a lagging robot is waited for instead of left behind.

Safety stop: ``replan(..., safety="why")`` brings the motion to rest by temporal scaling
within about ``safety_stop_s`` and holds it there; the first replan without a reason lets it
accelerate again (eq. 3.4's accelerating branch).

Arrival: a motion is done when its phase has run out *and* its path ends within
``goal_tolerance_m`` of the demonstrated goal. A retreat near the end moves the end with the
path; the robot then goes back to the goal (relaxing towards the mean, as far as the person
allows) before the motion counts as arrived and the next one starts from its own start.

The output :class:`AdaptedPlan` samples the rest of the motion every ``plan_dt_s`` up to
``plan_horizon_s`` (times relative to now, shape (T,), positions shape (T, 3)).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import msgspec
import numpy as np
import numpy.typing as npt

from kobo.common.blas import one_blas_thread
from kobo.common.bodies import segment_distances, vector_lengths
from kobo.common.messages import ADAPTATION_MODES, AdaptationMode
from kobo.common.panda.limits import PANDA_LIMITS
from kobo.common.promp.task import TaskProMP
from kobo.common.ssm import max_speed_fraction, protective_distance_m
from kobo.services.adaptation.config import AdapterConfig
from kobo.services.adaptation.links import LinkModel, tcp_only
from kobo.services.adaptation.spatial import (
    DeformationProblem,
    DeformationResult,
    current_clearance,
    deform,
    with_eps_o,
)
from kobo.services.adaptation.temporal import TemporalScaler, stop_phase

__all__ = [
    "AdaptedPlan",
    "Adapter",
    "Person",
    "Prediction",
    "bounded_clearances",
    "cluster_particles",
    "merge_predictions",
    "supported_particles",
    "timed_clearances",
    "timed_distances",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Prediction:
    """Predicted particles of one person: ``times_s`` (S,) absolute, ``particles_m`` (M, S, 3).

    ``shoulder_m`` (3,): the person's shoulder when the stream carries it (else the
    configured one of a seated person).
    """

    times_s: FloatArray
    particles_m: FloatArray
    shoulder_m: FloatArray | None = None

    def __post_init__(self) -> None:
        t, p = self.times_s, self.particles_m
        if t.ndim != 1 or p.ndim != 3 or p.shape[1] != t.shape[0] or p.shape[2] != 3:
            raise ValueError(f"prediction shapes disagree: times {t.shape}, particles {p.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ValueError("prediction has non-finite values")


_FAR_M = 1e3  # where discarded particles are parked (no constraint is ever active there)
# float64 elements per temporary plane of supported_particles: under glibc's 128 kB mmap
# threshold; 8k-32k cost about the same on the shared-space bench's seed-100 states, 4k
# twice as much (more numpy calls), one 50k plane 3-4x (issue 12)
_PLANE_ELEMENTS = 16_000


def cluster_particles(particles_m: FloatArray, cell_m: float) -> tuple[FloatArray, float]:
    """Particles merged per step on a grid of ``cell_m`` cubes, shape (S, P', 3) with P' <= P.

    Every particle is within ``cell_m * sqrt(3) / 2`` (returned) of its cell's centre, so a
    constraint on the centres with that much more clearance holds for every particle --
    the thesis' "every particle constrained", at a fraction of the pairs (particles crowd
    around a few goals). Steps with fewer occupied cells are padded with centres parked far
    away (no constraint is ever active there; the minimum over a step is unchanged).
    ``cell_m <= 0`` returns the particles unchanged.
    """
    if cell_m <= 0.0:
        return particles_m, 0.0
    S = particles_m.shape[0]
    cells = np.floor(particles_m / cell_m).astype(np.int64)  # (S, P, 3)
    # One int64 key per (step, cell), ordered as the rows (step, cx, cy, cz): a 1-D unique
    # (a sort of S P numbers) instead of np.unique(axis=0) on rows, several times dearer.
    low = cells.reshape(-1, 3).min(axis=0)
    span = cells.reshape(-1, 3).max(axis=0) - low + 1  # (3,)
    rel = cells - low
    key = ((np.arange(S)[:, None] * span[0] + rel[..., 0]) * span[1] + rel[..., 1]) * span[2] + rel[
        ..., 2
    ]
    ordered = np.sort(key.reshape(-1))  # numpy 2's hash-based np.unique costs 10x a sort here
    unique = ordered[np.concatenate([[True], ordered[1:] != ordered[:-1]])]
    unique, cz = np.divmod(unique, span[2])
    unique, cy = np.divmod(unique, span[1])
    step, cx = np.divmod(unique, span[0])
    counts = np.bincount(step, minlength=S)  # sorted by step, every step present
    width = int(counts.max())
    first = np.concatenate([[0], np.cumsum(counts)[:-1]])  # (S,) first row of each step
    slot = first[:, None] + np.minimum(np.arange(width)[None, :], counts[:, None] - 1)
    out = np.stack([cx[slot], cy[slot], cz[slot]], axis=-1) + low  # (S, width, 3)
    centres = (out.astype(np.float64) + 0.5) * cell_m
    # The padding is parked far away: a copy of a step's first centre gave the solver the
    # same pair rows twice (28 % of its rows in the shared-space bench, issue 10).
    centres[np.arange(width)[None, :] >= counts[:, None]] = _FAR_M
    return centres, 0.5 * math.sqrt(3.0) * cell_m


def supported_particles(
    obstacles_m: FloatArray, radius_m: float, min_fraction: float
) -> FloatArray:
    """Particles backed by at least ``min_fraction`` of their step's particles, (S, P, 3).

    M particles are a sample of where the person may be; the thesis constrains every one.
    A handful of particles that sampled an unlikely next goal then block the robot for
    good (a goal the person visits once a cycle is "predicted" in almost every horizon).
    A particle is kept when at least ``min_fraction`` of the particles of its step lie
    within ``radius_m`` of it (itself included) -- a density (chance-constraint) filter;
    the person's current surroundings, where all particles start, are always kept.
    Discarded particles are replaced by a kept one of the same step (the minimum over the
    step is unchanged), or parked far away when a step keeps none. Shape is preserved.
    """
    if min_fraction <= 0.0 or obstacles_m.shape[1] == 0:
        return obstacles_m
    S, P, _ = obstacles_m.shape
    need = max(int(np.ceil(min_fraction * P)), 1)
    keep = np.empty((S, P), dtype=bool)
    # Per-axis (s, P, P) planes: no (S, P, P, 3) difference array and no einsum (a
    # reduction over a length-3 axis is several times slower, as in geometry.closest_points).
    # A few steps at a time, squared and summed in place: planes under 128 kB (glibc's
    # mmap threshold) come from the heap; the whole (20, 50, 50) at once were fresh pages
    # on every call, 3-4x the arithmetic (the largest fixed cost of a replan, issue 12).
    chunk = max(_PLANE_ELEMENTS // max(P * P, 1), 1)
    r2 = radius_m**2
    for s0 in range(0, S, chunk):
        x, y, z = (obstacles_m[s0 : s0 + chunk, :, k] for k in range(3))
        dx = x[:, :, None] - x[:, None, :]
        dy = y[:, :, None] - y[:, None, :]
        dz = z[:, :, None] - z[:, None, :]
        dx *= dx
        dy *= dy
        dz *= dz
        dx += dy
        dx += dz  # the same sums, in the same order, as dx * dx + dy * dy + dz * dz
        keep[s0 : s0 + chunk] = np.count_nonzero(dx <= r2, axis=2) >= need
    if np.all(keep):
        return obstacles_m
    first = np.argmax(keep, axis=1)  # the first kept particle of each step
    stand_in = obstacles_m[np.arange(S), first]  # (S, 3)
    out = np.asarray(np.where(keep[:, :, None], obstacles_m, stand_in[:, None, :]), np.float64)
    out[~keep.any(axis=1)] = _FAR_M
    return out


def timed_distances(path_m: FloatArray, obstacles_m: FloatArray, window_steps: int) -> FloatArray:
    """Distance of each planned point to the particles of the steps around its time.

    Args:
        path_m: the robot at ``[now, tau_1, ..., tau_S]``, shape (S + 1, 3).
        obstacles_m: particles per step, shape (S, P, 3).
        window_steps: particles of steps ``s - w .. s + w`` count for point ``s`` (timing
            of the prediction is uncertain); point 0 (now) uses steps ``1 .. 1 + w``.

    Returns:
        Minimum distances, shape (S + 1,).
    """
    S = obstacles_m.shape[0]
    diff = path_m[:, None, None, :] - obstacles_m[None, :, :, :]  # (S + 1, S, P, 3)
    d = np.sqrt(np.einsum("tspd,tspd->tsp", diff, diff)).min(axis=2)  # (S + 1, S)
    point = np.arange(S + 1)[:, None]
    step = np.arange(1, S + 1)[None, :]
    near_in_time = np.abs(step - np.maximum(point, 1)) <= window_steps
    out: FloatArray = np.where(near_in_time, d, np.inf).min(axis=1)
    return out


def _merge_blocks(
    predictions: Sequence[Prediction], now_s: float
) -> tuple[FloatArray, list[tuple[FloatArray, Prediction]]] | None:
    """``tau`` (S,) and, per person, its particles on that grid (S, M, 3)."""
    future = [(p, p.times_s - now_s) for p in predictions]
    future = [(p, tau) for p, tau in future if np.any(tau > 0.0)]
    if not future:
        return None
    _ref, ref_tau = max(future, key=lambda item: int(np.sum(item[1] > 0.0)))
    keep = ref_tau > 0.0
    tau = ref_tau[keep]
    blocks = []
    for p, p_tau in future:
        idx = np.abs(p_tau[None, :] - tau[:, None]).argmin(axis=1)  # (S,)
        blocks.append((np.transpose(p.particles_m[:, idx, :], (1, 0, 2)), p))  # (S, M, 3)
    return tau, blocks


def _sweep_m(path_m: FloatArray) -> float:
    """Half the longest step of the path ``path_m`` (T, 3): the motion within a segment."""
    return 0.5 * float(np.max(np.linalg.norm(np.diff(path_m, axis=0), axis=1), initial=0.0))


def bounded_clearances(
    r0: FloatArray,
    r1: FloatArray,
    r_radius: FloatArray,
    h0: FloatArray,
    h1: FloatArray,
    h_radius: FloatArray,
    exact_below_m: float,
    exact_min: bool = False,
) -> FloatArray:
    """Capsule clearances, exact where they may lie below ``exact_below_m``, shape (...).

    All inputs broadcast (axes (..., 3) and radii (...)). A cheap lower bound -- centre
    distance minus half lengths and radii -- decides where the exact distance is needed;
    elsewhere the bound itself is returned, which is above ``exact_below_m`` (so every
    comparison with a threshold up to it comes out the same). Most pairs are far apart:
    this keeps a replan to a few thousand exact pair distances.

    ``exact_min``: only the overall minimum is wanted exactly. The threshold is lowered to
    the exact clearance of the pair with the smallest bound (no pair whose bound is above
    it can be closer), which leaves a handful of exact pairs instead of every pair within
    ``exact_below_m``.
    """
    # Centres and half lengths on the inputs' own (small) shapes, then one broadcast.
    rc, hc = 0.5 * (r0 + r1), 0.5 * (h0 + h1)
    r_half = 0.5 * vector_lengths(r1 - r0)
    h_half = 0.5 * vector_lengths(h1 - h0)
    dx = rc[..., 0] - hc[..., 0]
    dy = rc[..., 1] - hc[..., 1]
    dz = rc[..., 2] - hc[..., 2]
    terms = (r_half, h_half, r_radius, h_radius)
    if np.broadcast_shapes(dx.shape, *(np.shape(x) for x in terms)) == dx.shape:
        # In place, the same operations in the same order as the expression below (a
        # replan computes this bound 4-6 times on up to (S, K, Q) = (20, 8, 80)).
        dx *= dx
        dy *= dy
        dz *= dz
        dx += dy
        dx += dz
        bound = np.sqrt(dx, out=dx)
        for x in terms:
            bound -= x
    else:  # the radii broadcast beyond the axes
        bound = np.sqrt(dx * dx + dy * dy + dz * dz) - r_half - h_half - r_radius - h_radius
    shape = bound.shape

    def pick(x: FloatArray, idx: tuple[npt.NDArray[np.intp], ...]) -> FloatArray:
        """``x`` (broadcastable to ``shape`` + (3,)) at the indices ``idx``, (n, 3)."""
        own = x.shape[:-1]
        pad = (1,) * (len(shape) - len(own)) + own
        parts = tuple(i if n > 1 else np.zeros_like(i) for i, n in zip(idx, pad, strict=True))
        flat = np.ravel_multi_index(parts, pad)
        return x.reshape(-1, 3)[flat]

    def exact(idx: tuple[npt.NDArray[np.intp], ...]) -> FloatArray:
        d = segment_distances(pick(r0, idx), pick(r1, idx), pick(h0, idx), pick(h1, idx))[0]
        rr = np.broadcast_to(r_radius, shape)[idx] + np.broadcast_to(h_radius, shape)[idx]
        out: FloatArray = d - rr
        return out

    if exact_min and bound.size:
        best = np.unravel_index(np.argmin(bound), shape)
        lowest = float(exact(tuple(np.atleast_1d(i) for i in best))[0])
        exact_below_m = min(exact_below_m, lowest)
    near = bound <= exact_below_m
    if not np.any(near):
        out: FloatArray = bound
        return out
    idx = np.nonzero(near)
    bound[idx] = exact(idx)
    return bound


def timed_clearances(
    robot_starts_m: FloatArray,
    robot_ends_m: FloatArray,
    robot_radii_m: FloatArray,
    person: Person,
    window_steps: int,
    exact_below: float = math.inf,
) -> FloatArray:
    """:func:`timed_distances` for bodies: clearance of each planned pose to the capsules.

    Clearances above ``exact_below`` may be returned as a lower bound above it
    (:func:`bounded_clearances`).

    Args:
        robot_starts_m, robot_ends_m: the robot's link capsule axes at ``[now, tau_1, ...,
            tau_S]``, shape (S + 1, K, 3) each.
        robot_radii_m: their radii, shape (K,).
        person: obstacle capsules per step (S, Q).
        window_steps: as in :func:`timed_distances`.

    Returns:
        Minimum clearances, shape (S + 1,).
    """
    S = person.starts_m.shape[0]
    centre = np.maximum(np.arange(S + 1), 1)  # (S + 1,), step index 1-based
    offsets = np.arange(-window_steps, window_steps + 1)
    steps = centre[:, None] + offsets[None, :]  # (S + 1, W)
    valid = (steps >= 1) & (steps <= S)
    idx = np.clip(steps - 1, 0, S - 1)
    a = person.starts_m[idx][:, :, None, :, :]  # (S + 1, W, 1, Q, 3)
    b = person.ends_m[idx][:, :, None, :, :]
    r0 = robot_starts_m[:, None, :, None, :]  # (S + 1, 1, K, 1, 3)
    r1 = robot_ends_m[:, None, :, None, :]
    gap = bounded_clearances(
        r0, r1, robot_radii_m[None, None, :, None], a, b,
        person.radii_m[None, None, None, :], exact_below,
    )  # (S + 1, W, K, Q)  # fmt: skip
    gap = np.where(valid[:, :, None, None], gap, np.inf)
    out: FloatArray = gap.reshape(S + 1, -1).min(axis=1)
    return out


def merge_predictions(
    predictions: Sequence[Prediction], now_s: float
) -> tuple[FloatArray, FloatArray] | None:
    """Future steps of all people on one time grid.

    The grid is the future steps (``tau_s > 0``) of the prediction with the most of them;
    every other person contributes, per grid step, its step nearest in time.

    Returns:
        ``(tau_s (S,), obstacles_m (S, P, 3))`` with ``P`` the total particle count, or
        ``None`` when no prediction reaches into the future.
    """
    merged = _merge_blocks(predictions, now_s)
    if merged is None:
        return None
    tau, blocks = merged
    return tau, np.concatenate([b for b, _ in blocks], axis=1)


@dataclass(frozen=True)
class Person:
    """The predicted people over the horizon, as the adaptation sees them.

    Attributes:
        tau_s: future step times relative to now, shape (S,).
        wrists_m: supported particles, shape (S, P, 3).
        starts_m, ends_m: obstacle capsule axes per step, shape (S, Q, 3) (forearm and hand
            per particle, ``Q = 2 P``; points when link geometry is off, ``Q = P``).
        radii_m: obstacle capsule radii, shape (Q,).
    """

    tau_s: FloatArray
    wrists_m: FloatArray
    starts_m: FloatArray
    ends_m: FloatArray
    radii_m: FloatArray

    def until(self, steps: int) -> Person:
        return Person(
            self.tau_s[:steps], self.wrists_m[:steps], self.starts_m[:steps],
            self.ends_m[:steps], self.radii_m,
        )  # fmt: skip


@dataclass(frozen=True)
class AdaptedPlan:
    """One replan's output.

    Attributes:
        times_s: sample times relative to the replan time, shape (T,), from 0.
        positions_m: planned end-effector positions, shape (T, 3).
        phase: current phase ``z``.
        phase_velocity: current relative phase velocity ``sigma`` (eq. 3.4-3.5).
        min_predicted_distance_m: minimum distance of the plan to the time-matched particles
            over the horizon (``inf`` without predictions; ``nan`` when the replan left it
            to :meth:`Adapter.predicted_distance_m`).
        solve_time_ms: wall time of the replan.
        cpu_time_ms: CPU time of the replan's thread (what it costs on a loaded machine).
        feasible: the deformation (spatial / combined) was feasible.
        fallback: ``""``, ``"stop"``, ``"temporal"`` or ``"retreat"``.
        done: the motion reached phase 1.
        separation_m: predicted clearance now (robot spheres to the first prediction
            step's capsules; ``inf`` without predictions).
        protective_distance_m: ISO/TS 15066 ``S_p`` at the current speed (0 unknown).
        speed_cap: the SSM bound on the phase velocity (1: none).
        safety: why the robot is being stopped for safety (``""``: it is not).
        reason: why no deformation was found (``""``: one was, or none was sought).
    """

    times_s: FloatArray
    positions_m: FloatArray
    phase: float
    phase_velocity: float
    min_predicted_distance_m: float
    solve_time_ms: float
    cpu_time_ms: float = 0.0
    feasible: bool = True
    fallback: str = ""
    done: bool = False
    separation_m: float = math.inf
    protective_distance_m: float = 0.0
    speed_cap: float = 1.0
    safety: str = ""
    reason: str = ""


class Adapter:
    """Follows and adapts one ProMP; see the module docstring. Not thread-safe."""

    def __init__(
        self,
        promp: TaskProMP,
        config: AdapterConfig,
        mode: AdaptationMode,
        start_s: float,
        problem_sink: Callable[[DeformationProblem], None] | None = None,
        links: LinkModel | None = None,
    ) -> None:
        """``problem_sink`` receives every eq. 3.1 problem solved (benchmarks record them).

        ``links``: the forward model of the robot's last links along ``promp``
        (:func:`.links.link_model`, built by the caller, who can cache it per skill); ``None``
        or ``link_geometry = False`` constrain the TCP alone.
        """
        if mode not in ADAPTATION_MODES:
            raise ValueError(
                f"unknown adaptation mode {mode!r}; expected one of {ADAPTATION_MODES}"
            )
        self.promp = promp
        self.config = config
        self._problem_sink = problem_sink
        self.mode: AdaptationMode = mode
        self.w = np.array(promp.mean_w, dtype=np.float64)
        temporal = msgspec.structs.replace(config.temporal, duration_s=promp.duration_s)
        self.scaler = TemporalScaler(temporal)
        self._last_s = start_s
        self._diagnosed: tuple[Person | None, float] | None = None  # the last replan's
        g = np.linspace(0.0, 1.0, config.grid_points)
        self._grid = g
        self._Phi_grid_full = promp.basis(g)
        self._phi_goal = promp.basis(np.array([1.0]))[0]  # constant: the end of the motion
        self.links = links if (links is not None and config.link_geometry) else tcp_only()
        self._bodies = links is not None and config.link_geometry
        self._arm = config.person.arm()
        self._ssm = config.ssm.model()
        self._z_observed = 0.0
        self._safety_zbar = math.nan
        self._relaxed_eps = config.eps_o_m
        self._away = np.array([0.0, 0.0, 1.0])
        self._retreating = False
        # w is the mean or a verified deformation (False after a retreat shifted it: no
        # clearance was checked along the shifted path, and its goal may have moved)
        self._w_verified = True
        # a feasible deformation ends within goal_tolerance_m of the goal (+ the solver's
        # constraint tolerance)
        self._goal_slack_m = config.goal_tolerance_m + 1e-3
        self._dt_s = 0.0
        # Posture correction of the link model (K, 3) each: observed offsets minus the
        # model's at the current phase (zero until joints are observed), and the observed TCP
        k = self.links.n_capsules
        self._fix_a, self._fix_b = np.zeros((k, 3)), np.zeros((k, 3))
        # _capsules at the last one-phase argument (asked 3-4 times per replan at the
        # current phase); cleared when the posture correction changes
        self._capsules_at: tuple[float, FloatArray, FloatArray] | None = None
        self._phi_at: tuple[float, FloatArray] | None = None  # _phi_now's memo
        self._tcp_observed: FloatArray | None = None
        a, j = PANDA_LIMITS.a_max, PANDA_LIMITS.j_max
        self._jerk_time_s = float(np.max(a / j))
        self._stop_phase, self._stop_k = math.nan, 0.0  # _stop_per_speed_s at that phase

    @property
    def phase(self) -> float:
        return self.scaler.state.z

    @property
    def done(self) -> bool:
        """The phase ran out on a path that ends at the demonstrated goal.

        A retreat shifts the path around the current phase, and near the end the goal with
        it; a phase that runs out on such a path has not arrived (issue 10: an F->E motion
        counted as delivered 0.5 m from E, and the next motion's plan, starting at E, sent
        the robot across the table at 2.4 m/s into the person standing there).
        """
        return self._phase_ended() and self._goal_error_m() <= self._goal_slack_m

    def _phase_ended(self) -> bool:
        return self.scaler.state.z >= 1.0 - 1e-9

    def _goal_error_m(self) -> float:
        """Distance of the path's end ``y(1; w)`` from the demonstrated goal ``y(1; mu_w)``."""
        return float(np.linalg.norm((self.w - self.promp.mean_w).reshape(3, -1) @ self._phi_goal))

    def set_mode(self, mode: AdaptationMode) -> None:
        if mode not in ADAPTATION_MODES:
            raise ValueError(
                f"unknown adaptation mode {mode!r}; expected one of {ADAPTATION_MODES}"
            )
        self.mode = mode

    def current_position(self) -> FloatArray:
        """Planned end-effector position at the current phase, shape (3,)."""
        return self._position_now(self.w)

    def _phi_now(self) -> FloatArray:
        """The basis at the current phase, shape (1, N): once per phase, not per use.

        A replan asks for it 5-10 times (the position now, the retreat's and the
        relaxation's weight changes, the problem's ``phi_now``), each a basis evaluation of
        a dozen numpy calls. The same numbers as ``promp.basis([z])`` (the phase is in
        [0, 1], where ``positions`` clips nothing).
        """
        z = self.phase
        hit = self._phi_at
        if hit is None or hit[0] != z:
            hit = (z, self.promp.basis(np.array([min(max(z, 0.0), 1.0)])))
            self._phi_at = hit
        return hit[1]

    def _position_now(self, w: FloatArray) -> FloatArray:
        """``y(z_n; w)`` (3,), as ``promp.positions([z_n], w)[0]`` computes it."""
        out: FloatArray = (self._phi_now() @ w.reshape(3, -1).T)[0]
        return out

    # --- one replan --------------------------------------------------------------------
    def replan(
        self,
        now_s: float,
        predictions: Sequence[Prediction] = (),
        observed_tcp_m: npt.ArrayLike | None = None,
        safety: str = "",
        observed_q_rad: npt.ArrayLike | None = None,
        diagnostics: bool = True,
    ) -> AdaptedPlan:
        """Advance to ``now_s`` and adapt to ``predictions`` (see the module docstring).

        ``observed_tcp_m`` (3,): the robot's TCP now (closes the phase loop); ``safety``: a
        reason to bring the robot to rest (``""``: none); ``observed_q_rad`` (7,): the
        robot's joints now, which correct the link model's posture (:meth:`_observe`).
        ``diagnostics=False``: leave ``min_predicted_distance_m`` (a figure for people, a
        quarter of a replan's time) as ``nan``, for :meth:`predicted_distance_m` to compute
        once the plan is on its way to the robot.
        """
        started = time.perf_counter()
        cpu_started = time.thread_time()
        with one_blas_thread():  # threadpool_limits(1) cost more than the replan
            dt = max(now_s - self._last_s, 0.0)
            self._dt_s = dt
            self._last_s = now_s
            self.scaler.step(dt, now_s)
            if observed_tcp_m is not None:
                self._follow_observed(np.asarray(observed_tcp_m, dtype=np.float64).reshape(3))
            self._observe(observed_tcp_m, observed_q_rad)
            person = self._person(predictions, now_s)
            separation, approach = self._separation_now(person)
            feasible, fallback, reason = True, "", ""
            if safety:
                self._safety_stop(now_s)
            elif not math.isnan(self._safety_zbar):
                self._safety_zbar = math.nan
                self.scaler.update(math.inf, now_s)  # perception back: accelerate again
            cap = 1.0
            retreating = self._retreat(person, separation, safety)
            if retreating:
                fallback = "retreat"
            if safety or retreating or self.mode == "none" or self.done:
                pass
            elif self._phase_ended():
                # Arrived in phase but not at the goal (a retreat moved the end): back to
                # the demonstrated goal as far as the person allows, then done.
                self._relax_to_mean(person)
            elif self.mode == "temporal":
                self._relax_to_mean(person)  # back onto the demonstrated path after a retreat
                self._temporal(person, now_s)
                cap = self._ssm_cap(separation, approach)
            elif person is None:
                self._relax_to_mean()
                self.scaler.update(math.inf, now_s)
            else:
                reason = self._spatial(person, now_s, separation)
                feasible = not reason
                if not feasible and not self._w_verified:
                    # A retreat's shift is no feasible path: combined's time scaling would go
                    # along it (its end may be far from the goal), and it can lie beyond
                    # every feasible deformation (the jump bound ties the next plan to it,
                    # the Mahalanobis bound to the mean), where spatial would wait for ever
                    # (issue 10, spatial seeds 2 and 4: 0 pieces). Back towards the
                    # demonstrations first, as temporal mode does.
                    self._relax_to_mean(person)
                if feasible:
                    self.scaler.update(math.inf, now_s)
                elif self.mode == "combined":
                    fallback = "temporal"
                    self._temporal(person, now_s)
                else:
                    fallback = "stop"
                    self.scaler.update(100.0 * self.phase, now_s)  # hard stop here
                if self.mode == "combined":
                    cap = self._ssm_cap(separation, approach)
            self.scaler.set_speed_cap(cap)
            times, phases = self.scaler.schedule(
                self.config.plan_horizon_s, self.config.plan_dt_s, now_s
            )
            positions = self.promp.positions(phases, self.w)
            self._diagnosed = (person, now_s)
            distance = self._predicted_distance(person, now_s) if diagnostics else math.nan
            sigma = min(self.scaler.state.sigma, cap)
            protective = self._protective(sigma, approach)
        return AdaptedPlan(
            times_s=times,
            positions_m=positions,
            phase=self.phase,
            phase_velocity=sigma,
            min_predicted_distance_m=distance,
            solve_time_ms=(time.perf_counter() - started) * 1e3,
            cpu_time_ms=(time.thread_time() - cpu_started) * 1e3,
            feasible=feasible,
            fallback=fallback,
            done=self.done,
            separation_m=separation,
            protective_distance_m=protective,
            speed_cap=cap,
            safety=safety,
            reason=reason,
        )

    # --- closed loop, safety, SSM ----------------------------------------------------------
    def _follow_observed(self, tcp: FloatArray) -> None:
        """Project the observed TCP onto the path; hold the phase within the lead of it."""
        z = self.phase
        lo = self._z_observed
        hi = min(z + 0.05, 1.0)
        grid = np.linspace(lo, max(hi, lo), 41)
        path = self.promp.positions(grid, self.w)
        z_obs = float(grid[int(np.argmin(np.linalg.norm(path - tcp, axis=1)))])
        self._z_observed = max(self._z_observed, z_obs)
        lead = self.config.max_phase_lead_s / self.promp.duration_s
        if z - self._z_observed > lead:
            self.scaler.state = replace(self.scaler.state, z=self._z_observed + lead)

    def _observe(self, tcp_m: npt.ArrayLike | None, q_rad: npt.ArrayLike | None) -> None:
        """Correct the link model by the robot's observed posture.

        The model's offsets come from IK of the mean path from the rest pose; the robot's
        IK carries its posture history (stops, retreats, deformed paths), so its links can
        be 10-17 cm from the model's while the TCP is on the path. The clearance *now* uses
        the observed links (TCP + observed offsets); the horizon uses the model's offsets
        plus the present correction (the posture drifts slowly along a motion), which does
        not depend on ``w`` and keeps the constraint Jacobians analytic.
        """
        self._tcp_observed = None if tcp_m is None else np.asarray(tcp_m, dtype=np.float64)
        if q_rad is None or not self._bodies:
            return
        a_real, b_real = self.links.observed_offsets(q_rad)
        z = self.phase
        a, b = self.links.capsules([z])
        self._fix_a, self._fix_b = a_real - a[0], b_real - b[0]
        # _capsules([z]) as it computes it: the clearance now asks for it next
        self._capsules_at = (float(z), a + self._fix_a, b + self._fix_b)

    def link_offsets(self, z: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The link model's axis offsets at phases ``z`` as used, posture-corrected."""
        return self._capsules(z)

    def _capsules(self, z: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """The link model's axis offsets at phases ``z``, posture-corrected (T, K, 3) each."""
        zz = np.asarray(z, dtype=np.float64).reshape(-1)
        hit = self._capsules_at
        if zz.size == 1 and hit is not None and hit[0] == float(zz[0]):
            return hit[1].copy(), hit[2].copy()
        a, b = self.links.capsules(zz)
        a, b = a + self._fix_a, b + self._fix_b
        if zz.size == 1:
            self._capsules_at = (float(zz[0]), a.copy(), b.copy())
        return a, b

    def retreat_threshold_m(self) -> float:
        """Clearance below which a person approaching the robot makes it back away.

        ``S_p`` of a robot at rest (ISO/TS 15066, :mod:`kobo.common.ssm`: the person moves
        on at ``v_h`` while the system reacts), at least ``retreat_below_m``. A fixed 8 cm
        left a person closing at 0.5-0.8 m/s 0.1-0.15 s, less than the robot needs to move
        out of the way (issue 10).
        """
        return max(self.config.retreat_below_m, self._protective(0.0, 0.0))

    def _retreat(self, person: Person | None, separation_m: float, safety: str) -> bool:
        """Back away from a person who comes closer than :meth:`retreat_threshold_m`.

        Adaptive modes only. Starts when the clearance at the current pose to the next
        ``retreat_lookahead_steps`` steps' capsules is below the threshold and the person
        comes closer (the last of those steps 1 cm closer than the first); ends when the
        clearance now and predicted is back above the threshold + ``retreat_hysteresis_m``.
        Meanwhile the phase stands still and the path around the current phase is shifted
        away from the person's closest point, at least at ``retreat_speed_m_s`` and as fast
        as the person is predicted to close in on the current pose (at most ``v_h`` of SSM):
        a local weight change, ``w_d += delta_d phi(z_n) / |phi(z_n)|^2``, which
        moves ``y(z_n)`` by exactly ``delta`` and its neighbours less. Not in the thesis: a
        person who does not wait otherwise walks into a robot stopped in their way; a path
        shift (unlike running the phase back) moves the robot even where the ProMP is slow.
        """
        cfg = self.config
        if self.mode == "none" or safety or person is None or cfg.retreat_speed_m_s <= 0.0:
            self._retreating = False
            return False
        threshold = self.retreat_threshold_m()
        ahead = self._ahead(self.w, person)
        # Predicted, not only present: a person reaching for the spot the robot stands on
        # (their goal, the box it grasps in) closes faster than the robot can back away
        # once they are within the threshold.
        nearest = min(separation_m, float(ahead.min()))
        if self._retreating and nearest > threshold + cfg.retreat_hysteresis_m:
            self._retreating = False
            return False
        if not self._retreating and nearest >= threshold:
            return False
        if not self._retreating:
            # Approaching: the last lookahead step's clearance is 1 cm below the first's
            # (the same number of particles on both sides, so marker noise does not count)
            if ahead.size < 2 or float(ahead[-1]) >= float(ahead[0]) - 0.01:
                return False
            self._retreating = True
        closing = (separation_m - ahead) / np.maximum(person.tau_s[: ahead.size], 1e-3)
        speed = max(cfg.retreat_speed_m_s, float(closing.max(initial=0.0)))
        away = np.array(self._away, dtype=np.float64)
        if self.current_position()[2] < cfg.min_height_m + 0.02 and away[2] < 0.0:
            away[2] = 0.0  # never into the table
        # As fast as the person closes in, up to v_h, the fastest person SSM assumes. Not
        # eps_w per replan (0.56 m/s at the benchmark's 19 Hz): a person reaching at
        # 1-1.2 m/s for the box the robot stands in then caught up with it (issue 10,
        # temporal seed 14: 0.057 m). A replan gap longer than the reaction time T_r is a
        # fault the robot does not make up for in one jump.
        v_max = self._ssm.human_speed_m_s
        step = min(speed, v_max) * min(self._dt_s, self._ssm.reaction_time_s)
        phi = self._phi_now()[0]
        shift = np.outer(step * away, phi / float(phi @ phi)).reshape(-1)
        self.w = self.w + shift
        self._w_verified = False
        self.scaler.update(100.0 * self.phase, now_s=self._last_s)  # stand still
        return True

    def _ahead(self, w: FloatArray, person: Person) -> FloatArray:
        """Clearance of the pose at the current phase under ``w`` to the next steps' person.

        Shape (L,), ``L = min(retreat_lookahead_steps, S)``; the observed TCP is moved by
        the path change ``y(z; w) - y(z; self.w)``.
        """
        r0, r1, radii = self._robot_now()
        shift = self._position_now(w) - self.current_position()
        r0, r1 = r0 + shift, r1 + shift
        steps = min(self.config.retreat_lookahead_steps, person.starts_m.shape[0])
        out: FloatArray = bounded_clearances(
            r0[None, :, None, :], r1[None, :, None, :], radii[None, :, None],
            person.starts_m[:steps, None], person.ends_m[:steps, None],
            person.radii_m[None, None, :], self.retreat_threshold_m() + 0.1,
        ).reshape(steps, -1).min(axis=1)  # fmt: skip
        return out

    def _safety_stop(self, now_s: float) -> None:
        """Temporal scaling to rest over about ``safety_stop_s`` (then hold)."""
        if math.isnan(self._safety_zbar):
            st = self.scaler.state
            ahead = 0.5 * st.sigma * self.config.safety_stop_s / self.promp.duration_s
            self._safety_zbar = 100.0 * min(st.z + ahead, 1.0)
        self.scaler.update(self._safety_zbar, now_s)

    def _robot_now(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Link capsule axes ``(a, b)`` (K, 3) each, at the current phase, and radii (K,)."""
        tcp = self.current_position() if self._tcp_observed is None else self._tcp_observed
        a, b = self._capsules([self.phase])
        return tcp + a[0], tcp + b[0], self.links.radii_m

    def _separation_now(self, person: Person | None) -> tuple[float, float]:
        """Clearance now and the robot's speed towards the person at full speed (m/s)."""
        if person is None:
            return math.inf, 0.0
        r0, r1, radii = self._robot_now()
        d, s, t, _ = segment_distances(
            r0[:, None, :], r1[:, None, :], person.starts_m[0][None], person.ends_m[0][None]
        )  # (K, Q)
        gap = d - radii[:, None] - person.radii_m[None, :]
        k, q = np.unravel_index(int(np.argmin(gap)), gap.shape)
        here = r0[k] + s[k, q] * (r1[k] - r0[k])
        closest = person.starts_m[0, q] + t[k, q] * (person.ends_m[0, q] - person.starts_m[0, q])
        away = here - closest
        norm = float(np.linalg.norm(away))
        self._away = away / norm if norm > 0.0 else np.array([0.0, 0.0, 1.0])
        h = 1e-3
        z0, z1 = max(self.phase - h, 0.0), min(self.phase + h, 1.0)
        if norm <= 0.0 or z1 <= z0:
            return float(gap[k, q]), 0.0
        # Velocity of that point of capsule k at full speed: d(y + a + s (b - a))/dz dz/dt.
        y = self.promp.positions([z0, z1], self.w)
        a, b = self._capsules([z0, z1])
        p = y + a[:, k] + s[k, q] * (b[:, k] - a[:, k])
        velocity = (p[1] - p[0]) / (z1 - z0) / self.promp.duration_s
        return float(gap[k, q]), float(-(velocity @ away) / norm)

    def _stop_per_speed_s(self) -> float:
        """``k`` of ``T_s(sigma) = sigma k + t_j`` at the current phase (kobo.common.ssm)."""
        if not self._bodies:
            # No joint model: a conservative Cartesian bound (1 m/s stops in 0.2 s).
            return 0.2
        z = self.phase
        if z != self._stop_phase:  # asked several times per replan at the same phase
            qd = self.links.joint_speed_per_phase(z) / self.promp.duration_s
            self._stop_phase, self._stop_k = z, float(np.max(qd / PANDA_LIMITS.a_max))
        return self._stop_k

    def _protective(self, sigma: float, approach_m_s: float) -> float:
        if not math.isfinite(approach_m_s):
            return 0.0
        stop = sigma * self._stop_per_speed_s() + self._jerk_time_s
        return protective_distance_m(sigma * approach_m_s, stop, self._ssm)

    def _ssm_cap(self, separation_m: float, approach_m_s: float) -> float:
        if not self.config.ssm.enabled or not math.isfinite(separation_m):
            return 1.0
        return max_speed_fraction(
            separation_m, approach_m_s, self._stop_per_speed_s(), self._jerk_time_s, self._ssm
        )

    def _person(self, predictions: Sequence[Prediction], now_s: float) -> Person | None:
        """The people over the horizon: supported particles and their capsules."""
        merged = _merge_blocks(predictions, now_s)
        if merged is None:
            return None
        tau, blocks = merged
        wrists, starts, ends, radii = [], [], [], []
        cfg = self.config
        for block, prediction in blocks:
            kept = supported_particles(block, cfg.support_radius_m, cfg.min_support_fraction)
            wrists.append(kept)
            if self._bodies:
                kept, grow = cluster_particles(kept, cfg.cluster_cell_m)
                shoulder = (
                    prediction.shoulder_m
                    if prediction.shoulder_m is not None
                    else np.asarray(cfg.person.shoulder_m)
                )
                a, b, r = self._arm.hand_capsules(kept, shoulder)  # (S, M, 2, 3), (2,)
                S, M = kept.shape[:2]
                starts.append(a.reshape(S, 2 * M, 3))
                ends.append(b.reshape(S, 2 * M, 3))
                radii.append(np.tile(r + grow, M))
            else:
                starts.append(kept)
                ends.append(kept)
                radii.append(np.zeros(kept.shape[1]))
        return Person(
            tau, np.concatenate(wrists, axis=1), np.concatenate(starts, axis=1),
            np.concatenate(ends, axis=1), np.concatenate(radii),
        )  # fmt: skip

    def _horizon_phases(self, tau: FloatArray, now_s: float) -> FloatArray:
        """Planned phases at ``[0, tau_1, ..., tau_S]`` under the current velocity profile."""
        step = min(self.config.plan_dt_s, float(tau[0]) if tau[0] > 0 else self.config.plan_dt_s)
        times, phases = self.scaler.schedule(float(tau[-1]), max(step, 1e-3), now_s)
        out: FloatArray = np.interp(np.concatenate([[0.0], tau]), times, phases)
        return out

    def _until_released(self, person: Person, phases: FloatArray) -> tuple[Person, FloatArray]:
        """Drop horizon steps later than ``goal_hold_s`` after the motion reaches its goal.

        The ProMP ends at its goal, but the robot does not stay there: after the grasp it
        starts the next motion. Constraining the goal for the whole horizon would make a
        person who is *going* to come there later block a robot that is about to leave.
        ``phases`` has shape (S + 1,) (index 0: now); returns the kept person (S' steps) and
        ``phases`` (S' + 1,).
        """
        arrived = np.flatnonzero(phases[1:] >= 1.0 - 1e-9)
        if arrived.size == 0:
            return person, phases
        tau = person.tau_s
        limit = tau[arrived[0]] + self.config.goal_hold_s
        keep = max(int(np.sum(tau <= limit)), 1)
        return person.until(keep), phases[: keep + 1]

    def _pairs(
        self,
        person: Person,
        Phi_path: FloatArray,
        capsules: tuple[FloatArray, FloatArray],
        w: FloatArray,
        prune: bool = True,
        also: FloatArray | None = None,
        sweep_m: float = 0.0,
    ) -> dict[str, object]:
        """The eq. 3.1 obstacle pairs (robot link capsule x person capsule) per segment.

        The robot side is the link capsule at the segment's end point (``rigid_pairs``),
        grown by half the longest step of the path at ``w`` for the motion in between.
        ``Phi_path``: the basis at the horizon phases (S + 1, N); ``capsules``: the link
        offsets at ``phases[1:]`` (S, K, 3) each (both computed once per replan).
        ``also``: a second path's weights whose nearest pairs join those of ``w`` (the
        union, grown by the longer sweep of the two); ``sweep_m``: at least this sweep.
        """
        if not self._bodies:
            return {"obstacles_m": person.wrists_m}
        if also is not None:
            longer = max(
                _sweep_m(Phi_path @ w.reshape(3, -1).T), _sweep_m(Phi_path @ also.reshape(3, -1).T)
            )
            first = self._pairs(person, Phi_path, capsules, w, prune, sweep_m=longer)
            second = self._pairs(person, Phi_path, capsules, also, prune, sweep_m=longer)
            union: dict[str, object] = {"rigid_pairs": True}
            for name in (
                "obstacles_m", "obstacle_ends_m", "clearance_offset_m", "start_offsets_m",
                "end_offsets_m",
            ):  # fmt: skip
                union[name] = np.concatenate([first[name], second[name]], axis=1)
            return union
        a, b = capsules  # (S, K, 3) each
        S, Q = person.starts_m.shape[:2]
        K = a.shape[1]
        y = Phi_path @ w.reshape(3, -1).T
        sweep = max(_sweep_m(y), sweep_m)

        rad = self.links.radii_m[:, None] + person.radii_m[None, :] + sweep  # (K, Q)
        # Broad phase on the path at w: pairs whose lower bound exceeds eps_o + the prune
        # margin cannot become active unless the path moves by more than the margin, which
        # _spatial checks on the result. The J pairs per step kept are the nearest by bound.
        tcp = y[1:, None, None, :]
        margin = self.config.eps_o_m + self.config.prune_margin_m
        bound = bounded_clearances(
            tcp + a[:, :, None, :], tcp + b[:, :, None, :], rad[None], person.starts_m[:, None],
            person.ends_m[:, None], np.zeros(1), -math.inf,
        ).reshape(S, K * Q)  # fmt: skip
        J = max(int(np.max(np.sum(bound <= margin, axis=1))), 1) if prune else K * Q
        if prune:  # the solver sees the nearest pairs; _spatial verifies all at the result
            J = min(J, self.config.prefilter_pairs)
        # the J nearest by bound, in any order (a partition, not a sort of all K Q pairs)
        order = (
            np.argpartition(bound, J - 1, axis=1)[:, :J] if J < K * Q else np.argsort(bound, axis=1)
        )  # (S, J)
        k_idx, q_idx = np.divmod(order, Q)
        rows = np.arange(S)[:, None]
        return {
            "obstacles_m": person.starts_m[rows, q_idx],
            "obstacle_ends_m": person.ends_m[rows, q_idx],
            "clearance_offset_m": rad[k_idx, q_idx],
            "start_offsets_m": a[rows, k_idx],
            "end_offsets_m": b[rows, k_idx],
            "rigid_pairs": True,
        }

    def _verified(
        self,
        person: Person,
        Phi_path: FloatArray,
        capsules: tuple[FloatArray, FloatArray],
        w: FloatArray,
    ) -> bool:
        """Every pair (not only the solver's nearest) keeps eps_o at ``w`` (1 mm slack)."""
        y = Phi_path @ w.reshape(3, -1).T
        a, b = capsules
        sweep = _sweep_m(y)
        tcp = y[1:, None, None, :]
        gap = bounded_clearances(
            tcp + a[:, :, None, :], tcp + b[:, :, None, :],
            self.links.radii_m[None, :, None] + sweep, person.starts_m[:, None],
            person.ends_m[:, None], person.radii_m[None, None, :], self.config.eps_o_m,
        )  # (S, K, Q)  # fmt: skip
        eps = np.full(gap.shape[0], self.config.eps_o_m)
        eps[: self.config.relax_segments] = self._relaxed_eps
        return bool(np.all(gap.reshape(gap.shape[0], -1).min(axis=1) >= eps - 1e-3))

    def _spatial(self, person: Person, now_s: float, separation_m: float) -> str:
        """Deform the plan around ``person`` (eq. 3.1); ``""`` or why no deformation was found."""
        tau = person.tau_s
        # A stopped robot plans at nominal speed: the deformation must clear the way ahead.
        phases = (
            self._horizon_phases(tau, now_s)
            if self.scaler.state.sigma > 0.0
            else np.minimum(self.phase + np.concatenate([[0.0], tau]) / self.promp.duration_s, 1.0)
        )
        person, phases = self._until_released(person, phases)
        basis = self.promp.basis
        # A person who came closer than eps_o to the robot: near the present, do not demand
        # more clearance than there is now (that is infeasible and would freeze the robot in
        # the person's way), but never less -- the plan may not get closer than the person
        # is now. Later segments keep the full eps_o.
        S = person.tau_s.shape[0]
        # The basis and the link offsets at the horizon phases, once for the problem, the
        # pairs and the check of the result (each evaluation is dozens of numpy calls).
        Phi_path = basis(np.clip(phases, 0.0, 1.0))
        capsules = self._capsules(phases[1:]) if self._bodies else (np.zeros(0), np.zeros(0))
        phi_now = self._phi_now()[0]
        Phi_grid = np.concatenate([phi_now[None, :], self._Phi_grid_full[self._grid > self.phase]])
        pairs = self._pairs(person, Phi_path, capsules, self.w)
        problem = DeformationProblem(
            Phi_path=Phi_path,
            mean_w=self.promp.mean_w,
            var_w=self.promp.var_w,
            w_curr=self.w,
            phi_now=phi_now,
            eps_o_m=self.config.eps_o_m,
            eps_w_m2=self.config.eps_w_m**2,
            demo_weights=self.promp.demo_weights,
            Phi_grid=Phi_grid,
            min_height_m=self.config.min_height_m,
            phi_goal=self._phi_goal,
            goal_tolerance_m=self.config.goal_tolerance_m,
            soft_min_tau_m=self.config.soft_min_tau_m,
            max_mahalanobis=self.config.max_mahalanobis,
            **pairs,  # type: ignore[arg-type]
        )
        # The relaxation, on the same pairs the solver sees (radii, sweep, clusters).
        eps = np.full(S, self.config.eps_o_m)
        self._relaxed_eps = min(self.config.eps_o_m, max(current_clearance(problem) - 1e-3, 0.0))
        eps[: self.config.relax_segments] = self._relaxed_eps
        problem = with_eps_o(problem, eps)
        if self._problem_sink is not None:
            self._problem_sink(problem)
        result = self._deform(problem, self.config.prefilter_pairs)
        reason = self._rejected(result, Phi_grid)
        if not reason and self._bodies and not self._verified(person, Phi_path, capsules, result.w):
            # The solver saw the pairs nearest the path at w_curr; the deformed path came
            # within eps_o of another (or swept farther). Failing here is a hard stop, and
            # a stopped robot waits clear_hold_s before it goes again: a person resting
            # 20 cm from the path froze the robot for good when this happened every few
            # replans (a loaded machine's longer replan steps). The plan in force, if it
            # still keeps eps_o from every pair, goes on (a solve's cost saved); otherwise
            # one active-set round: once more with the pairs nearest the result added.
            if self._w_verified and self._verified(person, Phi_path, capsules, self.w):
                return ""
            pairs = self._pairs(person, Phi_path, capsules, self.w, also=result.w)
            # the union as it is (a prefilter would keep w_curr's nearest)
            result = self._deform(replace(problem, **pairs), prefilter=0)  # type: ignore[arg-type]
            reason = self._rejected(result, Phi_grid)
            if not reason and not self._verified(person, Phi_path, capsules, result.w):
                reason = "the deformed path comes within eps_o of the person (full check)"
        if reason:
            return reason
        self.w = result.w
        self._w_verified = True
        return ""

    def _deform(self, problem: DeformationProblem, prefilter: int) -> DeformationResult:
        """:func:`deform` with this adapter's solver settings."""
        convex = self.config.solver == "convex"
        iterations = self.config.max_convex_iterations if convex else self.config.max_iterations
        return deform(
            problem,
            max_iterations=iterations,
            max_time_ms=self.config.max_solve_ms,
            prefilter=prefilter,
            reference=self.config.solver == "reference",
            solver="convex" if convex else "slsqp",
        )

    def _rejected(self, result: DeformationResult, Phi_grid: FloatArray) -> str:
        """Why ``result`` is no plan (``""``: it is one, up to the full clearance check)."""
        if not result.feasible:
            return result.reason or "no deformation keeps eps_o"
        deviation = Phi_grid @ (result.w - self.promp.mean_w).reshape(3, -1).T
        if float(np.max(np.linalg.norm(deviation, axis=1))) > self.config.max_deviation_m:
            # a path this far from the demonstrations is not a refill
            limit_m = self.config.max_deviation_m
            return f"the deformed path leaves the demonstrations by > {limit_m} m"
        return ""

    def _relax_to_mean(self, person: Person | None = None) -> None:
        """Move back towards ``mu_w`` as far as the jump bound allows.

        With a ``person``, not while that would bring the current pose within the retreat
        threshold + hysteresis of the next steps' person: after a retreat the mean path
        leads back into the spot the person is reaching for (often their goal, the box the
        robot grasps in), and the robot would oscillate between retreating and returning.
        """
        phi = self._phi_now()[0]
        delta = self.promp.mean_w - self.w
        jump = float(np.linalg.norm(delta.reshape(3, -1) @ phi))
        if jump <= 1e-9:
            return
        alpha = 1.0 if jump <= self.config.eps_w_m else self.config.eps_w_m / jump
        w = self.w + alpha * delta
        if person is not None and self.mode != "none":
            keep = self.retreat_threshold_m() + self.config.retreat_hysteresis_m
            if float(self._ahead(w, person).min()) < keep:
                return
        self.w = w
        self._w_verified = self._w_verified or alpha == 1.0  # back on the mean

    def _temporal(self, person: Person | None, now_s: float) -> None:
        if person is None:
            self.scaler.update(math.inf, now_s)
            return
        # Would the robot, going on at full speed, come within the stop distance of the
        # person at about the same time (particles of nearby steps)? A person who will be
        # at a spot only after the robot has passed it does not block it.
        tau = person.tau_s
        phases = np.minimum(self.phase + np.concatenate([[0.0], tau]) / self.promp.duration_s, 1.0)
        person, phases = self._until_released(person, phases)
        distance = self._timed(person, phases)
        z_stop = stop_phase(distance, phases, self.config.stop_distance_m)
        self.scaler.update(100.0 * z_stop if math.isfinite(z_stop) else math.inf, now_s)

    def _timed(self, person: Person, phases: FloatArray) -> FloatArray:
        """Clearance of the path at ``phases`` (S + 1,) to the person around that time."""
        path = self.promp.positions(phases, self.w)  # (S + 1, 3)
        if not self._bodies:
            return timed_distances(path, person.wrists_m, self.config.time_window_steps)
        a, b = self._capsules(phases)
        return timed_clearances(
            path[:, None, :] + a, path[:, None, :] + b, self.links.radii_m, person,
            self.config.time_window_steps, exact_below=self.config.stop_distance_m + 0.05,
        )  # fmt: skip

    def predicted_distance_m(self) -> float:
        """The last replan's ``min_predicted_distance_m`` (for ``replan(diagnostics=False)``;
        the same number, as long as no other replan came in between)."""
        if self._diagnosed is None:
            return math.inf
        with one_blas_thread():
            return self._predicted_distance(*self._diagnosed)

    def _predicted_distance(self, person: Person | None, now_s: float) -> float:
        """Clearance of the plan's poses at the prediction steps to that step's capsules."""
        if person is None:
            return math.inf
        phases = self._horizon_phases(person.tau_s, now_s)[1:]  # (S,)
        y = self.promp.positions(phases, self.w)[:, None, None, :]
        a, b = self._capsules(phases)  # (S, K, 3)
        gap = bounded_clearances(
            y + a[:, :, None, :], y + b[:, :, None, :], self.links.radii_m[None, :, None],
            person.starts_m[:, None, :, :], person.ends_m[:, None, :, :],
            person.radii_m[None, None, :], 0.2, exact_min=True,
        )  # (S, K, Q); the minimum exact up to 0.2 m, a lower bound above  # fmt: skip
        return float(gap.min())
