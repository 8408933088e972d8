"""Multivariate Gaussians kept as mean + lower Cholesky factor (shared by thesis ch. 2 and 3).

Notation: a Gaussian :math:`\\mathcal{N}(\\mu, \\Sigma)` over :math:`x \\in \\mathbb{R}^D` is
stored as ``mean`` (shape ``(D,)``) and ``chol`` :math:`L` (shape ``(D, D)``, lower
triangular, :math:`\\Sigma = L L^T`). Weight spaces of ProMPs are 24-80-dimensional, where a
raw density can be 1e105 or 1e-300: everything here works with log-densities and
triangular solves, never with determinants or explicit inverses.

- :meth:`Gaussian.logpdf` / :meth:`Gaussian.mahalanobis_sq` take one point ``(D,)`` or many
  ``(N, D)``.
- :meth:`Gaussian.from_samples` is the maximum-likelihood fit with an optional shrinkage
  towards the diagonal and a variance floor, so a single sample still gives a positive
  definite covariance.
- :func:`condition_linear` is the linear-Gaussian update of thesis eq. (2.14): prior
  :math:`w \\sim \\mathcal{N}(\\mu, \\Sigma)`, observation :math:`o = H w + \\epsilon`,
  :math:`\\epsilon \\sim \\mathcal{N}(0, \\Sigma_o)`. It returns the posterior and the log
  marginal likelihood :math:`\\log \\mathcal{N}(o \\mid H\\mu, H\\Sigma H^T + \\Sigma_o)`.
  (The thesis writes the observation matrix transposed, :math:`H_t = H^T`.)
- :func:`condition_on_dims` is plain Gaussian conditioning of a joint on some coordinates.
- :func:`kl_divergence` is the closed-form KL between two Gaussians.

Errors: :class:`NotPositiveDefiniteError` (a ``ValueError``) when a covariance cannot be
factorised even after the documented jitter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import linalg

from kobo.common.errors import KoboError

__all__ = [
    "Gaussian",
    "NotPositiveDefiniteError",
    "condition_linear",
    "condition_on_dims",
    "kl_divergence",
    "psd_floor",
    "robust_cholesky",
]

Array = npt.NDArray[np.float64]
_LOG_2PI = math.log(2.0 * math.pi)


class NotPositiveDefiniteError(KoboError, ValueError):
    """A covariance matrix is not (numerically) positive definite."""


def robust_cholesky(cov: npt.ArrayLike, max_jitter: float = 1e-6) -> Array:
    """Lower Cholesky factor of ``cov`` (shape ``(D, D)``), symmetrised first.

    When the plain factorisation fails, a jitter ``eps * I`` growing from ``1e-12`` times
    the mean diagonal up to ``max_jitter`` times it is added: rounding in rank updates can
    push a valid covariance a hair outside the cone, while a real defect is reported.
    """
    c = np.asarray(cov, dtype=np.float64)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise ValueError(f"covariance must be square, got shape {c.shape}")
    sym = 0.5 * (c + c.T)
    if not np.all(np.isfinite(sym)):
        raise NotPositiveDefiniteError("covariance has non-finite entries")
    scale = float(np.mean(np.abs(np.diag(sym))))
    if not scale > 0.0:
        raise NotPositiveDefiniteError(f"covariance of dimension {sym.shape[0]} is zero")
    jitter = 0.0
    while True:
        try:
            factor = np.asarray(np.linalg.cholesky(sym + jitter * np.eye(sym.shape[0])), np.float64)
            return factor
        except np.linalg.LinAlgError:
            jitter = 1e-12 * scale if jitter == 0.0 else jitter * 10.0
            if jitter > max_jitter * scale:
                raise NotPositiveDefiniteError(
                    f"covariance of dimension {sym.shape[0]} is not positive definite"
                ) from None


def psd_floor(cov: npt.ArrayLike, floor: float) -> Array:
    """``cov`` with every eigenvalue raised to at least ``floor`` (> 0); shape ``(D, D)``.

    Used after the recursive covariance updates of eq. (2.7)-(2.8), whose negative rank-one
    term can leave a direction with (slightly) negative variance.
    """
    if floor <= 0.0:
        raise ValueError("floor must be positive")
    c = np.asarray(cov, dtype=np.float64)
    sym = 0.5 * (c + c.T)
    values, vectors = np.linalg.eigh(sym)
    if values[0] >= floor:
        return sym
    clipped = np.maximum(values, floor)
    out: Array = (vectors * clipped) @ vectors.T
    return 0.5 * (out + out.T)


@dataclass(frozen=True, eq=False)
class Gaussian:
    """:math:`\\mathcal{N}(\\mu, L L^T)`; ``mean`` shape ``(D,)``, ``chol`` shape ``(D, D)``.

    Instances are immutable: the arrays are copied and made read-only on construction.
    """

    mean: Array
    chol: Array

    def __post_init__(self) -> None:
        mean = np.array(self.mean, dtype=np.float64)
        chol = np.array(self.chol, dtype=np.float64)
        if mean.ndim != 1 or chol.shape != (mean.size, mean.size):
            raise ValueError(f"mean {mean.shape} and chol {chol.shape} do not match")
        if not np.all(np.diag(chol) > 0.0):
            raise NotPositiveDefiniteError("Cholesky factor must have a positive diagonal")
        mean.setflags(write=False)
        chol.setflags(write=False)
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "chol", chol)

    # --- construction --------------------------------------------------------------------
    @classmethod
    def from_cov(cls, mean: npt.ArrayLike, cov: npt.ArrayLike) -> Gaussian:
        """From a mean ``(D,)`` and a covariance ``(D, D)``."""
        return cls(np.asarray(mean, dtype=np.float64), robust_cholesky(cov))

    @classmethod
    def from_samples(
        cls,
        samples: npt.ArrayLike,
        *,
        floor: float = 0.0,
        shrinkage: float = 0.0,
        weights: npt.ArrayLike | None = None,
    ) -> Gaussian:
        """Maximum-likelihood fit to ``samples`` (shape ``(N, D)``), optionally weighted.

        ``shrinkage`` in ``[0, 1]`` blends the sample covariance with its diagonal
        (``(1 - a) S + a diag(S)``); ``floor`` (variance) is added to the diagonal. With
        ``N = 1`` the sample covariance is zero, so ``floor > 0`` is then required.
        """
        x = np.asarray(samples, dtype=np.float64)
        if x.ndim != 2 or x.shape[0] == 0:
            raise ValueError(f"samples must have shape (N, D) with N >= 1, got {x.shape}")
        if not 0.0 <= shrinkage <= 1.0:
            raise ValueError("shrinkage must lie in [0, 1]")
        if weights is None:
            w = np.full(x.shape[0], 1.0 / x.shape[0])
        else:
            w = np.asarray(weights, dtype=np.float64)
            if w.shape != (x.shape[0],) or np.any(w < 0.0) or w.sum() <= 0.0:
                raise ValueError("weights must be (N,) non-negative with a positive sum")
            w = w / w.sum()
        mean = w @ x
        centred = x - mean
        cov = (centred * w[:, None]).T @ centred
        if shrinkage > 0.0:
            cov = (1.0 - shrinkage) * cov + shrinkage * np.diag(np.diag(cov))
        cov = cov + floor * np.eye(x.shape[1])
        return cls(mean, robust_cholesky(cov))

    # --- properties ----------------------------------------------------------------------
    @property
    def dim(self) -> int:
        return int(self.mean.size)

    @property
    def cov(self) -> Array:
        """:math:`\\Sigma = L L^T`, shape ``(D, D)`` (a new array)."""
        out: Array = self.chol @ self.chol.T
        return out

    @property
    def log_det_cov(self) -> float:
        """:math:`\\log |\\Sigma| = 2 \\sum_i \\log L_{ii}` (never the determinant itself)."""
        return float(2.0 * np.sum(np.log(np.diag(self.chol))))

    def variance(self) -> Array:
        """Marginal variances ``diag(Sigma)``, shape ``(D,)``."""
        out: Array = np.einsum("ij,ij->i", self.chol, self.chol)
        return out

    # --- densities -----------------------------------------------------------------------
    def whiten(self, x: npt.ArrayLike) -> Array:
        """:math:`L^{-1}(x - \\mu)`; ``x`` shape ``(D,)`` or ``(N, D)``, same shape out."""
        a = np.asarray(x, dtype=np.float64)
        if a.shape[-1] != self.dim or a.ndim not in (1, 2):
            raise ValueError(f"points must have shape (D,) or (N, D) with D={self.dim}")
        diff = np.ascontiguousarray((a - self.mean).T)
        # LAPACK trtrs directly: scipy's solve_triangular wrapper costs ~40 us per call,
        # more than the solve itself at these sizes.
        z, info = linalg.lapack.dtrtrs(self.chol, diff, lower=1)
        if info != 0:
            raise NotPositiveDefiniteError("singular Cholesky factor")
        out: Array = z.T
        return out

    def mahalanobis_sq(self, x: npt.ArrayLike) -> Array | float:
        """Squared Mahalanobis distance; a float for ``(D,)``, shape ``(N,)`` for ``(N, D)``."""
        z = self.whiten(x)
        if z.ndim == 1:
            return float(z @ z)
        out: Array = np.einsum("ij,ij->i", z, z)
        return out

    def logpdf(self, x: npt.ArrayLike) -> Array | float:
        """Log-density; a float for one point ``(D,)``, shape ``(N,)`` for ``(N, D)``."""
        d2 = self.mahalanobis_sq(x)
        const = -0.5 * (self.dim * _LOG_2PI + self.log_det_cov)
        if isinstance(d2, float):
            return const - 0.5 * d2
        out: Array = const - 0.5 * d2
        return out

    # --- sampling and marginals ----------------------------------------------------------
    def sample(self, rng: np.random.Generator, n: int) -> Array:
        """``n`` samples, shape ``(n, D)``."""
        eps = rng.standard_normal((n, self.dim))
        out: Array = self.mean + eps @ self.chol.T
        return out

    def marginal(self, dims: npt.ArrayLike) -> Gaussian:
        """Marginal over the coordinates ``dims`` (index array, shape ``(d,)``)."""
        idx = np.asarray(dims, dtype=np.intp)
        cov = self.cov[np.ix_(idx, idx)]
        return Gaussian(self.mean[idx], robust_cholesky(cov))

    def affine(self, A: npt.ArrayLike, b: npt.ArrayLike | None = None) -> tuple[Array, Array]:
        """Mean ``(M,)`` and covariance ``(M, M)`` of ``A x + b`` for ``A`` of shape ``(M, D)``."""
        a = np.asarray(A, dtype=np.float64)
        mean = a @ self.mean
        if b is not None:
            mean = mean + np.asarray(b, dtype=np.float64)
        la = a @ self.chol
        cov: Array = la @ la.T
        return mean, cov


def _noise_matrix(noise: float | npt.ArrayLike, m: int) -> Array:
    n = np.asarray(noise, dtype=np.float64)
    if n.ndim == 0:
        if float(n) <= 0.0:
            raise ValueError("observation noise variance must be positive")
        return float(n) * np.eye(m)
    if n.ndim == 1:
        if n.shape != (m,) or np.any(n <= 0.0):
            raise ValueError(f"noise variances must be (M,)=({m},) and positive")
        return np.diag(n)
    if n.shape != (m, m):
        raise ValueError(f"noise covariance must be ({m}, {m}), got {n.shape}")
    return n


def condition_linear(
    prior: Gaussian, H: npt.ArrayLike, o: npt.ArrayLike, noise: float | npt.ArrayLike
) -> tuple[Gaussian, float]:
    """Posterior of :math:`w` given :math:`o = H w + \\epsilon` (eq. 2.14) and the log evidence.

    Args:
        prior: :math:`\\mathcal{N}(\\mu, \\Sigma)` over ``w``, dimension ``D``.
        H: observation matrix, shape ``(M, D)`` (the thesis' :math:`H_t^T`).
        o: observation, shape ``(M,)``.
        noise: :math:`\\Sigma_o` as a variance (``I sigma_o``), per-row variances ``(M,)`` or
            a full ``(M, M)`` covariance.

    Returns:
        ``(posterior, log_marginal)``: :math:`\\Lambda = \\Sigma H^T S^{-1}`,
        :math:`S = \\Sigma_o + H \\Sigma H^T`, :math:`\\mu' = \\mu + \\Lambda (o - H\\mu)`,
        :math:`\\Sigma' = \\Sigma - \\Lambda H \\Sigma`; and
        :math:`\\log \\mathcal{N}(o \\mid H\\mu, S)`.
    """
    h = np.asarray(H, dtype=np.float64)
    obs = np.asarray(o, dtype=np.float64)
    if h.ndim != 2 or h.shape[1] != prior.dim or obs.shape != (h.shape[0],):
        raise ValueError(f"H must be (M, {prior.dim}) and o (M,), got {h.shape} and {obs.shape}")
    m = h.shape[0]
    r_noise = _noise_matrix(noise, m)
    hl = h @ prior.chol  # (M, D): H L
    S = r_noise + hl @ hl.T
    ls = robust_cholesky(S)
    resid = obs - h @ prior.mean
    z = linalg.solve_triangular(ls, resid, lower=True, check_finite=False)
    log_marginal = -0.5 * (m * _LOG_2PI + 2.0 * float(np.sum(np.log(np.diag(ls)))) + z @ z)
    # Lambda^T = S^{-1} H Sigma; via two triangular solves with L_S.
    sigma_ht = prior.chol @ hl.T  # (D, M) = Sigma H^T
    a = linalg.solve_triangular(ls, sigma_ht.T, lower=True, check_finite=False)  # (M, D)
    mean = prior.mean + a.T @ z
    cov = prior.cov - a.T @ a
    return Gaussian(mean, robust_cholesky(cov)), float(log_marginal)


def condition_on_dims(joint: Gaussian, dims: npt.ArrayLike, values: npt.ArrayLike) -> Gaussian:
    """Conditional of the remaining coordinates given ``x[dims] = values`` (noise-free).

    ``dims`` shape ``(d,)``, ``values`` shape ``(d,)``; the result is over the coordinates
    not in ``dims``, in increasing index order.
    """
    idx = np.asarray(dims, dtype=np.intp)
    rest = np.setdiff1d(np.arange(joint.dim), idx)
    cov = joint.cov
    s_oo = cov[np.ix_(idx, idx)]
    s_ro = cov[np.ix_(rest, idx)]
    lo = robust_cholesky(s_oo)
    gain = linalg.cho_solve((lo, True), s_ro.T).T  # (r, d)
    mean = joint.mean[rest] + gain @ (np.asarray(values, dtype=np.float64) - joint.mean[idx])
    cond = cov[np.ix_(rest, rest)] - gain @ s_ro.T
    return Gaussian(mean, robust_cholesky(cond))


def kl_divergence(p: Gaussian, q: Gaussian) -> float:
    """:math:`KL(p \\| q)` in nats, closed form, via Cholesky factors."""
    if p.dim != q.dim:
        raise ValueError("KL needs Gaussians of equal dimension")
    a = linalg.solve_triangular(q.chol, p.chol, lower=True, check_finite=False)
    trace = float(np.sum(a * a))
    d2 = q.mahalanobis_sq(p.mean)
    assert isinstance(d2, float)
    return 0.5 * (trace + d2 - p.dim + q.log_det_cov - p.log_det_cov)
