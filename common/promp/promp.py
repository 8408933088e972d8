"""ProMPs and Interaction ProMPs over stacked weights (thesis eq. 1.1-1.4, 2.1, 2.14).

Notation: ``N`` basis functions, ``D`` dimensions, stacked weights :math:`w` of shape
``(D N,)`` (eq. 2.4 layout, see :mod:`kobo.common.promp.regression`), weight distribution
:math:`p(w) = \\mathcal{N}(\\mu_w, \\Sigma_w)` (eq. 1.4) kept as mean + Cholesky factor.
Trajectory distribution at phase :math:`z_t`: mean :math:`\\Phi_t \\mu_w`, covariance
:math:`\\Phi_t \\Sigma_w \\Phi_t^T` (+ :math:`\\Sigma_o` when noise is asked for).

An Interaction ProMP stacks an observed agent (human, ``Dh`` dims) and a controlled agent
(robot, ``Dr`` dims): :math:`\\bar w = [w_h; w_r]` of shape ``((Dh + Dr) N,)`` (eq. 2.1).
Conditioning on a (partial, possibly sparse) human observation uses eq. (2.14) through
:func:`kobo.common.gaussian.condition_linear` and returns the log marginal likelihood too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.common.gaussian import Gaussian, condition_linear
from kobo.common.promp.basis import RBFBasis
from kobo.common.promp.regression import observation_matrix, stack_observation

__all__ = ["InteractionProMP", "PhaseEstimate", "ProMP", "estimate_phase_end"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class ProMP:
    """A weight distribution over ``n_dims`` dimensions on ``basis``."""

    basis: RBFBasis
    n_dims: int
    weights: Gaussian  # over (n_dims * N,)

    def __post_init__(self) -> None:
        if self.weights.dim != self.n_dims * self.basis.n_basis:
            raise ValueError(
                f"weights of dimension {self.weights.dim} != n_dims*N = "
                f"{self.n_dims}*{self.basis.n_basis}"
            )

    @classmethod
    def from_weight_samples(
        cls,
        basis: RBFBasis,
        n_dims: int,
        samples: npt.ArrayLike,
        *,
        floor: float = 1e-6,
        shrinkage: float = 0.0,
    ) -> ProMP:
        """Maximum-likelihood ProMP from stacked weight samples ``(M, n_dims N)``."""
        return cls(basis, n_dims, Gaussian.from_samples(samples, floor=floor, shrinkage=shrinkage))

    def mean_trajectory(self, phase: npt.ArrayLike) -> Array:
        """Mean trajectory, shape ``(T, n_dims)`` at phase ``(T,)``."""
        phi = self.basis(phase)
        W = self.weights.mean.reshape(self.n_dims, self.basis.n_basis)
        out: Array = phi @ W.T
        return out

    def variance_trajectory(self, phase: npt.ArrayLike, noise_var: float = 0.0) -> Array:
        """Marginal variance per sample and dimension, shape ``(T, n_dims)``."""
        phi = self.basis(phase)
        n = self.basis.n_basis
        L = self.weights.chol
        out = np.empty((phi.shape[0], self.n_dims))
        for d in range(self.n_dims):
            pl = phi @ L[d * n : (d + 1) * n, :]  # (T, D N)
            out[:, d] = np.einsum("ij,ij->i", pl, pl) + noise_var
        return out

    def sample_trajectories(self, rng: np.random.Generator, phase: npt.ArrayLike, n: int) -> Array:
        """``n`` trajectories drawn from the weight distribution, shape ``(n, T, n_dims)``."""
        phi = self.basis(phase)
        w = self.weights.sample(rng, n).reshape(n, self.n_dims, self.basis.n_basis)
        out: Array = np.einsum("tn,kdn->ktd", phi, w)
        return out

    def observation_matrix(self, phase: npt.ArrayLike, dims: npt.ArrayLike) -> Array:
        """:math:`H`, shape ``(T len(dims), n_dims N)``, for observed ``dims`` at ``phase``."""
        return observation_matrix(self.basis(phase), self.n_dims, dims)

    def condition(
        self,
        phase: npt.ArrayLike,
        values: npt.ArrayLike,
        dims: npt.ArrayLike,
        noise_var: float,
    ) -> tuple[ProMP, float]:
        """Condition on ``values`` ``(T, len(dims))`` of ``dims`` seen at ``phase`` ``(T,)``.

        Returns the posterior ProMP and :math:`\\log p(o)` (eq. 2.14).
        """
        v = np.asarray(values, dtype=np.float64)
        H = self.observation_matrix(phase, dims)
        post, log_ml = condition_linear(self.weights, H, stack_observation(v), noise_var)
        return ProMP(self.basis, self.n_dims, post), log_ml

    def marginal(self, dims: npt.ArrayLike) -> ProMP:
        """The ProMP of a subset of dimensions."""
        idx = np.asarray(dims, dtype=np.intp).reshape(-1)
        n = self.basis.n_basis
        w_idx = np.concatenate([np.arange(d * n, (d + 1) * n) for d in idx])
        return ProMP(self.basis, int(idx.size), self.weights.marginal(w_idx))


@dataclass(frozen=True, eq=False)
class InteractionProMP:
    """Interaction ProMP on :math:`\\bar w = [w_h; w_r]` (eq. 2.1).

    The first ``n_human`` of ``promp.n_dims`` dimensions are the observed agent's.
    """

    promp: ProMP
    n_human: int

    def __post_init__(self) -> None:
        if not 0 < self.n_human <= self.promp.n_dims:
            raise ValueError("n_human must be in 1..n_dims")

    @property
    def n_robot(self) -> int:
        return self.promp.n_dims - self.n_human

    @property
    def human_dims(self) -> npt.NDArray[np.intp]:
        return np.arange(self.n_human)

    @property
    def robot_dims(self) -> npt.NDArray[np.intp]:
        return np.arange(self.n_human, self.promp.n_dims)

    def human(self) -> ProMP:
        """The observed agent's marginal ProMP (the gating component's distribution)."""
        return self.promp.marginal(self.human_dims)

    def robot(self) -> ProMP:
        """The controlled agent's marginal ProMP."""
        if self.n_robot == 0:
            raise ValueError("this Interaction ProMP has no robot dimensions")
        return self.promp.marginal(self.robot_dims)

    def condition_on_human(
        self, phase: npt.ArrayLike, human: npt.ArrayLike, noise_var: float
    ) -> tuple[InteractionProMP, float]:
        """Posterior given the human positions ``(T, n_human)`` at ``phase`` ``(T,)`` (eq. 2.14)."""
        post, log_ml = self.promp.condition(phase, human, self.human_dims, noise_var)
        return InteractionProMP(post, self.n_human), log_ml

    def robot_mean(self, phase: npt.ArrayLike) -> Array:
        """Mean robot trajectory, shape ``(T, n_robot)``."""
        return self.promp.mean_trajectory(phase)[:, self.n_human :]


@dataclass(frozen=True)
class PhaseEstimate:
    """Result of :func:`estimate_phase_end`."""

    phase_end: float  # estimated phase of the last observed sample
    log_marginal: float  # log p(o | phase_end)
    grid: tuple[float, ...]  # candidate phase ends
    scores: tuple[float, ...]  # log p(o | z) per candidate


def estimate_phase_end(
    promp: ProMP,
    progress: npt.ArrayLike,
    values: npt.ArrayLike,
    noise_var: float,
    grid: npt.ArrayLike,
    dims: npt.ArrayLike | None = None,
) -> PhaseEstimate:
    """Phase-speed estimation of a partial observation by marginal likelihood.

    The observed samples have a within-observation progress :math:`u_t \\in [0, 1]` (time
    fraction :math:`(t - t_0)/(t_T - t_0)`, or arc-length fraction), and a constant phase
    speed puts them at phase :math:`z_t = z_{end} u_t`. Every candidate :math:`z_{end}` in
    ``grid`` is scored by :math:`\\log \\mathcal{N}(o \\mid H(z)\\mu, H(z)\\Sigma H(z)^T +
    \\sigma_o I)` and the best one is returned (ties: the first in grid order).

    Args:
        promp: ProMP whose ``dims`` (default: all) are observed.
        progress: ``(T,)`` in ``[0, 1]``, increasing.
        values: observed values ``(T, len(dims))``.
        noise_var: :math:`\\sigma_o` (variance).
        grid: candidate phase ends ``(G,)`` in ``(0, 1]``.
    """
    u = np.asarray(progress, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    if g.ndim != 1 or g.size == 0 or np.any(g <= 0.0):
        raise ValueError("grid must be a non-empty (G,) array of positive phase ends")
    d = np.arange(promp.n_dims) if dims is None else np.asarray(dims, dtype=np.intp)
    o = stack_observation(values)
    scores = []
    for z_end in g:
        H = promp.observation_matrix(z_end * u, d)
        _, log_ml = condition_linear(promp.weights, H, o, noise_var)
        scores.append(log_ml)
    best = int(np.argmax(scores))
    return PhaseEstimate(
        phase_end=float(g[best]),
        log_marginal=float(scores[best]),
        grid=tuple(float(x) for x in g),
        scores=tuple(float(s) for s in scores),
    )
