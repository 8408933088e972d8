"""Run-time decision (thesis eq. 2.13) and robot response (eq. 2.14) for a partial observation.

Notation: ``K`` components, human weights of dimension ``P = Dh N``, an observation of
``T`` samples ``o`` (stacked, ``M = T Dh``) with within-observation progress ``u`` ``(T,)``
and ``G`` candidate phase ends :math:`z_{end}` (phase of sample ``t``: :math:`z_{end} u_t`).

For every component and candidate the evidence
:math:`\\log\\mathcal{N}(o \\mid H\\mu^g_k, S)`, :math:`S = \\sigma_o I + H\\Sigma^g_k H^T`, and the
squared Mahalanobis distance :math:`r^T S^{-1} r` (``r = o - H mu``) are computed in weight
space with the Woodbury identity, :math:`A = \\Sigma^{-1} + \\sigma_o^{-1} H^T H` (``P x P``
instead of ``M x M``), batched over all ``G K`` pairs in one factorisation. The phase end of
each component is the best candidate (profile likelihood), the responsibilities are
eq. (2.5) on these evidences, ``k* = argmax`` (eq. 2.13), and the answer is "unknown" when
the observation is novel for every component: :math:`r^T S^{-1} r` above the chi-square
quantile ``chi2.isf(runtime_novelty_p, M)``. The chosen expert is then conditioned on the
observation (eq. 2.14) and its posterior robot mean is the response.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import linalg, special

from kobo.common.promp import InteractionProMP, ProMP, RBFBasis

__all__ = [
    "Decision",
    "GateCache",
    "decide",
    "posterior_mean",
    "posterior_mean_woodbury",
    "score_observation",
]

Array = npt.NDArray[np.float64]
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class GateCache:
    """Per-component gating quantities precomputed once per library change.

    ``means`` ``(K, P)``, ``precisions`` :math:`\\Sigma_k^{-1}` ``(K, P, P)``, ``log_dets``
    ``(K,)``, ``log_alphas`` ``(K,)``, ``ids`` ``(K,)``.
    """

    means: Array
    precisions: Array
    log_dets: Array
    log_alphas: Array
    ids: tuple[int, ...]

    @classmethod
    def build(
        cls, means: Array, chols: Array, log_alphas: Array, ids: tuple[int, ...]
    ) -> GateCache:
        eye = np.eye(means.shape[1])
        inv_l = np.linalg.solve(chols, np.broadcast_to(eye, chols.shape))
        precisions = np.einsum("kji,kjl->kil", inv_l, inv_l)
        log_dets = 2.0 * np.sum(np.log(np.diagonal(chols, axis1=1, axis2=2)), axis=1)
        return cls(means.copy(), precisions, log_dets, log_alphas.copy(), ids)


def score_observation(
    cache: GateCache,
    basis: RBFBasis,
    n_human: int,
    progress: npt.ArrayLike,
    values: npt.ArrayLike,
    noise_var: float,
    grid: npt.ArrayLike,
) -> tuple[Array, Array]:
    """Log evidence and squared Mahalanobis distance, both shape ``(G, K)``.

    ``progress`` ``(T,)``, ``values`` ``(T, Dh)`` (normalised); ``grid`` holds candidate
    phase ends, ``(G,)`` shared by all components or ``(G, K)`` one column per component.
    """
    u = np.asarray(progress, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    K = cache.means.shape[0]
    g = np.asarray(grid, dtype=np.float64)
    n = basis.n_basis
    T, G = u.size, g.shape[0]
    P = n_human * n
    if g.ndim == 1:  # shared candidates: evaluate the basis once, broadcast over K
        phi = basis((g[:, None] * u).reshape(-1)).reshape(G, 1, T, n)
    else:
        phi = basis((g[..., None] * u).reshape(-1)).reshape(G, K, T, n)
    phi_t = phi.transpose(0, 1, 3, 2)  # (G, 1|K, N, T)
    gram = phi_t @ phi  # (G, 1|K, N, N)
    A = np.repeat(cache.precisions[None], G, axis=0)  # (G, K, P, P)
    for d in range(n_human):
        A[:, :, d * n : (d + 1) * n, d * n : (d + 1) * n] += gram / noise_var
    mu_t = cache.means.reshape(K, n_human, n).transpose(0, 2, 1)  # (K, N, Dh)
    r = y - phi @ mu_t  # (G, K, T, Dh)
    rr = np.einsum("gktd,gktd->gk", r, r)
    b = (phi_t @ r).transpose(0, 1, 3, 2).reshape(G, K, P)  # H^T r, eq. 2.4 layout
    L = np.linalg.cholesky(A)
    log_det_a = 2.0 * np.sum(np.log(np.diagonal(L, axis1=2, axis2=3)), axis=2)
    # b^T A^{-1} b = |L^{-1} b|^2: block forward substitution (blocks of one dimension's
    # N weights), vectorised over the G K pairs; numpy has no batched triangular solve,
    # and a batched LU solve of the whole system costs 3x more.
    z = np.empty_like(b)
    for d in range(n_human):
        blk = slice(d * n, (d + 1) * n)
        rhs = b[..., blk] - np.einsum("gkij,gkj->gki", L[..., blk, : d * n], z[..., : d * n])
        z[..., blk] = np.linalg.solve(L[..., blk, blk], rhs[..., None])[..., 0]
    d2 = rr / noise_var - np.einsum("gkp,gkp->gk", z, z) / noise_var**2
    m = T * n_human
    log_ml = -0.5 * (m * (_LOG_2PI + math.log(noise_var)) + cache.log_dets + log_det_a + d2)
    return log_ml, d2


def posterior_mean(
    expert: ProMP, n_human: int, phase: Array, values: Array, noise_var: float
) -> Array:
    """Mean of eq. (2.14) only, ``(Q,)``: :math:`\\mu + \\Sigma H^T S^{-1}(o - H\\mu)`.

    The same as :func:`kobo.common.gaussian.condition_linear` without forming the posterior
    covariance (the response is the posterior mean); ``H`` is never built densely.
    """
    n = expert.basis.n_basis
    phi = expert.basis(phase)  # (T, N)
    L = expert.weights.chol  # (Q, Q)
    mu = expert.weights.mean
    # H L: block row d of H is phi at the weight block of dimension d.
    hl = np.concatenate([phi @ L[d * n : (d + 1) * n, :] for d in range(n_human)])  # (M, Q)
    S = hl @ hl.T + noise_var * np.eye(hl.shape[0])
    r = values.T.reshape(-1) - np.concatenate(
        [phi @ mu[d * n : (d + 1) * n] for d in range(n_human)]
    )
    x = linalg.cho_solve(
        linalg.cho_factor(S, lower=True, check_finite=False), r, check_finite=False
    )
    out: Array = mu + L @ (hl.T @ x)
    return out


def posterior_mean_woodbury(
    expert: ProMP,
    n_human: int,
    precision_hh: Array,
    phase: Array,
    values: Array,
    noise_var: float,
) -> Array:
    """:func:`posterior_mean` in the ``P``-dimensional human-weight space (Woodbury).

    :math:`H^T S^{-1} r = H^T r/\\sigma_o - H^T H A^{-1} H^T r/\\sigma_o^2` with
    :math:`A = \\Sigma_{hh}^{-1} + H^T H/\\sigma_o` (``P x P``; ``precision_hh`` is
    :math:`\\Sigma_{hh}^{-1}`), then :math:`\\mu + \\Sigma_{:,h} H^T S^{-1} r`; no ``M x M`` matrix.
    """
    n = expert.basis.n_basis
    p = n_human * n
    phi = expert.basis(phase)  # (T, N)
    L = expert.weights.chol
    mu = expert.weights.mean
    r = values - phi @ mu[:p].reshape(n_human, n).T  # (T, Dh)
    b = (phi.T @ r).T.reshape(p)  # H^T r
    gram = phi.T @ phi
    A = precision_hh + np.kron(np.eye(n_human), gram) / noise_var
    a = linalg.cho_solve(
        linalg.cho_factor(A, lower=True, check_finite=False), b, check_finite=False
    )
    hth_a = (gram @ a.reshape(n_human, n).T).T.reshape(p)
    v = b / noise_var - hth_a / noise_var**2
    cross = L @ L[:p].T  # Sigma[:, :P], (Q, P)
    out: Array = mu + cross @ v
    return out


@dataclass(frozen=True, eq=False)
class Decision:
    """The answer for one observation; arrays are ``(K,)`` over the library's components."""

    state: Literal["skill", "unknown"]
    component_id: int  # k* (-1 when unknown)
    responsibilities: Array  # eq. (2.5) on the observation evidence
    log_evidence: Array
    mahalanobis_sq: Array
    threshold: float  # chi-square quantile for M = T Dh
    phase_end: float  # estimated phase of the last observed sample (for k*, or the best)
    observed_samples: int
    component_ids: tuple[int, ...]
    trajectory_phase: Array | None = None  # (S,) phases of the robot trajectory
    robot_trajectory: Array | None = None  # (S, Dr) posterior mean (eq. 2.14)
    robot_prior: Array | None = None  # (S, Dr) prior mean of k*
    duration_s: float = 0.0  # estimated duration of the whole motion (robot phase 0..1)


def decide(
    cache: GateCache,
    experts: dict[int, ProMP],
    n_human: int,
    progress: npt.ArrayLike,
    values: npt.ArrayLike,
    noise_var: float,
    grid: npt.ArrayLike,
    novelty_p: float,
    trajectory_samples: int,
    *,
    force: bool = False,
) -> Decision:
    """Eq. (2.13) with "unknown", then eq. (2.14) on the chosen expert (see module doc).

    ``force``: never "unknown" (condition the best component whatever its novelty).
    """
    u = np.asarray(progress, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    gr = np.asarray(grid, dtype=np.float64)
    K = len(cache.ids)
    if K == 0:
        return Decision(
            "unknown", -1, np.zeros(0), np.zeros(0), np.zeros(0), math.inf, 0.0, int(u.size), ()
        )
    basis = next(iter(experts.values())).basis
    # Coarse grid for all components, then a local refinement (a third of the coarse step
    # either side) of the leading component's phase only: it decides k* and its phase,
    # the other components keep their coarse score (at most a grid step of evidence off).
    log_ml, d2 = score_observation(cache, basis, n_human, u, y, noise_var, gr)
    cols = np.arange(K)
    best_g = np.argmax(log_ml, axis=0)  # (K,)
    ev, maha, z_best = log_ml[best_g, cols], d2[best_g, cols], gr[best_g]
    if gr.size > 1:
        lead = int(np.argmax(cache.log_alphas + ev))
        step = float(np.min(np.diff(np.sort(gr))))
        offsets = np.array([-2.0, -1.0, 1.0, 2.0]) * step / 3.0
        fine = np.clip(z_best[lead] + offsets, gr.min(), gr.max())  # (4,)
        one = GateCache(
            cache.means[lead : lead + 1],
            cache.precisions[lead : lead + 1],
            cache.log_dets[lead : lead + 1],
            cache.log_alphas[lead : lead + 1],
            (cache.ids[lead],),
        )
        log_f, d2_f = score_observation(one, basis, n_human, u, y, noise_var, fine)
        i = int(np.argmax(log_f[:, 0]))
        if log_f[i, 0] > ev[lead]:
            ev, maha, z_best = ev.copy(), maha.copy(), z_best.copy()
            ev[lead], maha[lead], z_best[lead] = log_f[i, 0], d2_f[i, 0], fine[i]
    lg = cache.log_alphas + ev
    e = np.exp(lg - lg.max())  # log-sum-exp (scipy's costs ~0.2 ms per call here)
    resp = e / e.sum()
    threshold = float(special.chdtri(u.size * n_human, novelty_p))  # chi2.isf, as a ufunc
    k = int(np.argmax(resp))
    phase_end = float(z_best[k])
    if not force and bool(np.all(maha > threshold)):
        return Decision("unknown", -1, resp, ev, maha, threshold, phase_end, int(u.size), cache.ids)
    cid = cache.ids[k]
    expert = experts[cid]
    z_out = np.linspace(0.0, 1.0, trajectory_samples)
    robot = prior = None
    if expert.n_dims > n_human:
        ip = InteractionProMP(expert, n_human)
        w_post = posterior_mean_woodbury(
            expert, n_human, cache.precisions[k], phase_end * u, y, noise_var
        )
        W = w_post.reshape(expert.n_dims, basis.n_basis)[n_human:]
        robot = basis(z_out) @ W.T
        prior = ip.robot_mean(z_out)
    return Decision(
        "skill",
        cid,
        resp,
        ev,
        maha,
        threshold,
        phase_end,
        int(u.size),
        cache.ids,
        z_out,
        robot,
        prior,
    )
