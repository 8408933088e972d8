"""ProMP core: basis, ridge regression, conditioning, phase estimation, re-sampling."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.common.gaussian import Gaussian, condition_on_dims
from kobo.common.promp import (
    GrowingArclength,
    InteractionProMP,
    ProMP,
    RBFBasis,
    arclength,
    arclength_progress,
    estimate_phase_end,
    moving_mean,
    observation_matrix,
    phase_from_times,
    resample_equidistant,
    ridge_weights,
    stack_observation,
)


def test_basis_is_normalised_and_takes_phase() -> None:
    basis = RBFBasis(8)
    phi = basis(np.linspace(0, 0.4, 20))
    assert phi.shape == (20, 8)
    np.testing.assert_allclose(phi.sum(axis=1), 1.0)
    # A partial observation is not stretched: phase 0.4 puts mass on early bases only.
    assert phi[-1, 6:].sum() < 0.01


@pytest.mark.parametrize(("n_basis", "width"), [(8, 1.0), (5, 0.5), (20, 1.5), (8, 0.04)])
def test_basis_matches_the_definition_everywhere(n_basis: int, width: float) -> None:
    # The one-exp recurrence (inside [-1, 2]) and the shifted form (outside, or narrow
    # bases) both equal eq. 1.1-1.2 evaluated directly with the row maximum removed.
    basis = RBFBasis(n_basis, width)
    for z in (np.linspace(-1.0, 2.0, 301), np.linspace(-3.0, 4.0, 71), np.array([0.5])):
        d = (z[:, None] - basis.centres[None, :]) / basis.h
        e = -0.5 * d * d
        b = np.exp(e - e.max(axis=1, keepdims=True))
        np.testing.assert_allclose(basis(z), b / b.sum(axis=1, keepdims=True), atol=1e-13)


def test_ridge_recovers_weights_and_keeps_inputs() -> None:
    basis = RBFBasis(6)
    z = np.linspace(0, 1, 100)
    phi = basis(z)
    w_true = np.random.default_rng(0).standard_normal(12)
    traj = phi @ w_true.reshape(2, 6).T
    before = traj.copy()
    w = ridge_weights(phi, traj, ridge=1e-10)
    np.testing.assert_allclose(w, w_true, atol=1e-5)
    np.testing.assert_array_equal(traj, before)
    H = observation_matrix(phi, 2, [0, 1])
    np.testing.assert_allclose(H @ w_true, stack_observation(traj), atol=1e-12)


def _random_iprompt(rng: np.random.Generator, basis: RBFBasis) -> InteractionProMP:
    n = basis.n_basis * 5
    a = rng.standard_normal((n, n))
    g = Gaussian.from_cov(rng.standard_normal(n), a @ a.T / n + 0.05 * np.eye(n))
    return InteractionProMP(ProMP(basis, 5, g), n_human=2)


def test_condition_on_human_equals_joint_conditioning() -> None:
    rng = np.random.default_rng(1)
    basis = RBFBasis(5)
    ip = _random_iprompt(rng, basis)
    phase = np.linspace(0, 0.5, 9)
    human = rng.standard_normal((9, 2))
    noise = 0.01
    post, log_ml = ip.condition_on_human(phase, human, noise)
    H = ip.promp.observation_matrix(phase, ip.human_dims)
    m, d = H.shape
    cov_w = ip.promp.weights.cov
    joint_cov = np.block([[cov_w, cov_w @ H.T], [H @ cov_w, H @ cov_w @ H.T + noise * np.eye(m)]])
    joint = Gaussian.from_cov(
        np.concatenate([ip.promp.weights.mean, H @ ip.promp.weights.mean]), joint_cov
    )
    ref = condition_on_dims(joint, np.arange(d, d + m), stack_observation(human))
    np.testing.assert_allclose(post.promp.weights.mean, ref.mean, atol=1e-8)
    np.testing.assert_allclose(post.promp.weights.cov, ref.cov, atol=1e-8)
    assert np.isfinite(log_ml)
    assert post.robot_mean(np.linspace(0, 1, 4)).shape == (4, 3)


def test_mean_variance_and_samples_agree() -> None:
    rng = np.random.default_rng(2)
    basis = RBFBasis(5)
    promp = _random_iprompt(rng, basis).promp
    z = np.linspace(0, 1, 7)
    samples = promp.sample_trajectories(np.random.default_rng(3), z, 20000)
    np.testing.assert_allclose(samples.mean(axis=0), promp.mean_trajectory(z), atol=0.05)
    np.testing.assert_allclose(samples.var(axis=0), promp.variance_trajectory(z), rtol=0.06)


def test_phase_end_estimated_from_partial_observation() -> None:
    rng = np.random.default_rng(4)
    basis = RBFBasis(8)
    z = np.linspace(0, 1, 60)
    demos = []
    for _ in range(20):
        y = np.stack(
            [np.sin(np.pi * z) * 5 + rng.normal(0, 0.05), 10 * z**2 + rng.normal(0, 0.05)], axis=1
        )
        demos.append(ridge_weights(basis(z), y))
    promp = ProMP.from_weight_samples(basis, 2, np.array(demos), floor=1e-4)
    true_end = 0.45
    zo = np.linspace(0, true_end, 25)
    obs = np.stack([np.sin(np.pi * zo) * 5, 10 * zo**2], axis=1)
    grid = np.linspace(0.1, 1.0, 19)
    est = estimate_phase_end(promp, np.linspace(0, 1, 25), obs, 0.01, grid)
    assert est.phase_end == pytest.approx(true_end, abs=0.051)
    assert len(est.scores) == 19


def test_resample_equidistant_spacing() -> None:
    t = np.linspace(0, 1, 200) ** 3  # slow start, fast end
    path = np.stack([t, np.zeros_like(t)], axis=1)
    r = resample_equidistant(path, 11)
    np.testing.assert_allclose(r[:, 0], np.linspace(0, 1, 11), atol=1e-3)
    np.testing.assert_allclose(arclength_progress(path), t, atol=1e-12)


def test_growing_arclength_equals_arclength_as_a_path_grows_or_changes() -> None:
    rng = np.random.default_rng(3)
    path = np.cumsum(rng.normal(0.0, 0.03, (120, 3)), axis=0)
    grow = GrowingArclength(0.04)
    for n in (2, 3, 40, 40, 41, 120, 10):  # growing, repeated, then a shorter prefix
        np.testing.assert_array_equal(grow(path[:n]), arclength(path[:n], 0.04))
    other = path.copy()
    other[5] += 0.5  # the same length, an earlier sample changed: walks on from there
    np.testing.assert_array_equal(grow(other), arclength(other, 0.04))
    other[0] -= 0.5  # the first one
    np.testing.assert_array_equal(grow(other), arclength(other, 0.04))
    t = np.arange(120) / 60.0
    for n in (10, 11, 12, 60, 120):  # a smoothed path: its last half window moves as it grows
        smooth = moving_mean(path[:n], t[:n], 0.1)
        np.testing.assert_array_equal(grow(smooth), arclength(smooth, 0.04))
    within = GrowingArclength(0.04, within_step=True)
    for n in (2, 3, 40, 41, 120, 10):
        np.testing.assert_array_equal(within(path[:n]), arclength(path[:n], 0.04, within_step=True))
    both = GrowingArclength(0.04)  # one walk, both lengths (the phase's and the timing's)
    for n in (2, 40, 41, 120, 10):
        plain, counted = both.lengths(path[:n])
        np.testing.assert_array_equal(plain, arclength(path[:n], 0.04))
        np.testing.assert_array_equal(counted, arclength(path[:n], 0.04, within_step=True))
    assert both.lengths(path, within_step=False)[1] is None
    with pytest.raises(ValueError):
        GrowingArclength(0.0)


def test_within_a_step_the_arc_length_follows_the_motion() -> None:
    x = np.concatenate([np.zeros(5), np.linspace(0.0, 1.0, 11), np.ones(5)])  # rest, 1, rest
    path = np.stack([x, np.zeros_like(x)], axis=1)
    stepped = arclength(path, 0.25)  # kept at 0.3, 0.6, 0.9: steps, and the last 0.1 lost
    within = arclength(path, 0.25, within_step=True)
    assert stepped[-1] == pytest.approx(0.9) and within[-1] == pytest.approx(1.0)
    np.testing.assert_allclose(within, x, atol=1e-12)  # a straight motion: its own length
    back = path.copy()
    back[17, 0] = 0.95  # jitter back towards the last kept sample: the length never falls
    assert np.all(np.diff(arclength(back, 0.25, within_step=True)) >= 0.0)


def test_moving_mean_keeps_a_line_and_averages_white_noise() -> None:
    t = np.arange(0.0, 2.0, 0.01)  # 100 Hz: a 0.1 s window is 11 samples
    line = np.stack([t, -2.0 * t], axis=1)
    smooth = moving_mean(line, t, 0.1)
    np.testing.assert_allclose(smooth[5:-5], line[5:-5], atol=1e-12)  # centred: no lag
    assert smooth[0, 0] > line[0, 0]  # the end samples repeated beyond the ends
    noise = np.random.default_rng(0).normal(0.0, 1.0, (t.size, 3))
    assert moving_mean(noise, t, 0.1).std() < 0.4
    np.testing.assert_array_equal(moving_mean(noise, t, 0.01), noise)  # under 3 samples
    np.testing.assert_array_equal(moving_mean(noise[:2], t[:2], 1.0), noise[:2])


def test_phase_from_times_rejects_unsorted() -> None:
    np.testing.assert_allclose(phase_from_times([1.0, 2.0, 3.0]), [0, 0.5, 1])
    with pytest.raises(ValueError):
        phase_from_times([1.0, 1.0])


def test_public_surface_is_what_the_docstring_says() -> None:
    import kobo.common.promp as pkg

    for name in pkg.__all__:
        assert getattr(pkg, name) is not None
        assert name in (pkg.__doc__ or ""), f"{name} is exported but not documented"
