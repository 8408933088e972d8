"""Smoothed velocity and zero-velocity points on synthetic stops with 1 cm marker noise."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.perception.config import ZeroVelocityConfig
from kobo.services.perception.zero_velocity import (
    StopEvent,
    VelocityEstimator,
    ZeroVelocityDetector,
)

from .synthetic import reach_and_stop

WAYPOINTS = [[0.9, 0.0, 0.1], [0.6, 0.3, 0.05], [0.7, -0.3, 0.05], [0.5, 0.0, 0.2]]


def detect(
    times: np.ndarray, positions: np.ndarray, config: ZeroVelocityConfig
) -> list[tuple[float, StopEvent]]:
    est = VelocityEstimator(config.window_s, config.min_window_samples)
    det = ZeroVelocityDetector(config)
    events = []
    for t, x in zip(times, positions, strict=True):
        e = det.step(float(t), tuple(x), est.push(float(t), *x))
        events.append((float(t), e))
    return events


def test_velocity_estimate_recovers_a_constant_velocity_under_noise() -> None:
    rng = np.random.default_rng(3)
    v_true = np.array([0.4, -0.2, 0.1])
    times = 5e8 + np.arange(300) / 150.0  # large absolute stamps must not cancel
    x = np.array([0.5, 0.0, 0.1]) + (times - times[0])[:, None] * v_true
    noisy = x + rng.normal(0.0, 0.01, x.shape)
    est = VelocityEstimator(0.25, 5)
    errors = []
    for t, p in zip(times, noisy, strict=True):
        e = est.push(float(t), *p)
    # after the window filled, the estimate is within a few noise sigmas (~2 cm/s)
    for t, p in zip(times + 2.0, noisy + 2.0 * v_true, strict=True):
        e = est.push(float(t), *p)
        errors.append(np.linalg.norm(np.array(e.velocity_m_s) - v_true))
    assert np.median(errors) < 0.05
    assert np.linalg.norm(np.array(e.position_m) - (x[-1] + 2.0 * v_true)) < 0.02


def test_one_point_per_stop_close_to_the_stop_position() -> None:
    times, noisy, _ = reach_and_stop(WAYPOINTS, noise_m=0.01, seed=1)
    events = detect(times, noisy, ZeroVelocityConfig())
    points = [(t, e.point_m) for t, e in events if e.point_m is not None]
    assert len(points) == len(WAYPOINTS)
    for (_, p), w in zip(points, WAYPOINTS, strict=True):
        assert np.linalg.norm(p - np.array(w)) < 0.01  # mean of >= 45 samples of 1 cm noise


def test_no_point_while_moving_and_none_for_a_short_pause() -> None:
    cfg = ZeroVelocityConfig()
    # a 0.1 s pause (shorter than min_duration_s) between two reaches yields no point
    times, noisy, _ = reach_and_stop(
        [[0.9, 0.0, 0.1], [0.6, 0.3, 0.05], [0.4, 0.0, 0.1]], stop_s=0.1, noise_m=0.01, seed=2
    )
    events = detect(times, noisy, cfg)
    assert [e.point_m for _, e in events if e.point_m is not None] == []
    assert not any(e.resting for _, e in events)


def test_noise_at_rest_does_not_split_a_long_stop() -> None:
    times, noisy, _ = reach_and_stop([[0.6, 0.1, 0.1]], stop_s=10.0, noise_m=0.01, seed=4)
    events = detect(times, noisy, ZeroVelocityConfig())
    assert sum(e.point_m is not None for _, e in events) == 1
    assert all(e.ended_stop_s is None for _, e in events)
    assert events[-1][1].resting and events[-1][1].rest_elapsed_s > 9.0


def test_end_of_stop_reports_its_duration() -> None:
    times, noisy, _ = reach_and_stop(
        [[0.9, 0.0, 0.1], [0.6, 0.3, 0.05]], stop_s=1.0, noise_m=0.005, seed=5
    )
    ended = [e.ended_stop_s for _, e in detect(times, noisy, ZeroVelocityConfig())]
    durations = [d for d in ended if d is not None]
    assert len(durations) == 1 and 0.7 < durations[0] < 1.3


def test_exit_speed_below_threshold_is_rejected() -> None:
    with pytest.raises(ValueError, match="exit_speed_m_s"):
        ZeroVelocityConfig(speed_threshold_m_s=0.3, exit_speed_m_s=0.1)


def test_running_sums_equal_a_batch_fit_over_the_window_after_many_rebases() -> None:
    rng = np.random.default_rng(9)
    times = 1.7e9 + np.cumsum(rng.uniform(0.004, 0.009, 3000))  # jittered, epoch stamps
    xs = np.cumsum(rng.normal(0.0, 0.003, (3000, 3)), axis=0)
    est = VelocityEstimator(0.25, 5, rebase_every=64)
    for i, (t, x) in enumerate(zip(times, xs, strict=True)):
        e = est.push(float(t), *x)
        if i % 211 == 0 and i > 100:
            inside = times >= t - 0.25
            inside[i + 1 :] = False
            tt = times[inside] - t
            slope, intercept = np.polyfit(tt, xs[inside], 1)
            np.testing.assert_allclose(e.velocity_m_s, slope, rtol=1e-6, atol=1e-9)
            np.testing.assert_allclose(e.position_m, intercept, rtol=1e-6, atol=1e-9)
            assert len(est) == int(inside.sum())
