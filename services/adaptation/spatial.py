"""Online spatial deformation of a task-space ProMP (thesis eq. 3.1-3.3).

Notation (thesis section 3.2.1): ``N`` basis functions, task space ``D = 3``; the stacked
weights ``w`` have shape ``(3 N,)`` with the block of axis ``d`` at ``w[d*N:(d+1)*N]``
(``kobo.common.promp.regression``), so a point of the trajectory at phase ``z`` is
``y(z) = [phi(z) w_x, phi(z) w_y, phi(z) w_z]`` with ``phi(z)`` shape ``(N,)``.

Problem (eq. 3.1), with the diagonal of the weight covariance ``Sigma_w``::

    min_w   (w - mu_w)^T diag(Sigma_w)^-1 (w - mu_w)
    s.t.    Delta_t(w) >= eps_o                       for every horizon segment t   (3.3)
            |y(z_n; w) - y(z_n; w_curr)|^2 <= eps_w    jump bound at the current phase
            |y(1; w) - y(1; mu_w)|^2 <= eps_g^2         the motion still ends at its goal
            y_z(z_g; w) >= z_min                        for a grid of phases (no table dive)

``Delta_t`` is the distance of the segment ``(y(z_{t-1}), y(z_t))`` to the obstacles ``O_t``
of that segment (eq. 3.2 on the closed segment, see :mod:`.geometry`), smoothed by a soft
minimum so that SLSQP sees a differentiable constraint; the soft minimum is a lower bound
of the hard one, so the smoothing errs on the safe side. Every constraint comes with its
analytic Jacobian (shape ``(S, 3 N)`` for the obstacles), which is what makes a replan of
50 particles x 20 steps take milliseconds instead of the ``3 N + 1`` evaluations per
iteration of finite differences (``benchmarks/adaptation_replan.py``).

Body geometry (issue 10): the robot is not only its TCP and the person not only a wrist. A
problem may list ``J`` *pairs* per segment: a robot body point ``k`` (a sphere of radius
``rho_k`` at a fixed offset ``o_{t,k}`` from the TCP ``y_t``, :mod:`kobo.common.bodies`) and a
human capsule ``q`` (axis ``a_{t,q} -> b_{t,q}``, radius ``r_q``: forearm or hand around a
predicted wrist). Pair ``j = (k, q)`` of segment ``t`` has the clearance

    c_{t,j}(w) = dist(seg(y_{t-1} + o_{t-1,k}, y_t + o_{t,k}), seg(a_{t,q}, b_{t,q})) - rho_k - r_q

and ``Delta_t = min_j c_{t,j}`` replaces eq. 3.3. The offsets do not depend on ``w`` (the
body points translate with the TCP: a forward model, see :mod:`.links`), so the Jacobian keeps
the form of eq. 3.2's: ``d c / d y_{t-1} = (1 - s) n`` and ``d c / d y_t = s n``. Without
offsets, ends and radii the problem is the thesis' (points against the TCP path).

``rigid_pairs``: the robot side of a pair is a *link capsule* at the end of the segment,
``(y_t + o^a_{t,k}, y_t + o^b_{t,k})`` (its axis offsets from the TCP at phase ``z_t``) --
the true link geometry instead of a swept point; the caller adds half the longest step of
the path to the radii for the motion between two horizon points. The whole capsule
translates with ``y_t``, so ``d c / d y_t = n`` and ``d c / d y_{t-1} = 0``.

Cost (issues 10 and 12): with ``rigid_pairs`` the only part of a pair's closest-point
problem that depends on ``w`` is affine in ``y_t`` (:class:`~.geometry.TranslatedPairs`,
precomputed once per problem), and all inequalities go to SLSQP as one constraint whose
values and Jacobian share one evaluation (:class:`_Constraints`); at a few hundred pairs
every numpy call costs about a microsecond, so the number of calls per evaluation is what
is minimised. ``deform(..., reference=True)`` keeps the generic per-pair formulation with
one SLSQP constraint per part, the code before, as the same-run baseline of
``benchmarks/adaptation_speed.py``; both are tested against each other and the Jacobians
against finite differences.

Solvers (issues 10 and 12): with ``rigid_pairs`` every pair clearance is convex in ``w``,
so its linearisation is a global lower bound; :func:`_solve_convex` (the default) solves a
short sequence of QPs on the *hard* pair constraints whose every iterate is feasible and
no farther from the mean than the last (2-6 iterations where SLSQP takes 15-23). SLSQP on
the soft minimum (``solver="slsqp"``) is kept as the baseline, and for problems without
``rigid_pairs``; from an infeasible warm start the convex solver takes elastic steps, and
an infeasible result goes to the caller's fallback, not to SLSQP.

Warm start: the demonstration whose trajectory is farthest from the obstacles (thesis
end of 3.2.1), or the current weights if they are farther still (online, the previous
solution is the natural warm start; the convex solver starts from it whenever it is
feasible). Result check: after the solver, the *hard*
constraints are re-evaluated; a solution that violates them (or whose Mahalanobis
distance exceeds ``max_mahalanobis``) is reported infeasible, and the caller falls back to
stopping or temporal scaling -- an unbounded or colliding plan never leaves this module as
feasible. A cheap necessary-condition test (:func:`certainly_infeasible`) skips hopeless
solves, and an optional wall-time budget bounds the rest.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextvars import ContextVar
from dataclasses import dataclass, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import quadprog
from scipy import optimize
from scipy import spatial as spatial_geometry

from kobo.common.bodies import segment_distances as capsule_segment_distances
from kobo.services.adaptation.geometry import (
    TranslatedPairs,
    closest_points,
    segment_distance_values,
    soft_min,
)

__all__ = [
    "DeformationProblem",
    "DeformationResult",
    "certainly_infeasible",
    "choose_warm_start",
    "constraint_values",
    "current_clearance",
    "deform",
    "obstacle_constraint",
    "pair_distances",
    "with_eps_o",
]

FloatArray = npt.NDArray[np.float64]

DIM = 3  # task space x, y, z

# deform(reference=True): the generic per-pair path throughout (the benchmarks' baseline);
# a context variable, so that colocated services' threads do not see each other's choice
_use_reference: ContextVar[bool] = ContextVar("spatial_reference", default=False)


@dataclass(frozen=True)
class DeformationProblem:
    """One replan of eq. 3.1.

    Attributes:
        Phi_path: basis at the horizon points ``z_0 = z_n, z_1, ..., z_S``, shape (S + 1, N);
            segment ``t`` joins rows ``t - 1`` and ``t``.
        obstacles_m: obstacles ``O_t`` of each segment, shape (S, P, 3): points, or the
            capsule axis starts ``a_{t,j}`` when ``obstacle_ends_m`` is given (one entry per
            pair ``j`` of robot point and human capsule).
        obstacle_ends_m: capsule axis ends ``b_{t,j}``, shape (S, P, 3), or ``None`` (points).
        clearance_offset_m: ``rho_k + r_q`` subtracted per pair, shape (S, P), or ``None``.
        start_offsets_m, end_offsets_m: robot point offsets ``o_{t-1,k}``, ``o_{t,k}`` from the
            TCP at the two ends of segment ``t``, shape (S, P, 3) each, or ``None`` (TCP);
            with ``rigid_pairs`` the two axis ends of a link capsule at ``y_t``.
        rigid_pairs: see the module docstring.
        mean_w: ProMP weight mean ``mu_w``, shape (3 N,).
        var_w: diagonal of ``Sigma_w``, shape (3 N,), > 0.
        w_curr: weights of the plan being executed, shape (3 N,).
        phi_now: basis at the current phase ``z_n``, shape (N,).
        eps_o_m: minimum segment-to-obstacle distance ``eps_o``: one value, or one per
            segment, shape (S,).
        eps_w_m2: jump bound ``eps_w`` on the squared position change at ``z_n``.
        demo_weights: weights of the demonstrations (warm-start candidates), shape (K, 3 N).
        Phi_grid: basis at phases of the rest of the path where the height bound holds,
            shape (G, N); ``None`` disables the bound.
        min_height_m: lower bound ``z_min`` on the end-effector height over ``Phi_grid``.
        phi_goal: basis at phase 1, shape (N,); ``None`` disables the goal bound.
        goal_tolerance_m: ``eps_g``, how far the deformed end point may leave the mean's
            (a refill motion must still reach E; not in eq. 3.1, where the goal is only
            held by the small end-point variance, which a strong enough obstacle beats).
        soft_min_tau_m: soft-minimum temperature of eq. 3.3 (metres).
        max_mahalanobis: a solution farther than this (squared diagonal Mahalanobis) from
            ``mu_w`` is rejected as unbounded.
    """

    Phi_path: FloatArray
    obstacles_m: FloatArray
    mean_w: FloatArray
    var_w: FloatArray
    w_curr: FloatArray
    phi_now: FloatArray
    eps_o_m: float | FloatArray
    eps_w_m2: float
    demo_weights: FloatArray
    Phi_grid: FloatArray | None = None
    obstacle_ends_m: FloatArray | None = None
    clearance_offset_m: FloatArray | None = None
    start_offsets_m: FloatArray | None = None
    end_offsets_m: FloatArray | None = None
    rigid_pairs: bool = False
    min_height_m: float = -math.inf
    phi_goal: FloatArray | None = None
    goal_tolerance_m: float = 0.02
    soft_min_tau_m: float = 0.003
    max_mahalanobis: float = 1e4

    def __post_init__(self) -> None:
        n = self.Phi_path.shape[1]
        s = self.Phi_path.shape[0] - 1
        if self.Phi_path.ndim != 2 or s < 1:
            raise ValueError(f"Phi_path must have shape (S + 1, N), S >= 1: {self.Phi_path.shape}")
        if self.obstacles_m.ndim != 3 or self.obstacles_m.shape[0] != s:
            raise ValueError(f"obstacles_m must have shape ({s}, P, 3): {self.obstacles_m.shape}")
        if self.obstacles_m.shape[2] != DIM:
            raise ValueError(f"obstacles_m must have shape ({s}, P, 3): {self.obstacles_m.shape}")
        for name in ("mean_w", "var_w", "w_curr"):
            if getattr(self, name).shape != (DIM * n,):
                raise ValueError(f"{name} must have shape ({DIM * n},)")
        if self.phi_now.shape != (n,):
            raise ValueError(f"phi_now must have shape ({n},)")
        if self.demo_weights.ndim != 2 or self.demo_weights.shape[1] != DIM * n:
            raise ValueError(f"demo_weights must have shape (K, {DIM * n})")
        if not np.all(self.var_w > 0.0):
            raise ValueError("var_w must be positive")
        eps = np.asarray(self.eps_o_m, dtype=np.float64)
        if eps.shape not in ((), (s,)):
            raise ValueError(f"eps_o_m must be one value or shape ({s},)")
        if np.any(eps < 0.0) or self.eps_w_m2 <= 0.0:
            raise ValueError("eps_o_m must be >= 0 and eps_w_m2 > 0")
        pairs = self.obstacles_m.shape
        for name in ("obstacle_ends_m", "start_offsets_m", "end_offsets_m"):
            value = getattr(self, name)
            if value is not None and value.shape != pairs:
                raise ValueError(f"{name} must have shape {pairs}: {value.shape}")
        if self.clearance_offset_m is not None and self.clearance_offset_m.shape != pairs[:2]:
            raise ValueError(f"clearance_offset_m must have shape {pairs[:2]}")
        if self.phi_goal is not None and self.phi_goal.shape != (n,):
            raise ValueError(f"phi_goal must have shape ({n},)")
        if self.Phi_grid is not None and self.Phi_grid.shape[1] != n:
            raise ValueError(f"Phi_grid must have shape (G, {n})")

    @property
    def n_basis(self) -> int:
        return int(self.Phi_path.shape[1])

    @property
    def eps_o(self) -> FloatArray:
        """``eps_o`` per segment, shape (S,)."""
        s = self.Phi_path.shape[0] - 1
        return np.broadcast_to(np.asarray(self.eps_o_m, dtype=np.float64), (s,))

    @property
    def bodies(self) -> bool:
        """The problem has body geometry (offsets, capsules or radii), not only points."""
        return not (
            self.obstacle_ends_m is None
            and self.clearance_offset_m is None
            and self.start_offsets_m is None
            and self.end_offsets_m is None
        )


def pair_distances(
    problem: DeformationProblem, y: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Clearances ``c_{t,j}`` (..., S, P), segment parameters ``s`` and ``diff`` (..., S, P, 3).

    ``y`` is the TCP path (S + 1, 3), or a batch of paths (B, S + 1, 3); ``diff`` points
    from the obstacle's closest point to the robot's (its norm is the axis distance, before
    the radii are subtracted).
    """
    if not problem.bodies:
        d, s, (dx, dy, dz) = closest_points(y[..., :-1, :], y[..., 1:, :], problem.obstacles_m)
        return d, s, np.stack((dx, dy, dz), axis=-1)
    ends = y[..., 1:, None, :]
    starts = ends if problem.rigid_pairs else y[..., :-1, None, :]
    if problem.start_offsets_m is not None:
        starts = starts + problem.start_offsets_m
    if problem.end_offsets_m is not None:
        ends = ends + problem.end_offsets_m
    b = problem.obstacle_ends_m if problem.obstacle_ends_m is not None else problem.obstacles_m
    d, s, _, diff = capsule_segment_distances(starts, ends, problem.obstacles_m, b)
    if problem.clearance_offset_m is not None:
        d = d - problem.clearance_offset_m
    return d, s, diff


def _pair_kernel(problem: DeformationProblem) -> TranslatedPairs | None:
    """The precomputed pair geometry of a ``rigid_pairs`` problem (built once, kept on it).

    ``None`` for the other forms (points, swept robot points), which take the generic path.
    """
    if not (problem.rigid_pairs and problem.bodies):
        return None
    cached: TranslatedPairs | None = problem.__dict__.get("_kernel")
    if cached is None:
        zero = np.zeros_like(problem.obstacles_m)
        oa = problem.start_offsets_m if problem.start_offsets_m is not None else zero
        ob = problem.end_offsets_m if problem.end_offsets_m is not None else zero
        hb = problem.obstacle_ends_m
        cached = TranslatedPairs(
            oa, ob, problem.obstacles_m, problem.obstacles_m if hb is None else hb
        )
        object.__setattr__(problem, "_kernel", cached)  # frozen: a derived cache only
    return cached


def _hard_distances(problem: DeformationProblem, y: FloatArray) -> FloatArray:
    """Clearances (S, P) of path ``y`` (S + 1, 3), or of a batch (B, S + 1, 3) -> (B, S, P)."""
    if not problem.bodies:
        return segment_distance_values(y[..., :-1, :], y[..., 1:, :], problem.obstacles_m)
    kernel = _pair_kernel(problem)
    if kernel is None or _use_reference.get():
        return pair_distances(problem, y)[0]
    d = kernel.closest(y[..., 1:, :])[0]
    if problem.clearance_offset_m is not None:
        d = d - problem.clearance_offset_m
    return d


@dataclass(frozen=True)
class DeformationResult:
    """Outcome of :func:`deform`.

    Attributes:
        w: deformed weights (the warm start or ``w_curr`` when infeasible), shape (3 N,).
        feasible: the hard constraints hold at ``w`` (within 1 mm / 0.1 %).
        min_distance_m: hard minimum segment-to-obstacle distance at ``w``.
        mahalanobis: ``(w - mu_w)^T diag(Sigma_w)^-1 (w - mu_w)``.
        iterations: solver iterations (0: the mean or warm start was already feasible).
        solve_time_ms: wall time of the whole call.
        reason: why infeasible (empty when feasible).
    """

    w: FloatArray
    feasible: bool
    min_distance_m: float
    mahalanobis: float
    iterations: int
    solve_time_ms: float
    reason: str = ""


def _points(Phi: FloatArray, w: FloatArray) -> FloatArray:
    """Trajectory points ``(T, 3)`` of weights ``(3 N,)`` on ``Phi`` ``(T, N)``."""
    out: FloatArray = Phi @ w.reshape(DIM, -1).T
    return out


def _segment_minimum(d: FloatArray, hard: bool, tau_m: float) -> tuple[FloatArray, FloatArray]:
    """``Delta_t`` of the pair clearances ``d`` (S, P) and each pair's weight in its gradient.

    ``hard``: the plain minimum of eq. 3.3 (weight 1 on the closest pair, a sub-gradient);
    else the soft minimum (:func:`~.geometry.soft_min`). Returns shapes (S,) and (S, P).
    """
    if not hard:
        return soft_min(d, tau_m)
    rows = np.arange(d.shape[0])
    idx = np.argmin(d, axis=1)
    weights = np.zeros_like(d)
    weights[rows, idx] = 1.0
    return d[rows, idx], weights


def obstacle_constraint(
    problem: DeformationProblem, w: FloatArray, hard: bool = False, reference: bool = False
) -> tuple[FloatArray, FloatArray]:
    """``Delta_t(w) - eps_o`` per segment and its Jacobian (eq. 3.2-3.3).

    Returns values shape (S,) and Jacobian shape (S, 3 N). ``hard`` uses the plain minimum
    of eq. 3.3 (sub-gradient of the closest obstacle) instead of the soft minimum.
    ``reference``: the generic per-pair formulation (the baseline of the fast path
    :class:`_Constraints`, which the solver uses; both are tested against each other and
    against finite differences).
    """
    if not (reference or _use_reference.get()) and _pair_kernel(problem) is not None:
        evaluator = _Constraints(problem, hard=hard)
        evaluator.at(w)
        s = problem.Phi_path.shape[0] - 1
        return evaluator.values[:s], evaluator.jacobian_w()[:s]
    Phi = problem.Phi_path
    y = _points(Phi, w)  # (S + 1, 3)
    d, s, diff = pair_distances(problem, y)
    # The gradient direction needs the axis distance (before radii are subtracted).
    axis = np.sqrt(np.einsum("spk,spk->sp", diff, diff))
    delta, weights = _segment_minimum(d, hard, problem.soft_min_tau_m)
    # d Delta / d y_{t-1} = sum_p weight (1 - s) n and d Delta / d y_t = sum_p weight s n,
    # shape (S, 3), with n = diff / |diff| (zero where the axes touch).
    with np.errstate(invalid="ignore", divide="ignore"):
        scaled = np.where(axis > 0.0, weights / axis, 0.0)
    if problem.rigid_pairs:  # the capsule moves with y_t as a whole
        g_start = np.zeros((d.shape[0], DIM))
        g_end = np.einsum("sp,spk->sk", scaled, diff)
    else:
        w_end = scaled * s
        w_start = scaled - w_end
        g_start = np.einsum("sp,spk->sk", w_start, diff)
        g_end = np.einsum("sp,spk->sk", w_end, diff)
    # Chain rule through y = Phi W: block d of the Jacobian is g[:, d] * Phi row.
    jac = (g_start[:, :, None] * Phi[:-1, None, :] + g_end[:, :, None] * Phi[1:, None, :]).reshape(
        d.shape[0], -1
    )
    return delta - problem.eps_o, jac


def obstacle_values(problem: DeformationProblem, w: FloatArray) -> FloatArray:
    """Soft ``Delta_t(w) - eps_o`` per segment, shape (S,), without the Jacobian."""
    y = _points(problem.Phi_path, w)
    d = _hard_distances(problem, y)
    out: FloatArray = soft_min(d, problem.soft_min_tau_m)[0] - problem.eps_o
    return out


def clearances(problem: DeformationProblem, W: FloatArray) -> FloatArray:
    """Hard minimum segment-to-obstacle distance of each candidate ``W`` (B, 3 N) -> (B,)."""
    n = problem.n_basis
    # Points of every candidate: (B, S + 1, 3) = Phi (S + 1, N) x W_d (B, N) per axis.
    y = np.einsum("tn,bdn->btd", problem.Phi_path, W.reshape(W.shape[0], DIM, n))
    d = _hard_distances(problem, y)
    out: FloatArray = d.reshape(W.shape[0], -1).min(axis=1)
    return out


def _jump_constraint(problem: DeformationProblem, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``eps_w - |y(z_n; w) - y(z_n; w_curr)|^2`` shape (1,) and its Jacobian (1, 3 N)."""
    diff = (w - problem.w_curr).reshape(DIM, -1) @ problem.phi_now  # (3,)
    value = np.array([problem.eps_w_m2 - float(diff @ diff)])
    jac = (-2.0 * diff[:, None] * problem.phi_now[None, :]).reshape(1, -1)
    return value, jac


def _goal_constraint(problem: DeformationProblem, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``eps_g^2 - |y(1; w) - y(1; mu_w)|^2`` shape (1,) and its Jacobian (1, 3 N)."""
    phi_end = problem.phi_goal
    if phi_end is None:
        return np.zeros(1), np.zeros((1, problem.mean_w.size))
    diff = (w - problem.mean_w).reshape(DIM, -1) @ phi_end
    value = np.array([problem.goal_tolerance_m**2 - float(diff @ diff)])
    jac = (-2.0 * diff[:, None] * phi_end[None, :]).reshape(1, -1)
    return value, jac


def _height_constraint(
    problem: DeformationProblem, w: FloatArray
) -> tuple[FloatArray, FloatArray] | None:
    """``y_z(z_g; w) - z_min`` shape (G,) and its constant Jacobian (G, 3 N)."""
    if problem.Phi_grid is None or not math.isfinite(problem.min_height_m):
        return None
    n = problem.n_basis
    value = problem.Phi_grid @ w[2 * n : 3 * n] - problem.min_height_m
    jac = np.zeros((problem.Phi_grid.shape[0], DIM * n))
    jac[:, 2 * n :] = problem.Phi_grid
    return value, jac


def constraint_values(
    problem: DeformationProblem,
    w: FloatArray,
    hard: bool = True,
    distances: FloatArray | None = None,
) -> FloatArray:
    """All inequality constraints ``c(w) >= 0``: obstacles (S), jump (1), goal (1), height (G).

    ``distances``: the hard pair clearances (S, P) at ``w``, when already computed.
    """
    if hard:
        if distances is None:
            distances = _hard_distances(problem, _points(problem.Phi_path, w))
        obstacle = distances.min(axis=1) - problem.eps_o
    else:
        obstacle = obstacle_values(problem, w)
    parts = [
        obstacle,
        _jump_constraint(problem, w)[0],
        _goal_constraint(problem, w)[0],
    ]
    height = _height_constraint(problem, w)
    if height is not None:
        parts.append(height[0])
    return np.concatenate(parts)


class _Constraints:
    """Every inequality of eq. 3.1 at one ``w``: values and Jacobian from one evaluation.

    Rows: the obstacles (S, soft or hard minimum of eq. 3.3), the jump bound (1), the goal
    bound (1, only with ``phi_goal``), the height bound (G, affine: its Jacobian is constant
    and its value at the mean is computed once). SLSQP asks for the values and then the
    Jacobian at the same point; the pair distances are computed once for both, and the
    Jacobian only when asked for (line searches need values only). With ``rigid_pairs`` the
    pair geometry is the precomputed :class:`~.geometry.TranslatedPairs` of the problem.
    """

    def __init__(self, problem: DeformationProblem, hard: bool = False) -> None:
        self.problem = problem
        self._hard = hard
        self._kernel = None if _use_reference.get() else _pair_kernel(problem)
        self._eps = problem.eps_o
        s = problem.Phi_path.shape[0] - 1
        self._S = s
        self._goal = problem.phi_goal is not None
        height = _height_constraint(problem, problem.mean_w)
        rows = s + 1 + int(self._goal) + (0 if height is None else height[0].size)
        self._jac_w = np.zeros((rows, problem.mean_w.size))
        self._height_at_mean: FloatArray | None = None
        if height is not None:
            self._height_at_mean = height[0]
            self._jac_w[s + 1 + int(self._goal) :] = height[1]
        self._key: FloatArray | None = None
        self._fresh_jac = False
        self.values = np.zeros(rows)

    def at(self, w: FloatArray) -> None:
        """Evaluate at ``w`` (3 N,) unless that was the last point."""
        if self._key is not None and np.array_equal(self._key, w):
            return
        self._key = np.array(w, dtype=np.float64)
        p = self.problem
        W = w.reshape(DIM, -1)
        y = p.Phi_path @ W.T  # (S + 1, 3)
        if self._kernel is not None:
            axis, s, diff = self._kernel.closest(y[1:])  # diff (3, S, P)
            d = axis if p.clearance_offset_m is None else axis - p.clearance_offset_m
        else:
            d, s, diff_last = pair_distances(p, y)
            diff = np.moveaxis(diff_last, -1, 0)
            axis = np.sqrt(np.add.reduce(diff * diff, axis=0))
        delta, weights = _segment_minimum(d, self._hard, p.soft_min_tau_m)
        with np.errstate(invalid="ignore", divide="ignore"):
            self._scaled = np.where(axis > 0.0, weights / axis, 0.0)
        self._s, self._diff = s, diff
        self._jump = W @ p.phi_now - p.w_curr.reshape(DIM, -1) @ p.phi_now  # (3,)
        S = self._S
        values = np.empty_like(self.values)
        values[:S] = delta - self._eps
        values[S] = p.eps_w_m2 - float(self._jump @ self._jump)
        at = S + 1
        if self._goal:
            assert p.phi_goal is not None
            self._goal_diff = (w - p.mean_w).reshape(DIM, -1) @ p.phi_goal
            values[at] = p.goal_tolerance_m**2 - float(self._goal_diff @ self._goal_diff)
            at += 1
        if self._height_at_mean is not None:
            values[at:] = self._height_at_mean + self._jac_w[at:] @ (w - p.mean_w)
        self.values = values
        self._fresh_jac = False

    def jacobian_w(self) -> FloatArray:
        """The Jacobian (rows, 3 N) at the last point of :meth:`at` (shared: do not modify)."""
        if self._fresh_jac:
            return self._jac_w
        p, S = self.problem, self._S
        Phi = p.Phi_path
        n = p.n_basis
        scaled, diff = self._scaled, self._diff
        # d Delta / d y_t = sum_p weight n (rigid: the capsule moves with y_t as a whole);
        # swept pairs also d Delta / d y_{t-1}, split by the closest-point parameter s.
        if p.rigid_pairs:
            g_end = np.einsum("sp,ksp->sk", scaled, diff)
            obstacle = g_end[:, :, None] * Phi[1:, None, :]
        else:
            w_end = scaled * self._s
            g_end = np.einsum("sp,ksp->sk", w_end, diff)
            g_start = np.einsum("sp,ksp->sk", scaled - w_end, diff)
            obstacle = (
                g_start[:, :, None] * Phi[:-1, None, :] + g_end[:, :, None] * Phi[1:, None, :]
            )
        jac = self._jac_w
        jac[:S] = obstacle.reshape(S, DIM * n)
        jac[S] = (-2.0 * self._jump[:, None] * p.phi_now[None, :]).reshape(-1)
        if self._goal:
            assert p.phi_goal is not None
            jac[S + 1] = (-2.0 * self._goal_diff[:, None] * p.phi_goal[None, :]).reshape(-1)
        self._fresh_jac = True
        return jac


def _objective(problem: DeformationProblem, w: FloatArray) -> tuple[float, FloatArray]:
    diff = w - problem.mean_w
    scaled = diff / problem.var_w
    return float(diff @ scaled), 2.0 * scaled


def choose_warm_start(problem: DeformationProblem) -> FloatArray:
    """The candidate whose horizon trajectory is farthest from the obstacles.

    Candidates: ``w_curr`` and the demonstrations (thesis 3.2.1) -- online, the previous
    replan's solution is usually the closest to the new optimum, which is what keeps
    successive replans at a few SLSQP iterations. Evaluated in one batch.
    """
    candidates = np.concatenate([problem.w_curr[None, :], problem.demo_weights])
    best = int(np.argmax(clearances(problem, candidates)))
    return np.array(candidates[best], dtype=np.float64)


def _is_feasible(
    problem: DeformationProblem, w: FloatArray, distances: FloatArray | None = None
) -> tuple[bool, str]:
    """The hard constraints at ``w`` (``distances``: its pair clearances (S, P), if known)."""
    if not np.all(np.isfinite(w)):
        return False, "non-finite weights"
    c = constraint_values(problem, w, hard=True, distances=distances)
    s = problem.Phi_path.shape[0] - 1
    if np.min(c[:s]) < -1e-3:
        worst = int(np.argmin(c[:s]))
        return False, f"obstacle distance {c[worst] + problem.eps_o[worst]:.3f} m < eps_o"
    if c[s] < -1e-3 * problem.eps_w_m2:
        return False, "jump bound eps_w violated"
    if c[s + 1] < -1e-3 * problem.goal_tolerance_m**2:
        return False, "goal bound eps_g violated"
    if c.size > s + 2 and np.min(c[s + 2 :]) < -1e-3:
        return False, "height bound violated"
    mahalanobis = _objective(problem, w)[0]
    if mahalanobis > problem.max_mahalanobis:
        return False, f"Mahalanobis distance {mahalanobis:.3g} above bound"
    return True, ""


def _cached(
    problem: DeformationProblem, func: Callable[[DeformationProblem, FloatArray], Any]
) -> Callable[[FloatArray], Any]:
    """Memoise on the last ``w``: SLSQP asks for the value and the Jacobian separately."""
    last: dict[str, Any] = {}

    def call(w: FloatArray) -> Any:
        key = w.tobytes()
        if last.get("key") != key:
            last["key"] = key
            last["value"] = func(problem, w)
        return last["value"]

    return call


def certainly_infeasible(problem: DeformationProblem) -> str:
    """A cheap necessary-condition test; the reason when no ``w`` can satisfy eq. 3.1.

    - The current point can move by at most ``sqrt(eps_w)``: if an obstacle of the first
      segment is closer than ``eps_o - sqrt(eps_w)`` to it, segment 1 cannot clear it.
    - Segments that sit at the goal (the robot has arrived within the horizon) can move by
      at most ``eps_g``: an obstacle closer than ``eps_o - eps_g`` to the goal blocks them.

    Returns ``""`` when the test is inconclusive.
    """
    reach = math.sqrt(problem.eps_w_m2)
    eps = problem.eps_o
    near_now = current_clearance(problem)
    if near_now < eps[0] - reach:
        return f"an obstacle is {near_now:.3f} m from the current point"
    if problem.phi_goal is not None:
        goal = _points(problem.phi_goal[None, :], problem.mean_w)[0]
        at_goal = np.all(np.abs(problem.Phi_path - problem.phi_goal) < 1e-9, axis=1)
        segments = np.flatnonzero(at_goal[1:] & at_goal[:-1])
        if segments.size:
            gaps = _point_clearances(problem, goal, segments, "end")
            near_goal = float(gaps.min())
            worst = int(segments[int(np.argmin(gaps.min(axis=1)))])
            if near_goal < eps[worst] - problem.goal_tolerance_m:
                return f"an obstacle is {near_goal:.3f} m from the goal"
    return ""


def _point_clearances(
    problem: DeformationProblem, tcp_m: FloatArray, segments: npt.NDArray[np.int64], end: str
) -> FloatArray:
    """Clearance of the robot (TCP at ``tcp_m`` (3,)) to the obstacles of ``segments`` (G, P).

    ``end`` picks the offsets of the segments' start (``"start"``) or end (``"end"``).
    """
    shape = (segments.size, problem.obstacles_m.shape[1], 3)
    if problem.rigid_pairs:
        assert problem.start_offsets_m is not None and problem.end_offsets_m is not None
        r0 = tcp_m[None, None, :] + problem.start_offsets_m[segments]
        r1 = tcp_m[None, None, :] + problem.end_offsets_m[segments]
    else:
        offsets = problem.start_offsets_m if end == "start" else problem.end_offsets_m
        r0 = np.broadcast_to(
            tcp_m[None, None, :] + (0.0 if offsets is None else offsets[segments]), shape
        )
        r1 = r0
    a = problem.obstacles_m[segments]
    b = a if problem.obstacle_ends_m is None else problem.obstacle_ends_m[segments]
    d = capsule_segment_distances(r0, r1, a, b)[0]
    if problem.clearance_offset_m is not None:
        d = d - problem.clearance_offset_m[segments]
    return d


def current_clearance(problem: DeformationProblem) -> float:
    """Clearance of the robot now (``w_curr`` at ``z_n``) to the obstacles of segment 1.

    Computed once per problem (the adapter's relaxation and :func:`certainly_infeasible`
    both ask; :func:`with_eps_o` carries it over).
    """
    cached: float | None = problem.__dict__.get("_current_m")
    if cached is None:
        current = _points(problem.phi_now[None, :], problem.w_curr)[0]
        cached = float(_point_clearances(problem, current, np.array([0]), "start").min())
        object.__setattr__(problem, "_current_m", cached)  # frozen: a derived cache only
    return cached


def with_eps_o(problem: DeformationProblem, eps_o_m: float | FloatArray) -> DeformationProblem:
    """``problem`` with another ``eps_o``, keeping what does not depend on it (the current
    clearance, the pair kernel) instead of computing it again."""
    out = replace(problem, eps_o_m=eps_o_m)
    for key in ("_current_m", "_kernel"):
        if key in problem.__dict__:
            object.__setattr__(out, key, problem.__dict__[key])
    return out


def deform(
    problem: DeformationProblem,
    *,
    analytic: bool = True,
    max_iterations: int = 60,
    max_time_ms: float = math.inf,
    tolerance: float = 1e-4,
    active_obstacles: int = 16,
    prefilter: int = 0,
    reference: bool = False,
    solver: Literal["convex", "slsqp"] = "convex",
) -> DeformationResult:
    """Solve eq. 3.1: sequential convex programming (default) or SLSQP.

    Args:
        problem: the replan.
        analytic: pass the analytic gradient and Jacobians (default). ``False`` lets scipy
            approximate them by forward differences -- the baseline of
            ``benchmarks/adaptation_replan.py``.
        max_iterations: SLSQP iteration limit (bounds the replan time).
        max_time_ms: wall-time budget; the solver stops after the iteration that exceeds
            it (its iterate is then accepted only if it passes the hard check).
        active_obstacles: the solver sees only this many obstacles per segment, the ones
            nearest to the warm start (0: all); the result is checked against all, and
            re-solved with all when one of the others came too close.
        tolerance: SLSQP ``ftol`` on the objective normalised by its warm-start value (so
            the stopping rule is relative: ``1e-4`` is 0.01 % of the warm start's distance).
        prefilter: before the warm start, keep only this many obstacles (pairs) per segment,
            the ones nearest to ``w_curr`` (0: all); body geometry has ``K x 2 P`` pairs per
            segment, and the warm-start search evaluates every demonstration on them.
        reference: the generic per-pair formulation with one SLSQP constraint per part
            (the code before issue 10/12's speed-up), for benchmarks' same-run baseline.
        solver: ``"convex"``: :func:`_solve_convex` on ``rigid_pairs`` problems (every
            iterate feasible, see there; elastic steps from an infeasible start), SLSQP
            where it does not apply;
            ``"slsqp"``: SLSQP on the soft minimum (the solver before it, a baseline).

    Returns:
        The deformed weights, or ``feasible=False`` with the reason; in that case ``w`` is
        ``w_curr`` (the caller decides the fallback).
    """
    token = _use_reference.set(reference)
    try:
        if reference or not analytic:
            return _deform_reference(
                problem, analytic, max_iterations, max_time_ms, tolerance, active_obstacles,
                prefilter,
            )  # fmt: skip
        return _deform_fast(
            problem, max_iterations, max_time_ms, tolerance, active_obstacles, prefilter,
            convex=solver == "convex" and _pair_kernel(problem) is not None,
        )  # fmt: skip
    finally:
        _use_reference.reset(token)


def _deform_fast(
    problem: DeformationProblem,
    max_iterations: int,
    max_time_ms: float,
    tolerance: float,
    active_obstacles: int,
    prefilter: int,
    convex: bool,
) -> DeformationResult:
    """:func:`deform`'s steps with every hard distance evaluation computed once.

    The mean's check and the warm-start search share one batch (mean, ``w_curr`` and the
    demonstrations); the result's check and its reported distance share one evaluation.
    """
    started = time.perf_counter()
    memo: dict[bytes, FloatArray] = {}

    def distances(w: FloatArray) -> FloatArray:
        """Hard pair clearances (S, P) of the full problem at ``w``, once per ``w``."""
        key = w.tobytes()
        if key not in memo:
            memo[key] = _hard_distances(problem, _points(problem.Phi_path, w))
        return memo[key]

    def done(w: FloatArray, feasible: bool, iterations: int, reason: str = "") -> DeformationResult:
        return DeformationResult(
            w=w,
            feasible=feasible,
            min_distance_m=float(distances(w).min()),
            mahalanobis=_objective(problem, w)[0],
            iterations=iterations,
            solve_time_ms=(time.perf_counter() - started) * 1e3,
            reason=reason,
        )

    mean = np.array(problem.mean_w, dtype=np.float64)
    w_curr = np.array(problem.w_curr, dtype=np.float64)
    # No obstacle in the way of the mean (and no jump to get there): nothing to optimise.
    if _is_feasible(problem, mean, distances(mean))[0]:
        return done(mean, True, 0)
    hopeless = certainly_infeasible(problem)
    if hopeless:
        return done(w_curr, False, 0, hopeless)
    candidates = _nearest_obstacles(problem, w_curr, prefilter, distances(w_curr))
    deadline = started + max_time_ms / 1e3
    if convex:
        # Every pair of the prefiltered problem is a constraint of its own (no active
        # subset, no soft minimum): the convex solver's iterates stay feasible for them.
        # A feasible w_curr (the previous solution) is the warm start: the solver never
        # ends farther from the mean than its start, and the plan does not jump to another
        # way around the person; otherwise the farthest of it and the demonstrations.
        # (The candidates are compared on all the solver's pairs: their kernel is built
        # already, and a nearest-pairs subproblem cost more than it saved.)
        if _is_feasible(problem, w_curr, distances(w_curr))[0]:
            x0 = w_curr
        else:
            x0 = choose_warm_start(candidates)
        try:
            w, iterations, message = _solve_convex(
                candidates, x0, max_iterations, _CONVEX_TOLERANCE, deadline
            )
        except ValueError as exc:
            return done(w_curr, False, 0, f"solver error: {exc}")
        feasible, reason = _is_feasible(problem, w, distances(w))
        if feasible:
            return done(w, True, iterations)
        # No SLSQP after it: it cost 20-200 ms per such replan, without a budget in the
        # bench and past the budget live, where the elastic steps find about as many
        # deformations (_ELASTIC_PROGRESS_M). The caller's fallback (stop / temporal) follows.
        if _is_feasible(problem, x0, distances(x0))[0]:
            return done(x0, True, iterations)
        return done(w_curr, False, iterations, reason or message)
    # The warm start (choose_warm_start) is picked on the solver's pairs of w_curr, the
    # nearest ``active_obstacles`` per segment: a choice among starts, which the full check
    # of the result does not depend on; a demonstration chosen gets its own nearest pairs.
    near = _nearest_obstacles(candidates, w_curr, active_obstacles)
    x0 = choose_warm_start(near)
    if np.array_equal(x0, w_curr):
        solver_problem = near
    else:
        solver_problem = _nearest_obstacles(candidates, x0, active_obstacles)
    try:
        w, iterations, message = _solve(
            solver_problem, x0, True, max_iterations, tolerance, deadline
        )
        feasible, reason = _is_feasible(problem, w, distances(w))
        if not feasible and solver_problem is not problem and time.perf_counter() < deadline:
            # An obstacle outside the active set came too close: once more with all of them.
            w, more, message = _solve(problem, w, True, max_iterations, tolerance, deadline)
            iterations += more
            feasible, reason = _is_feasible(problem, w, distances(w))
    except (ValueError, np.linalg.LinAlgError) as exc:
        return done(w_curr, False, 0, f"solver error: {exc}")
    if not feasible:
        # The warm start itself may be a valid (if less close to the mean) answer.
        if _is_feasible(problem, x0, distances(x0))[0]:
            return done(x0, True, iterations)
        return done(w_curr, False, iterations, reason or message)
    return done(w, True, iterations)


def _deform_reference(
    problem: DeformationProblem,
    analytic: bool,
    max_iterations: int,
    max_time_ms: float,
    tolerance: float,
    active_obstacles: int,
    prefilter: int,
) -> DeformationResult:
    started = time.perf_counter()

    def done(w: FloatArray, feasible: bool, iterations: int, reason: str = "") -> DeformationResult:
        d = float(clearances(problem, w[None, :])[0])
        return DeformationResult(
            w=w,
            feasible=feasible,
            min_distance_m=d,
            mahalanobis=_objective(problem, w)[0],
            iterations=iterations,
            solve_time_ms=(time.perf_counter() - started) * 1e3,
            reason=reason,
        )

    # No obstacle in the way of the mean (and no jump to get there): nothing to optimise.
    mean = np.array(problem.mean_w, dtype=np.float64)
    if _is_feasible(problem, mean)[0]:
        return done(mean, True, 0)

    hopeless = certainly_infeasible(problem)
    if hopeless:
        return done(np.array(problem.w_curr), False, 0, hopeless)
    candidates = _nearest_obstacles(problem, problem.w_curr, prefilter)
    x0 = choose_warm_start(candidates)
    deadline = started + max_time_ms / 1e3
    solver_problem = _nearest_obstacles(candidates, x0, active_obstacles)
    try:
        w, iterations, message = _solve(
            solver_problem, x0, analytic, max_iterations, tolerance, deadline
        )
        feasible, reason = _is_feasible(problem, w)
        if not feasible and solver_problem is not problem and time.perf_counter() < deadline:
            # An obstacle outside the active set came too close: once more with all of them.
            w, more, message = _solve(problem, w, analytic, max_iterations, tolerance, deadline)
            iterations += more
            feasible, reason = _is_feasible(problem, w)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return done(np.array(problem.w_curr), False, 0, f"solver error: {exc}")
    if not feasible:
        # The warm start itself may be a valid (if less close to the mean) answer.
        if _is_feasible(problem, x0)[0]:
            return done(x0, True, iterations)
        return done(np.array(problem.w_curr), False, iterations, reason or message)
    return done(w, True, iterations)


def _nearest_obstacles(
    problem: DeformationProblem, w: FloatArray, k: int, d: FloatArray | None = None
) -> DeformationProblem:
    """``problem`` with only the ``k`` obstacles per segment nearest to ``w``'s segment.

    Far particles carry ~zero soft-min weight; the hard check afterwards uses all of them.
    ``d``: the hard clearances (S, P) at ``w`` when the caller has them.
    """
    P = problem.obstacles_m.shape[1]
    if k <= 0 or k >= P:
        return problem
    if d is None:
        d = _hard_distances(problem, _points(problem.Phi_path, w))  # (S, P)
    idx = np.argpartition(d, k - 1, axis=1)[:, :k]  # (S, k)

    def take(a: FloatArray | None) -> FloatArray | None:
        if a is None:
            return None
        if a.ndim == 2:
            return np.take_along_axis(a, idx, axis=1)
        return np.take_along_axis(a, idx[:, :, None], axis=1)

    nearest = take(problem.obstacles_m)
    assert nearest is not None
    return replace(
        problem,
        obstacles_m=nearest,
        obstacle_ends_m=take(problem.obstacle_ends_m),
        clearance_offset_m=take(problem.clearance_offset_m),
        start_offsets_m=take(problem.start_offsets_m),
        end_offsets_m=take(problem.end_offsets_m),
    )


def _solve(
    problem: DeformationProblem,
    x0: FloatArray,
    analytic: bool,
    max_iterations: int,
    tolerance: float,
    deadline: float,
) -> tuple[FloatArray, int, str]:
    """SLSQP on eq. 3.1 from ``x0``; returns ``(w, iterations, message)``."""
    if analytic and not _use_reference.get():
        return _solve_fast(problem, x0, max_iterations, tolerance, deadline)
    # SLSQP is sensitive to scaling: optimise the whitened u = (w - mu_w) / sigma_w, whose
    # objective is |u|^2 (identity Hessian), and map Jacobians by the chain rule.
    sigma = np.sqrt(problem.var_w)

    def to_w(u: FloatArray) -> FloatArray:
        out: FloatArray = problem.mean_w + sigma * u
        return out

    obstacles = _cached(problem, obstacle_constraint)
    obstacle_value = _cached(problem, obstacle_values)
    jump = _cached(problem, _jump_constraint)
    goal = _cached(problem, _goal_constraint)
    constraints: list[dict[str, Any]] = [
        {"type": "ineq", "fun": lambda u: obstacle_value(to_w(u))},
        {"type": "ineq", "fun": lambda u: jump(to_w(u))[0]},
    ]
    if problem.phi_goal is not None:
        constraints.append({"type": "ineq", "fun": lambda u: goal(to_w(u))[0]})
    if analytic:
        constraints[0]["jac"] = lambda u: obstacles(to_w(u))[1] * sigma
        constraints[1]["jac"] = lambda u: jump(to_w(u))[1] * sigma
        if problem.phi_goal is not None:
            constraints[2]["jac"] = lambda u: goal(to_w(u))[1] * sigma
    height = _height_constraint(problem, x0)
    if height is not None:
        height_jac = height[1] * sigma
        # The height constraint is affine in w: its value at the mean plus the Jacobian.
        height_offset = height[0] + height[1] @ (problem.mean_w - x0)
        constraints.append({"type": "ineq", "fun": lambda u: height_offset + height_jac @ u})
        if analytic:
            constraints[-1]["jac"] = lambda u: height_jac
    u0 = (x0 - problem.mean_w) / sigma
    scale = max(float(u0 @ u0), 1.0)  # objective of order 1 for a relative ftol

    def out_of_time(_: FloatArray) -> None:
        if time.perf_counter() > deadline:
            raise StopIteration

    result = optimize.minimize(
        (lambda u: (float(u @ u) / scale, (2.0 / scale) * u))
        if analytic
        else (lambda u: float(u @ u) / scale),
        u0,
        jac=True if analytic else None,
        method="SLSQP",
        constraints=constraints,
        options={"maxiter": max_iterations, "ftol": tolerance},
        callback=out_of_time if math.isfinite(deadline) else None,
    )
    w = to_w(np.asarray(result.x, dtype=np.float64))
    return w, int(getattr(result, "nit", 0)), str(result.message)


def _solve_fast(
    problem: DeformationProblem,
    x0: FloatArray,
    max_iterations: int,
    tolerance: float,
    deadline: float,
) -> tuple[FloatArray, int, str]:
    """:func:`_solve` with analytic derivatives and every inequality in one constraint.

    Same problem and scaling; scipy's per-constraint bookkeeping and the separate
    value/Jacobian distance evaluations of the reference path are what this saves.
    """
    sigma = np.sqrt(problem.var_w)
    mean = problem.mean_w
    constraints = _Constraints(problem)

    def values(u: FloatArray) -> FloatArray:
        constraints.at(mean + sigma * u)
        return constraints.values

    def jacobian(u: FloatArray) -> FloatArray:
        constraints.at(mean + sigma * u)
        out: FloatArray = constraints.jacobian_w() * sigma
        return out

    u0 = (x0 - mean) / sigma
    scale = max(float(u0 @ u0), 1.0)  # objective of order 1 for a relative ftol

    def out_of_time(_: FloatArray) -> None:
        if time.perf_counter() > deadline:
            raise StopIteration

    result = optimize.minimize(
        lambda u: (float(u @ u) / scale, (2.0 / scale) * u),
        u0,
        jac=True,
        method="SLSQP",
        constraints=[{"type": "ineq", "fun": values, "jac": jacobian}],
        options={"maxiter": max_iterations, "ftol": tolerance},
        callback=out_of_time if math.isfinite(deadline) else None,
    )
    w = mean + sigma * np.asarray(result.x, dtype=np.float64)
    return w, int(getattr(result, "nit", 0)), str(result.message)


# Margin (metres of clearance above the bound) within which a pair enters the QP of an
# iteration from the start; the others are added when the step would violate their
# linearisation (checked for every pair, which costs a few element-wise operations).
_QP_PAIR_MARGIN_M = 0.02


def _icosphere_normals() -> FloatArray:
    """The 42 unit normals of a once-subdivided icosahedron: 12 vertices, 30 edge midpoints."""
    t = (1.0 + math.sqrt(5.0)) / 2.0
    base = [(-1, t, 0), (1, t, 0), (-1, -t, 0), (1, -t, 0)]
    vertices = np.array(
        [v for a, b, c in base for v in ((a, b, c), (c, a, b), (b, c, a))], dtype=np.float64
    )
    vertices /= np.linalg.norm(vertices, axis=1)[:, None]
    gram = vertices @ vertices.T
    edge = np.isclose(gram, gram[~np.eye(12, dtype=bool)].max())  # the nearest neighbours
    i, j = np.nonzero(np.triu(edge))
    mids = vertices[i] + vertices[j]
    normals = np.concatenate([vertices, mids / np.linalg.norm(mids, axis=1)[:, None]])
    return normals


# The jump and goal balls |d| <= r of the convex solver as the polytope {e_i . d <= r h}
# with these 42 normals (an icosphere's): the polytope's vertices are at r h R, R its
# circumradius for h = 1, so h = 1 / R puts it inside the ball. Every constraint of the QP
# is then affine and exact (no cutting planes, no step rule): the solver keeps at least
# 93 % of the ball's radius in every direction, and all of it towards the face centres.
_BALL_NORMALS = _icosphere_normals()
_BALL_INRADIUS = 1.0 / float(
    np.linalg.norm(
        spatial_geometry.HalfspaceIntersection(
            np.hstack([_BALL_NORMALS, -np.ones((len(_BALL_NORMALS), 1))]), np.zeros(DIM)
        ).intersections,
        axis=1,
    ).max()
)
# The convex solver stops when an iteration lowers |u|^2 by less than this fraction (every
# iterate is feasible, so stopping early only costs optimality): on the eq. 3.1 problems
# of seeds 10 and 11, p95 6 iterations instead of 8 at 1e-4, the objective within 0.04 %
# (p95, 0.9 % at worst) of the converged one. The pair margin above was compared on the
# same problems (the rows and QP solves per replan). The adapter also caps the iterations
# (AdapterConfig.max_convex_iterations, a real-time iteration).
_CONVEX_TOLERANCE = 1e-3


# Weight of the elastic QP's squared slack (metres) against |u|^2: a millimetre of slack
# costs as much as 10 whitened standard deviations of deformation, so the elastic step
# first restores feasibility and only then looks at the mean.
_ELASTIC_WEIGHT = 1e8
# An elastic step that lowers the largest violation by less than this has stalled: the
# solver gives up. Chosen on the 212 eq. 3.1 problems with an infeasible start of spatial
# seed 100 (not a reported seed; deform CPU time, no budget): 193 deformations found, as
# many as without the rule, at p95 8.7 ms instead of 55 ms (SLSQP alone: 194, p95 148 ms).
# 1 mm found as many there and 2 fewer of 308 on seed 1.
_ELASTIC_PROGRESS_M = 1e-4


def _elastic_qp(rows: FloatArray, bounds: FloatArray) -> tuple[FloatArray, float]:
    """``min |u|^2 + W t^2  s.t.  rows u + t >= bounds, t >= 0`` (``W``: ``_ELASTIC_WEIGHT``).

    The elastic form of an inconsistent QP (as SNOPT's elastic mode): one slack ``t``
    (metres; every row is a clearance, a height or a ball face in metres) shared by all
    rows, so the solution lowers the largest violation of the linearised constraints.
    Always feasible (``t`` large enough satisfies every row). Returns ``(u, t)``; raises
    ``ValueError`` only for a numerically failed solve.
    """
    m, nw = rows.shape
    # In the scaled slack tau = sqrt(W) t the Hessian is the identity: quadprog declared a
    # consistent problem inconsistent with W on the diagonal of the Hessian.
    scale = 1.0 / math.sqrt(_ELASTIC_WEIGHT)
    A = np.zeros((m + 1, nw + 1))
    A[:m, :nw] = rows
    A[:m, nw] = scale
    A[m, nw] = 1.0
    b = np.concatenate([bounds, [0.0]])
    x: FloatArray = quadprog.solve_qp(np.eye(nw + 1), np.zeros(nw + 1), A.T.copy(), b)[0]
    return x[:nw], max(float(x[nw]) * scale, 0.0)


def _solve_convex(
    problem: DeformationProblem,
    x0: FloatArray,
    max_iterations: int,
    tolerance: float,
    deadline: float,
) -> tuple[FloatArray, int, str]:
    """Eq. 3.1 by sequential convex programming on the hard pair constraints.

    Whitened variables ``u = (w - mu_w) / sigma_w`` make the objective ``|u|^2``. Each pair
    clearance of a ``rigid_pairs`` problem, ``c_{t,j}(w) = dist(y_t + capsule, human
    capsule) - r``, is the distance of ``y_t`` to a convex set (the Minkowski difference of
    the two axes, a parallelogram) minus a constant, and ``y_t = phi_t W`` is linear in
    ``w``: ``c_{t,j}`` is *convex* in ``w``, so its linearisation at the iterate ``w_k`` is
    a global lower bound, ``c(w) >= c(w_k) + g^T (w - w_k)`` (``g = n (x) phi_t``, ``n``
    the closest-point direction, the Jacobian of eq. 3.2 for link capsules). Iteration
    ``k`` solves the QP

        min |u|^2   s.t.   c_{t,j}(u_k) + g_{t,j}^T (u - u_k) >= eps_t   (every pair)
                           height rows (affine, exact)
                           faces of the polytopes inscribed in the jump and goal balls

    (Goldfarb-Idnani dual active set, ``quadprog``: a few dozen microseconds at this size)
    and takes its solution as the next iterate. Every solution satisfies the true pair
    constraints (an inner approximation, no soft minimum and no line search), and the
    balls ``|d(u)| <= r`` (jump bound at ``z_n``, goal bound) by construction: they enter
    as the 42 faces of the polytope inside each (``_BALL_NORMALS``, at least 93 % of the
    radius in every direction), so every row is affine. Once an iterate is feasible every
    later one is, and ``|u|^2`` never increases (``u_k`` is feasible for its own QP):
    stopping at the deadline or the iteration limit leaves a valid plan, at least as close
    to the mean as the warm start. (The balls were cutting planes before: tangent planes
    added and the QP solved again until the solution was within 1 % of ``r``, then a step
    rule: 16 QPs per deform in the slowest tenth of spatial seed 1's problems. On the 1153
    problems of seeds 100 and 101 the polytope finds a deformation on the same 753, at a
    deform CPU p99 of 4.2 ms instead of 9.5.)

    Pairs within ``_QP_PAIR_MARGIN_M`` of their bound are rows from the start; after each
    QP the linearisation of every other pair is evaluated at the solution (a task-space
    step ``n . (y_t(u) - y_t(u_k))``, cheap for all pairs) and violated ones are added.

    From an infeasible warm start the linearised QP can be inconsistent (it is an inner
    approximation); that iteration solves the *elastic* QP instead (:func:`_elastic_qp`:
    one slack on every row, heavily weighted), whose step lowers the largest violation.
    When an elastic step does not lower it by 0.1 mm the solver stops with
    the infeasible iterate: it has stalled near a point of least infeasibility, and the
    caller's hard check reports no deformation. (Issue 10: SLSQP, the fallback before, ran
    on these without a budget in the bench, at 20-200 ms each; in spatial seed 2 it found a
    deformation in 1 of 128 such replans.)

    Raises:
        ValueError: a QP failed numerically (quadprog's own error on a degenerate problem).

    Returns ``(w, iterations, message)``.
    """
    kernel = _pair_kernel(problem)
    if kernel is None:
        raise ValueError("the convex solver needs a rigid_pairs problem")
    n = problem.n_basis
    nw = DIM * n
    sigma = np.sqrt(problem.var_w)
    mean = problem.mean_w
    S, J = kernel.shape
    Phi_path = problem.Phi_path
    # y_t(u) = y_t(mean) + Phi_t (sigma_d u_d) per axis: (S + 1, 3) from u (3 N,)
    sig = sigma.reshape(DIM, n)
    y_mean = _points(Phi_path, mean)
    Phi_end = Phi_path[1:]
    # Pair row of axis d: n_d(t, j) * Phi_end[t] * sigma_d, assembled per active pair.
    Phi_sig = Phi_end[:, None, :] * sig[None, :, :]  # (S, 3, N)
    offset = np.zeros((S, J)) if problem.clearance_offset_m is None else problem.clearance_offset_m
    limit = offset + problem.eps_o[:, None]  # the axis distance each pair must keep (S, J)
    fixed_rows: list[FloatArray] = []
    fixed_b: list[FloatArray] = []
    if problem.Phi_grid is not None and math.isfinite(problem.min_height_m):
        height = np.zeros((problem.Phi_grid.shape[0], nw))
        height[:, 2 * n :] = problem.Phi_grid * sig[2]
        fixed_rows.append(height)
        fixed_b.append(problem.min_height_m - problem.Phi_grid @ mean[2 * n :])

    def ball_faces(phi: FloatArray, centre: FloatArray, radius: float) -> None:
        """Rows of the polytope inscribed in the ball ``|M u + m0| <= radius``.

        ``d(u) = M u + m0`` (3,) is the path point at ``phi`` minus the centre: its faces
        ``e_i . d(u) <= radius * _BALL_INRADIUS`` (``e_i``: ``_BALL_NORMALS``).
        """
        M = np.zeros((DIM, nw))
        for d in range(DIM):
            M[d, d * n : (d + 1) * n] = phi * sig[d]
        m0 = (mean - centre).reshape(DIM, n) @ phi
        fixed_rows.append(-(_BALL_NORMALS @ M))
        fixed_b.append(_BALL_NORMALS @ m0 - radius * _BALL_INRADIUS)

    ball_faces(problem.phi_now, problem.w_curr, math.sqrt(problem.eps_w_m2))
    if problem.phi_goal is not None:
        ball_faces(problem.phi_goal, mean, problem.goal_tolerance_m)
    F = np.concatenate(fixed_rows)  # every affine row: heights and ball faces (m_f, 3 N)
    f = np.concatenate(fixed_b)
    eye = np.eye(nw)
    zero = np.zeros(nw)

    def geometry(u: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Task-space path (S + 1, 3), axis distances (S, J), unit directions (3, S, J)."""
        y = y_mean + Phi_path @ (sig * u.reshape(DIM, n)).T
        axis, _, diff = kernel.closest(y[1:])
        with np.errstate(invalid="ignore", divide="ignore"):
            inv = np.where(axis > 0.0, 1.0 / axis, 0.0)
        return y, axis, diff * inv

    def violation_m(u: FloatArray, axis: FloatArray) -> float:
        """The largest shortfall of a pair or an affine row at ``u`` (metres, >= 0)."""
        return max(float(np.max(limit - axis, initial=0.0)), float(np.max(f - F @ u)), 0.0)

    u = (x0 - mean) / sigma
    y, axis, normal = geometry(u)
    iterations, message = 0, "iteration limit"
    violation = violation_m(u, axis)
    feasible = violation <= 1e-9
    while iterations < max_iterations:
        iterations += 1
        active = axis - limit < _QP_PAIR_MARGIN_M
        elastic = 0.0  # the elastic QP's slack in this iteration (0: the plain QP solved)
        while True:
            t_idx, j_idx = np.nonzero(active)
            # g . u >= limit - axis + g . u_k for the active pairs (rows (m, 3 N))
            g = (normal[:, t_idx, j_idx].T[:, :, None] * Phi_sig[t_idx]).reshape(-1, nw)
            b = limit[t_idx, j_idx] - axis[t_idx, j_idx] + g @ u
            rows = np.concatenate([g, F])
            bounds = np.concatenate([b, f])
            try:
                u_qp: FloatArray = quadprog.solve_qp(eye, zero, rows.T.copy(), bounds)[0]
            except ValueError:
                if feasible:
                    # u_k satisfies this QP's rows: only rounding can make it fail; u_k is
                    # a valid answer
                    return mean + sigma * u, iterations, "qp failed at a feasible iterate"
                # The linearisation at an infeasible iterate is inconsistent: the elastic
                # QP instead, which always has a solution.
                u_qp, slack_m = _elastic_qp(rows, bounds)
                elastic = max(elastic, slack_m)
            # The linearisation of every pair at u_qp (task-space step along n).
            step_y = (y_mean + Phi_path @ (sig * u_qp.reshape(DIM, n)).T - y)[1:]  # (S, 3)
            linear = axis - limit + np.einsum("dsj,sd->sj", normal, step_y)
            # (an elastic step may leave its rows short by its slack: those are not missed)
            missed = (linear < -1e-9 - elastic) & ~active
            if not np.any(missed):
                break
            active |= missed
        before = float(u @ u)
        step_norm = float(np.linalg.norm(u_qp - u))
        u = u_qp
        y, axis, normal = geometry(u)
        after = float(u @ u)
        was_feasible = feasible
        worst = violation_m(u, axis)
        feasible = worst <= 1e-9
        # Elastic steps lower the largest violation (the pairs' linearisations are lower
        # bounds, so each row is short by at most the slack after the step): one that does
        # not lower it by _ELASTIC_PROGRESS_M has stalled at a point of least infeasibility
        # -- no deformation found (the caller falls back).
        if not feasible and elastic > 0.0 and worst > violation - _ELASTIC_PROGRESS_M:
            message = "infeasible: the elastic steps stalled"
            break
        violation = worst
        if (
            was_feasible
            and feasible
            and (
                step_norm <= 1e-9 * (1.0 + math.sqrt(after))
                or before - after <= tolerance * max(after, 1.0)
            )
        ):
            message = "converged"
            break
        if time.perf_counter() > deadline:
            message = "time budget"
            break
    return mean + sigma * u, iterations, message
