"""Gaussian as mean + Cholesky: closed forms against scipy at 80-D."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from kobo.common.gaussian import (
    Gaussian,
    NotPositiveDefiniteError,
    condition_linear,
    condition_on_dims,
    kl_divergence,
    psd_floor,
)


def _random_cov(rng: np.random.Generator, d: int, scale: float) -> np.ndarray:
    a = rng.standard_normal((d, d))
    return scale * (a @ a.T / d + 0.1 * np.eye(d))


@pytest.mark.parametrize("scale", [1e-8, 1.0, 1e6])
def test_logpdf_equals_scipy_at_80d(scale: float) -> None:
    rng = np.random.default_rng(1)
    d = 80
    cov = _random_cov(rng, d, scale)
    mean = rng.standard_normal(d)
    g = Gaussian.from_cov(mean, cov)
    x = rng.multivariate_normal(mean, cov, size=5)
    ref = stats.multivariate_normal(mean, cov).logpdf(x)
    np.testing.assert_allclose(g.logpdf(x), ref, rtol=1e-8, atol=1e-6)
    single = g.logpdf(x[0])
    assert isinstance(single, float)
    assert single == pytest.approx(ref[0], rel=1e-8, abs=1e-6)
    # Raw densities under/overflow at this scale; the log-density stays finite.
    assert np.all(np.isfinite(g.logpdf(x)))


def test_mahalanobis_matches_inverse() -> None:
    rng = np.random.default_rng(2)
    cov = _random_cov(rng, 10, 2.0)
    g = Gaussian.from_cov(np.zeros(10), cov)
    x = rng.standard_normal((4, 10))
    ref = np.einsum("ij,jk,ik->i", x, np.linalg.inv(cov), x)
    np.testing.assert_allclose(g.mahalanobis_sq(x), ref, rtol=1e-10)


def test_sampling_statistics_match() -> None:
    rng = np.random.default_rng(3)
    cov = _random_cov(rng, 5, 1.0)
    g = Gaussian.from_cov(np.arange(5.0), cov)
    x = g.sample(np.random.default_rng(4), 40000)
    np.testing.assert_allclose(x.mean(axis=0), np.arange(5.0), atol=0.03)
    np.testing.assert_allclose(np.cov(x.T), cov, atol=0.05)


def test_from_samples_single_sample_needs_floor() -> None:
    x = np.ones((1, 4))
    with pytest.raises(NotPositiveDefiniteError):
        Gaussian.from_samples(x)
    g = Gaussian.from_samples(x, floor=0.5)
    np.testing.assert_allclose(g.cov, 0.5 * np.eye(4))


def test_from_samples_shrinkage_and_ml() -> None:
    rng = np.random.default_rng(5)
    x = rng.standard_normal((50, 3))
    g = Gaussian.from_samples(x)
    np.testing.assert_allclose(g.cov, np.cov(x.T, bias=True), atol=1e-12)
    s = Gaussian.from_samples(x, shrinkage=1.0)
    np.testing.assert_allclose(s.cov, np.diag(np.diag(np.cov(x.T, bias=True))), atol=1e-12)


def test_inputs_not_mutated_and_immutable() -> None:
    mean = np.zeros(3)
    cov = np.eye(3)
    g = Gaussian.from_cov(mean, cov)
    mean[0] = 5.0
    assert g.mean[0] == 0.0
    with pytest.raises(ValueError):
        g.mean[0] = 1.0


def test_condition_linear_equals_joint_conditioning() -> None:
    rng = np.random.default_rng(6)
    d, m = 12, 7
    prior = Gaussian.from_cov(rng.standard_normal(d), _random_cov(rng, d, 1.0))
    H = rng.standard_normal((m, d))
    noise = 0.05
    o = rng.standard_normal(m)
    post, log_ml = condition_linear(prior, H, o, noise)
    # Joint of [w; o]: conditioning on the last m coordinates gives the posterior of w.
    cov_w = prior.cov
    joint_cov = np.block([[cov_w, cov_w @ H.T], [H @ cov_w, H @ cov_w @ H.T + noise * np.eye(m)]])
    joint = Gaussian.from_cov(np.concatenate([prior.mean, H @ prior.mean]), joint_cov)
    ref = condition_on_dims(joint, np.arange(d, d + m), o)
    np.testing.assert_allclose(post.mean, ref.mean, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(post.cov, ref.cov, rtol=1e-7, atol=1e-10)
    evidence = stats.multivariate_normal(H @ prior.mean, joint_cov[d:, d:]).logpdf(o)
    assert log_ml == pytest.approx(evidence, rel=1e-9)


def test_kl_closed_form() -> None:
    p = Gaussian.from_cov(np.zeros(2), np.diag([1.0, 2.0]))
    q = Gaussian.from_cov(np.array([1.0, 0.0]), np.diag([2.0, 2.0]))
    ref = 0.5 * (0.5 + 1.0 + 0.5 - 2 + np.log(4.0 / 2.0))
    assert kl_divergence(p, q) == pytest.approx(ref)
    assert kl_divergence(p, p) == pytest.approx(0.0, abs=1e-12)


def test_psd_floor_repairs_negative_direction() -> None:
    c = np.diag([1.0, -1e-3])
    fixed = psd_floor(c, 1e-2)
    assert np.linalg.eigvalsh(fixed).min() == pytest.approx(1e-2)
    assert c[1, 1] == -1e-3
