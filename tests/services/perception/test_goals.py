"""Incremental goal GMM (eq. 3.9-3.11): novelty, exact recursive moments, outliers, ids."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.perception.config import GoalModelConfig
from kobo.services.perception.goals import IncrementalGoalModel


def test_first_point_creates_a_goal_with_sigma_init() -> None:
    cfg = GoalModelConfig(init_std_m=0.04, floor_std_m=0.01)
    model = IncrementalGoalModel(cfg)
    update = model.observe([0.5, 0.2, 0.1])
    assert update.created and update.goal_id == 0 and len(model) == 1
    snap = model.snapshot()
    np.testing.assert_allclose(snap.means_m, [[0.5, 0.2, 0.1]])
    np.testing.assert_allclose(snap.covariances_m2[0], (0.04**2 + 0.01**2) * np.eye(3))
    assert snap.supports[0] == 1.0


def test_points_of_one_goal_give_the_running_mean_and_covariance() -> None:
    """With r = 1: mu_n = mean of the points; Sigma_n = Sigma_init / n + biased sample cov."""
    cfg = GoalModelConfig(init_std_m=0.04, floor_std_m=0.01, novelty_quantile=0.999999)
    model = IncrementalGoalModel(cfg)
    rng = np.random.default_rng(0)
    points = np.array([0.6, -0.1, 0.05]) + rng.normal(0.0, 0.01, (12, 3))
    for p in points:
        update = model.observe(p)
        assert not update.deleted
    assert len(model) == 1
    _, means, covs, supports, _ = model.raw_state()
    n = len(points)
    np.testing.assert_allclose(means[0], points.mean(axis=0), atol=1e-12)
    expected = cfg.init_std_m**2 * np.eye(3) / n + np.cov(points.T, bias=True)
    np.testing.assert_allclose(covs[0], expected, atol=1e-12)
    assert supports[0] == pytest.approx(n)


def test_far_points_make_new_goals_and_responsibilities_are_normalised() -> None:
    model = IncrementalGoalModel(GoalModelConfig())
    for p in ([0.5, 0.2, 0.1], [0.8, -0.3, 0.1], [0.5, 0.21, 0.1]):
        model.observe(p)
    assert len(model) == 2 and model.ids == (0, 1)
    log_r, d2 = model.log_responsibilities([0.52, 0.2, 0.1])
    assert np.exp(log_r).sum() == pytest.approx(1.0)
    assert np.argmax(log_r) == 0 and d2[0] < d2[1]
    # a point metres away: log space keeps the responsibilities finite (no 0/0)
    log_r, _ = model.log_responsibilities([50.0, 50.0, 50.0])
    assert np.all(np.isfinite(log_r)) and np.exp(log_r).sum() == pytest.approx(1.0)


def test_an_unsupported_goal_is_deleted_after_its_lifetime_and_ids_stay_stable() -> None:
    cfg = GoalModelConfig(min_support=3.0, lifetime_points=5)
    model = IncrementalGoalModel(cfg)
    model.observe([0.5, 0.2, 0.1])  # id 0: real goal
    model.observe([0.9, 0.9, 0.9])  # id 1: an outlier, never visited again
    deleted: tuple[int, ...] = ()
    for i in range(6):
        deleted += model.observe([0.5 + 0.001 * i, 0.2, 0.1]).deleted
    assert deleted == (1,)
    assert model.ids == (0,)
    assert model.observe([0.1, -0.6, 0.3]).goal_id == 2  # ids are never reused


def test_seed_and_bad_points() -> None:
    model = IncrementalGoalModel(GoalModelConfig(floor_std_m=0.01))
    model.seed([[0.5, 0.2, 0.1], [0.8, -0.3, 0.1]], std_m=0.03)
    snap = model.snapshot()
    np.testing.assert_allclose(snap.covariances_m2[1], 0.03**2 * np.eye(3))
    with pytest.raises(ValueError, match="3 finite numbers"):
        model.observe([np.nan, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        model.seed([0.1, 0.2, 0.3])
