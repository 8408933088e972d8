"""Batch baselines and the divergence between mixtures (thesis 2.3.1, fig. 2.4).

- :func:`labeled_ml`: the maximum-likelihood Gaussian per label with ``alpha`` = label share
  (the "ground truth" of fig. 2.4, which sees the labels).
- :func:`batch_em`: EM on all weights with the true number of components
  (scikit-learn's ``GaussianMixture``, full covariances, ``reg_covar`` as the floor).
- :func:`kl_mixtures`: Monte-Carlo estimate of :math:`KL(p \\| q) = E_p[\\log p(x) - \\log q(x)]`
  with ``n`` samples from ``p`` and a fixed seed; mixture log-densities by log-sum-exp.

A mixture is a list of ``(alpha, Gaussian)`` pairs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import special

from kobo.common.gaussian import Gaussian

__all__ = ["Mixture", "batch_em", "kl_mixtures", "labeled_ml", "mixture_logpdf"]

Array = npt.NDArray[np.float64]
Mixture = list[tuple[float, Gaussian]]


def labeled_ml(weights: npt.ArrayLike, labels: Sequence[str], floor: float = 1e-3) -> Mixture:
    """One ML Gaussian per label from ``weights`` ``(N, Q)``; ``floor`` keeps it definite."""
    w = np.asarray(weights, dtype=np.float64)
    out: Mixture = []
    names = sorted(set(labels))
    lab = np.asarray(labels)
    for name in names:
        x = w[lab == name]
        out.append((x.shape[0] / w.shape[0], Gaussian.from_samples(x, floor=floor)))
    return out


def batch_em(
    weights: npt.ArrayLike, n_components: int, seed: int = 0, floor: float = 1e-3
) -> Mixture:
    """EM with the true number of components (k-means initialisation, 5 restarts)."""
    from sklearn.mixture import GaussianMixture  # evaluation extra: imported on use

    w = np.asarray(weights, dtype=np.float64)
    gm = GaussianMixture(
        n_components=n_components,
        covariance_type="full",
        reg_covar=floor,
        n_init=5,
        max_iter=200,
        random_state=seed,
    ).fit(w)
    return [
        (float(a), Gaussian.from_cov(m, c))
        for a, m, c in zip(gm.weights_, gm.means_, gm.covariances_, strict=True)
    ]


def mixture_logpdf(mixture: Mixture, x: npt.ArrayLike) -> Array:
    """Log-density of a mixture at ``x`` ``(N, Q)``, shape ``(N,)``."""
    pts = np.asarray(x, dtype=np.float64)
    terms = np.array([np.log(a) + np.asarray(g.logpdf(pts)) for a, g in mixture])
    out: Array = special.logsumexp(terms, axis=0)
    return out


def sample_mixture(mixture: Mixture, rng: np.random.Generator, n: int) -> Array:
    alphas = np.array([a for a, _ in mixture])
    counts = rng.multinomial(n, alphas / alphas.sum())
    return np.concatenate(
        [g.sample(rng, int(c)) for (_, g), c in zip(mixture, counts, strict=True)]
    )


def kl_mixtures(p: Mixture, q: Mixture, n: int = 2000, seed: int = 0) -> float:
    """Monte-Carlo :math:`KL(p \\| q)` in nats with ``n`` samples of ``p`` (fixed ``seed``)."""
    x = sample_mixture(p, np.random.default_rng(seed), n)
    return float(np.mean(mixture_logpdf(p, x) - mixture_logpdf(q, x)))
