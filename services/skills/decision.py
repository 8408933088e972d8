"""Run-time decision (thesis eq. 2.13) and robot response (eq. 2.14) for a partial observation.

Notation: ``K`` components, human weights of dimension ``P = Dh N``, an observation of
``T`` samples ``o`` (stacked, ``M = T Dh``) with within-observation progress ``u`` ``(T,)``
and ``G`` candidate phase ends :math:`z_{end}` (phase of sample ``t``: :math:`z_{end} u_t`).

For every component and candidate the evidence
:math:`\\log\\mathcal{N}(o \\mid H\\mu^g_k, S)`, :math:`S = \\sigma_o I + H\\Sigma^g_k H^T`, and the
squared Mahalanobis distance :math:`r^T S^{-1} r` (``r = o - H mu``) are computed in weight
space with the Woodbury identity, :math:`A = \\Sigma^{-1} + \\sigma_o^{-1} H^T H` (``P x P``
instead of ``M x M``), batched over all ``G K`` pairs in one factorisation. The phase end of
each component is the best candidate (profile likelihood); the leading component's is
refined to the vertex of the parabola through its best candidates. With degrees of
freedom in the cache (``GateCache.dofs``, the library's ``gate_predictive``) the evidence is
the Student-t posterior predictive with the same location and scale,
:math:`\\log t_{\\nu_k}(o \\mid H\\mu^g_k, S)` (see :mod:`kobo.services.skills.mixture`). When
the motion is known to be complete the only candidate is 1. The gate may use an
observation noise of its own (``gate_noise_var``, the library's
``gate_observation_noise_var_nu2``, opt-in) in place of :math:`\\sigma_o` in ``S`` (so
in the phase end too) and in the novelty test, while eq. (2.14) always conditions with
:math:`\\sigma_o`. A departure: the thesis has one :math:`\\Sigma_o`, and scores the
weights of the observation, not the
observation itself (see :mod:`kobo.services.skills.config` for the figures). The
responsibilities are eq. (2.5) on these evidences, ``k* = argmax`` (eq. 2.13); with the
library's ``gate_start_term`` they also weigh where the motion began. The gate's evidence
is start-relative (eq. 2.15), so the same reach from two places scores alike; each
component's log posterior gets :math:`-\\frac12 (y^e_0 - s_k)^T \\Lambda (y^e_0 - s_k)`,
the first sample in the experts' coordinates against the component's start :math:`s_k`
(its expert's mean human path at phase 0) under the pooled within-skill precision there
(a departure: the thesis' gate sees only the start-relative motion). The answer is
"unknown" when
the observation is novel for every component: :math:`r^T S^{-1} r` above the chi-square
quantile ``chi2.isf(runtime_novelty_p, M)``. The chosen expert is then conditioned on the
observation (eq. 2.14), in the expert's coordinates (see
:mod:`kobo.services.skills.mixture`), and its posterior robot mean is the response. Every
per-component quantity that does not depend on the observation (precisions, log
determinants, the response's prior and gain, :class:`GateCache`, :class:`ExpertCache`) is
computed once per library change, never per decision.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import linalg, special

from kobo.common.promp import ProMP, RBFBasis

__all__ = [
    "Decision",
    "ExpertCache",
    "GateCache",
    "condition_response",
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
    # Student-t degrees of freedom ``(K,)`` of the posterior predictive (mixture.py); empty:
    # the Gaussian evidence.
    dofs: Array = field(default_factory=lambda: np.zeros(0))
    # student_terms per observation dimension M (the same few recur as a motion grows).
    _student: dict[int, tuple[Array, Array]] = field(default_factory=dict, repr=False)

    @classmethod
    def build(
        cls,
        means: Array,
        chols: Array,
        log_alphas: Array,
        ids: tuple[int, ...],
        dofs: Array | None = None,
    ) -> GateCache:
        precisions, log_dets = _precisions(chols)
        d = np.zeros(0) if dofs is None else np.asarray(dofs, dtype=np.float64).copy()
        return cls(means.copy(), precisions, log_dets, log_alphas.copy(), ids, d)

    def student_terms(self, m: int) -> tuple[Array, Array]:
        """The terms of the Student-t evidence of an ``M``-dimensional observation that do
        not depend on it, ``(K,)`` each (cached): the normalising constant
        :math:`\\log\\Gamma((\\nu + M)/2) - \\log\\Gamma(\\nu/2) - (M/2)\\log(\\nu\\pi)` and
        the exponent :math:`(\\nu + M)/2`."""
        out = self._student.get(m)
        if out is None:
            nu = self.dofs
            out = (
                special.gammaln(0.5 * (nu + m))
                - special.gammaln(0.5 * nu)
                - 0.5 * m * np.log(nu * math.pi),
                0.5 * (nu + m),
            )
            if len(self._student) < 1024:
                self._student[m] = out
        return out

    def select(self, k: int, log_alpha: float | None = None) -> GateCache:
        """The one-component cache of component index ``k``."""
        la = self.log_alphas[k : k + 1] if log_alpha is None else np.full(1, log_alpha)
        return GateCache(
            self.means[k : k + 1],
            self.precisions[k : k + 1],
            self.log_dets[k : k + 1],
            la,
            (self.ids[k],),
            self.dofs[k : k + 1],
        )


def _precisions(chols: Array) -> tuple[Array, Array]:
    """:math:`(L L^T)^{-1}` ``(K, D, D)`` and :math:`\\log|L L^T|` ``(K,)`` of the factors
    ``(K, D, D)``."""
    eye = np.eye(chols.shape[-1])
    inv_l = np.linalg.solve(chols, np.broadcast_to(eye, chols.shape))
    precisions = np.einsum("kji,kjl->kil", inv_l, inv_l)
    log_dets = 2.0 * np.sum(np.log(np.diagonal(chols, axis1=1, axis2=2)), axis=1)
    return precisions, log_dets


@dataclass(frozen=True, eq=False)
class ExpertCache:
    """Per-component quantities of eq. (2.14) precomputed once per library change.

    Over the expert weights :math:`\\bar w = [w_h; w_r]` (``P`` human, ``R = Dr N`` robot):
    ``means_h`` :math:`\\mu_h` ``(K, P)``, ``precisions_h`` :math:`\\Sigma_{hh}^{-1}`
    ``(K, P, P)``; the response on ``phase`` ``(S,)`` (phase 0..1 of the whole motion):
    ``prior`` :math:`\\Phi_{out} \\mu_r` ``(K, S, Dr)`` and ``gain`` ``(K, Dr S, P)``,
    :math:`(I_{Dr} \\otimes \\Phi_{out}) \\Sigma_{rh}`, so that the posterior mean response
    is ``prior + (gain @ v)`` with :math:`v = H^T S^{-1}(o - H\\mu_h)` (eq. 2.14). Without
    robot dimensions ``Dr = 0`` and only the human parts are kept.
    """

    means_h: Array
    precisions_h: Array
    phase: Array
    prior: Array
    gain: Array
    ids: tuple[int, ...]

    @property
    def n_robot(self) -> int:
        return int(self.prior.shape[2])

    @classmethod
    def build(
        cls,
        means: Array,
        chols: Array,
        n_human: int,
        basis: RBFBasis,
        samples: int,
        ids: tuple[int, ...],
    ) -> ExpertCache:
        """From the experts' means ``(K, Q)`` and Cholesky factors ``(K, Q, Q)``."""
        n = basis.n_basis
        K, Q = means.shape
        p = n_human * n
        n_robot = (Q - p) // n
        # The leading block of a Cholesky factor is the factor of the leading block.
        precisions_h, _ = _precisions(np.ascontiguousarray(chols[:, :p, :p]))
        phase = np.linspace(0.0, 1.0, samples)
        phi = basis(phase)  # (S, N)
        cross = chols[:, p:, :] @ chols[:, :p, :].transpose(0, 2, 1)  # Sigma_rh, (K, R, P)
        gain = np.einsum("sn,kjnp->kjsp", phi, cross.reshape(K, n_robot, n, p))
        prior = np.einsum("sn,kjn->ksj", phi, means[:, p:].reshape(K, n_robot, n))
        return cls(
            means[:, :p].copy(),
            precisions_h,
            phase,
            prior,
            gain.reshape(K, n_robot * samples, p),
            ids,
        )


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

    One batched Cholesky factorisation per call: of the bordered matrix
    :math:`\\begin{pmatrix} A & b/\\sigma \\\\ b^T/\\sigma & r^Tr/\\sigma \\end{pmatrix}`
    (``b = H^T r``), whose leading block factor gives :math:`\\log|A|` and whose last pivot
    squared is the Schur complement :math:`r^Tr/\\sigma - b^TA^{-1}b/\\sigma^2 = r^TS^{-1}r`
    (Woodbury), so no triangular solve is needed.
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
    gram *= 1.0 / noise_var
    mu_t = cache.means.reshape(K, n_human, n).transpose(0, 2, 1)  # (K, N, Dh)
    r = y - phi @ mu_t  # (G, K, T, Dh)
    # The bordered matrix, filled in place: A = Sigma^-1 + I_Dh (x) gram, the block-diagonal
    # term added to the precisions block by block (no (G, K, P, P) temporary; over the batch
    # three strided adds cost less than one indexed add, 35 against 48 us, where for one
    # matrix in condition_response the indexed add is cheaper).
    B = np.empty((G, K, P + 1, P + 1))
    A = B[:, :, :P, :P]
    A[...] = cache.precisions
    for d in range(n_human):
        A[:, :, d * n : (d + 1) * n, d * n : (d + 1) * n] += gram
    b = (phi_t @ r).transpose(0, 1, 3, 2).reshape(G, K, P)  # H^T r
    b *= 1.0 / noise_var
    B[:, :, :P, P] = b
    B[:, :, P, :P] = b
    rr = np.einsum("gktd,gktd->gk", r, r)
    B[:, :, P, P] = rr * (1.0 / noise_var)
    try:
        L = np.linalg.cholesky(B)
    except np.linalg.LinAlgError:
        # The Schur complement is r^T S^{-1} r > 0 in exact arithmetic; an observation on
        # a component's mean can round it to zero. A relative nudge keeps it definite.
        B[:, :, P, P] *= 1.0 + 1e-9
        B[:, :, P, P] += 1e-12
        L = np.linalg.cholesky(B)
    diag = np.asarray(L, dtype=np.float64).reshape(G, K, -1)[..., :: P + 2]  # (G, K, P + 1), a view
    # log|A| from the product of the pivots: one log per pair instead of P (the pivots of
    # these P x P factors stay far inside the float range; the sum of logs otherwise).
    pivots = diag[..., :P].prod(axis=2)
    if pivots.min() > 1e-280 and pivots.max() < 1e280:
        log_det_a = 2.0 * np.log(pivots)
    else:
        log_det_a = 2.0 * np.log(diag[..., :P]).sum(axis=2)
    d2: Array = diag[..., P] ** 2
    m = T * n_human
    log_det_s = m * math.log(noise_var) + cache.log_dets + log_det_a
    if cache.dofs.size:
        # Student-t marginal of the observation (same location and scale as the Gaussian);
        # its normalising constant and exponent depend on M only (cached per M).
        constant, exponent = cache.student_terms(m)
        log_ml = constant - 0.5 * log_det_s
        log_ml -= exponent * np.log1p(d2 / cache.dofs)
        return log_ml, d2
    log_ml = -0.5 * (m * _LOG_2PI + log_det_s + d2)
    return log_ml, d2


def condition_response(
    experts: ExpertCache,
    k: int,
    basis: RBFBasis,
    n_human: int,
    phase: Array,
    values: Array,
    noise_var: float,
) -> Array:
    """Posterior mean robot response ``(S, Dr)`` of component index ``k`` (eq. 2.14).

    ``phase`` ``(T,)`` of the observed samples ``values`` ``(T, Dh)`` (in the expert's
    coordinates). Woodbury in the ``P``-dimensional human-weight space, as
    :func:`posterior_mean_woodbury`, with the robot part precomputed (:class:`ExpertCache`).
    """
    n = basis.n_basis
    p = n_human * n
    phi = basis(phase)  # (T, N)
    r = values - phi @ experts.means_h[k].reshape(n_human, n).T  # (T, Dh)
    b = (phi.T @ r).T.reshape(p)  # H^T r
    gram = phi.T @ phi
    A = experts.precisions_h[k].copy()
    A.reshape(-1)[_diagonal_blocks(n_human, n, p)] += gram.reshape(n * n) * (1.0 / noise_var)
    # LAPACK posv directly: scipy's cho_factor + cho_solve wrappers cost 3x the solve here.
    _, a, info = linalg.lapack.dposv(A, b, lower=1)
    if info != 0:
        raise np.linalg.LinAlgError("posterior precision not positive definite")
    hth_a = (gram @ a.reshape(n_human, n).T).T.reshape(p)
    v = b / noise_var - hth_a / noise_var**2
    S = experts.phase.size
    out: Array = experts.prior[k] + (experts.gain[k] @ v).reshape(-1, S).T
    return out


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
    onset_s: float = 0.0  # its estimated start, seconds after the observation's first sample


def decide(
    cache: GateCache,
    experts: ExpertCache,
    basis: RBFBasis,
    n_human: int,
    progress: npt.ArrayLike,
    values: npt.ArrayLike,
    noise_var: float,
    grid: npt.ArrayLike,
    novelty_p: float,
    *,
    expert_values: npt.ArrayLike | None = None,
    force: bool = False,
    ambiguity_log_odds: float = 0.0,
    gate_noise_var: float | None = None,
    start_term: tuple[Array, Array] | None = None,
) -> Decision:
    """Eq. (2.13) with "unknown", then eq. (2.14) on the chosen expert (see module doc).

    ``values`` ``(T, Dh)`` are the observation in the gate's coordinates, ``expert_values``
    in the experts' (default: the same). ``force``: never "unknown" (condition the best
    component whatever its novelty). ``gate_noise_var``: the observation noise of the
    gate's evidence and novelty test (default: ``noise_var``, which eq. 2.14 always uses).
    ``start_term``: each component's start point ``(K, Dh)`` and a precision ``(Dh, Dh)``
    in the experts' coordinates; the responsibilities then also weigh where the motion
    began, :math:`-\\frac12 (y^e_0 - s_k)^T \\Lambda (y^e_0 - s_k)` added to each
    component's log posterior (the gate's start-relative evidence, eq. 2.15, does not see
    it; the evidence, novelty and phase ends stay the trajectory's).
    """
    u = np.asarray(progress, dtype=np.float64)
    y = np.asarray(values, dtype=np.float64)
    y_e = y if expert_values is None else np.asarray(expert_values, dtype=np.float64)
    gr = np.asarray(grid, dtype=np.float64)
    K = len(cache.ids)
    if K == 0:
        return Decision(
            "unknown", -1, np.zeros(0), np.zeros(0), np.zeros(0), math.inf, 0.0, int(u.size), ()
        )
    gate_var = noise_var if gate_noise_var is None else gate_noise_var
    log_ml, d2 = score_observation(cache, basis, n_human, u, y, gate_var, gr)
    cols = np.arange(K)
    best_g = np.argmax(log_ml, axis=0)  # (K,)
    z_best = gr[best_g] if gr.ndim == 1 else gr[best_g, cols]
    ev, maha = log_ml[best_g, cols], d2[best_g, cols]
    lg = cache.log_alphas + ev
    if start_term is not None:
        starts, precision = start_term
        off = y_e[0] - starts  # (K, Dh)
        lg = lg - 0.5 * np.einsum("kd,de,ke->k", off, precision, off)
    if gr.shape[0] > 2:
        # Refine the leading component's phase end (it decides k* and the response) to
        # the vertex of the parabola through its best candidate and the neighbours; the
        # evidences stay those of the grid (a second scoring pass would double the cost).
        lead = int(np.argmax(lg))
        column = gr if gr.ndim == 1 else gr[:, lead]
        z_fine = _parabola_vertex(column, log_ml[:, lead], int(best_g[lead]))
        if z_fine is not None:
            z_best = z_best.copy()
            z_best[lead] = z_fine
    e = np.exp(lg - lg.max())  # log-sum-exp (scipy's costs ~0.2 ms per call here)
    resp = e / e.sum()
    threshold = _chi2_isf(u.size * n_human, novelty_p)
    k = int(np.argmax(resp))
    phase_end = float(z_best[k])
    if not force and float(maha.min()) > threshold:
        return Decision("unknown", -1, resp, ev, maha, threshold, phase_end, int(u.size), cache.ids)
    if not force and ambiguity_log_odds > 0.0 and K > 1:
        # Reject option: two skills explain the observation about equally well (posterior
        # odds of the best against the runner-up below the bound): "unknown", not a guess.
        second = sorted(lg.tolist())[-2]  # a few components: cheaper than np.partition
        if float(lg[k]) - second < ambiguity_log_odds:
            return Decision(
                "unknown", -1, resp, ev, maha, threshold, phase_end, int(u.size), cache.ids
            )
    cid = cache.ids[k]
    robot = prior = None
    ke = experts.ids.index(cid)
    if experts.n_robot > 0:
        robot = condition_response(experts, ke, basis, n_human, phase_end * u, y_e, noise_var)
        prior = experts.prior[ke]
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
        experts.phase,
        robot,
        prior,
    )


@functools.lru_cache(maxsize=64)
def _diagonal_blocks(n_human: int, n: int, stride: int) -> npt.NDArray[np.intp]:
    """Flat indices ``(Dh, N N)`` of the ``Dh`` diagonal ``N x N`` blocks of a square
    matrix with ``stride`` columns (read-only): where :math:`I_{Dh} \\otimes G` adds."""
    i = np.arange(n)
    block = (i[:, None] * stride + i[None, :]).reshape(-1)
    out = np.arange(n_human)[:, None] * (n * stride + n) + block
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=1024)
def _chi2_isf(dof: int, p: float) -> float:
    """``chi2.isf(p, dof)``; the same few observation sizes recur as a motion grows."""
    return float(special.chdtri(dof, p))


def _parabola_vertex(grid: Array, values: Array, i: int) -> float | None:
    """Phase of the vertex of the parabola through the best candidate ``grid[i]`` and its
    neighbours (the two inner ones at an end of the grid), kept within one grid step of
    ``grid[i]`` and inside the grid; None when it is not a maximum or is ``grid[i]``."""
    # A handful of candidates: plain floats (numpy's per-call overhead dominates here).
    zs, fs = grid.tolist(), values.tolist()
    order = sorted(range(len(zs)), key=zs.__getitem__)
    z = [zs[o] for o in order]
    f = [fs[o] for o in order]
    j = order.index(i)
    c = min(max(j, 1), len(z) - 2)
    z0, z1, z2 = z[c - 1 : c + 2]
    f0, f1, f2 = f[c - 1 : c + 2]
    denom = (z0 - z1) * (z0 - z2) * (z1 - z2)
    if denom == 0.0:  # coinciding candidates (clipped at an end of the phase range)
        return None
    a = (z2 * (f1 - f0) + z1 * (f0 - f2) + z0 * (f2 - f1)) / denom
    if not a < 0.0:
        return None
    bq = (z2 * z2 * (f0 - f1) + z1 * z1 * (f2 - f0) + z0 * z0 * (f1 - f2)) / denom
    lo, hi = z[max(j - 1, 0)], z[min(j + 1, len(z) - 1)]
    vertex = min(max(-bq / (2.0 * a), lo), hi)
    return None if vertex == z[j] else vertex
