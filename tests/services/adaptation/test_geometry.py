"""Segment distances (eq. 3.2-3.3 on closed segments) against brute force and their gradients."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.adaptation.geometry import segment_distances, soft_min


def test_distances_match_dense_sampling_of_the_segment() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(5, 3))
    b = a + rng.normal(size=(5, 3))
    o = rng.normal(size=(5, 7, 3))
    d, s, _ = segment_distances(a, b, o)
    u = np.linspace(0.0, 1.0, 20001)
    for i in range(5):
        pts = a[i] + np.outer(u, b[i] - a[i])
        brute = np.linalg.norm(pts[None, :, :] - o[i][:, None, :], axis=2).min(axis=1)
        np.testing.assert_allclose(d[i], brute, atol=1e-6)
    assert np.all((s >= 0.0) & (s <= 1.0))


def test_zero_length_segment_is_point_distance() -> None:
    a = np.array([[1.0, 2.0, 3.0]])
    o = np.array([[[1.0, 2.0, 4.5]]])
    d, s, n = segment_distances(a, a.copy(), o)
    assert d[0, 0] == pytest.approx(1.5)
    assert s[0, 0] == 0.0
    np.testing.assert_allclose(n[0, 0], [0.0, 0.0, -1.0])


@pytest.mark.parametrize("offset", [0.3, -0.4, 1.6])  # interior, before start, beyond end
def test_gradient_matches_finite_differences(offset: float) -> None:
    rng = np.random.default_rng(1)
    a = np.array([[0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.2, 0.0]])
    o = np.array([[[offset, 0.5, 0.3]]]) + 0.01 * rng.normal(size=(1, 1, 3))
    _d, s, n = segment_distances(a, b, o)
    g_a, g_b = (1.0 - s[0, 0]) * n[0, 0], s[0, 0] * n[0, 0]
    h = 1e-7
    for k in range(3):
        e = np.zeros((1, 3))
        e[0, k] = h
        fd_a = (segment_distances(a + e, b, o)[0] - segment_distances(a - e, b, o)[0]) / (2 * h)
        fd_b = (segment_distances(a, b + e, o)[0] - segment_distances(a, b - e, o)[0]) / (2 * h)
        assert fd_a[0, 0] == pytest.approx(g_a[k], abs=1e-6)
        assert fd_b[0, 0] == pytest.approx(g_b[k], abs=1e-6)


def test_soft_min_is_a_lower_bound_that_tends_to_the_minimum() -> None:
    d = np.array([[0.3, 0.5, 0.31], [1.0, 1.0, 1.0]])
    m, weights = soft_min(d, 0.01)
    assert np.all(m <= d.min(axis=1))
    assert m[1] == pytest.approx(1.0 - 0.01 * np.log(3.0))
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    sharp, _ = soft_min(d, 1e-5)
    np.testing.assert_allclose(sharp, d.min(axis=1), atol=1e-4)
    with pytest.raises(ValueError, match="temperature"):
        soft_min(d, 0.0)
