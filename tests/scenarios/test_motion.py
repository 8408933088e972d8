"""Minimum-jerk segments, grid sampling and the marker-noise model."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.scenarios.motion import MarkerNoise, Segment, StreamSampler, min_jerk


def test_min_jerk_profile() -> None:
    s = np.linspace(0, 1, 101)
    m = min_jerk(s)
    assert m[0] == 0.0 and m[-1] == 1.0 and m[50] == pytest.approx(0.5)
    assert np.all(np.diff(m) >= 0)


def test_reach_has_bell_speed_and_rests_at_the_ends() -> None:
    seg = Segment("reach", "g", 1.0, 2.0, np.zeros(3), np.array([0.4, 0.0, 0.0]))
    times = np.linspace(1.0, 3.0, 201)
    speed = seg.speed_at(times)
    assert speed[0] == pytest.approx(0.0) and speed[-1] == pytest.approx(0.0)
    assert int(np.argmax(speed)) == 100  # peak mid-way
    assert speed.max() == pytest.approx(1.875 * 0.4 / 2.0)  # min-jerk peak speed 15/8 d/T
    positions = seg.position_at(times)
    np.testing.assert_allclose(positions[0], 0.0)
    np.testing.assert_allclose(positions[-1], [0.4, 0, 0])
    # finite differences agree with the analytic speed
    fd = np.linalg.norm(np.diff(positions, axis=0), axis=1) / np.diff(times)
    np.testing.assert_allclose(fd, 0.5 * (speed[1:] + speed[:-1]), atol=2e-3)


def test_via_offset_bends_the_path_but_keeps_the_endpoints() -> None:
    seg = Segment("reach", "g", 0.0, 1.0, np.zeros(3), np.ones(3), np.array([0, 0, 0.1]))
    mid = seg.position_at([0.5])[0]
    assert mid[2] == pytest.approx(0.5 + 0.1)
    np.testing.assert_allclose(seg.position_at([1.0])[0], 1.0)


def test_sampler_uses_one_grid_across_segments() -> None:
    a = Segment("reach", "a", 0.0, 0.5003, np.zeros(3), np.ones(3))
    b = Segment("dwell", "a", a.t_end_s, 0.7, np.ones(3), np.ones(3))
    sampled = StreamSampler(None, 150.0).collect([a, b], 1.2003)
    steps = np.diff(sampled.stream.times_s)
    np.testing.assert_allclose(steps, 1 / 150.0, rtol=1e-9)
    assert sampled.stream.times_s[0] == 0.0
    np.testing.assert_allclose(sampled.stream.positions_m, sampled.clean_positions_m)


@pytest.mark.parametrize(("std_m", "white_m"), [(0.01, 0.002), (0.01, 0.01), (0.005, 0.0)])
def test_marker_noise_has_the_requested_std(std_m: float, white_m: float) -> None:
    noise = MarkerNoise(np.random.default_rng(3), std_m=std_m, white_std_m=white_m)
    x = np.vstack([noise.sample(1000) for _ in range(60)])  # 400 s in chunks
    np.testing.assert_allclose(x.std(axis=0), std_m, rtol=0.1)
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=0.2 * std_m)


def test_correlated_noise_is_smooth() -> None:
    """Frame-to-frame jitter is the white part only (a few mm), not the 1 cm total."""
    noise = MarkerNoise(np.random.default_rng(4), std_m=0.01, white_std_m=0.002)
    step = np.diff(noise.sample(20000), axis=0).std(axis=0)
    assert np.all(step < 0.004)  # white alone gives 0.002 * sqrt(2) = 0.0028
    iid = MarkerNoise(np.random.default_rng(4), std_m=0.01, white_std_m=0.01)
    assert np.all(np.diff(iid.sample(20000), axis=0).std(axis=0) > 0.012)


def test_bad_noise_parameters() -> None:
    with pytest.raises(ValueError):
        MarkerNoise(np.random.default_rng(0), std_m=0.01, white_std_m=0.02)
    with pytest.raises(ValueError):
        Segment("reach", "x", 0.0, 0.0, np.zeros(3), np.ones(3))


def test_chunked_noise_continues_across_chunks() -> None:
    """The filter state carries over: chunk boundaries are as smooth as the inside."""
    noise = MarkerNoise(np.random.default_rng(6), std_m=0.01, white_std_m=0.0)
    x = np.vstack([noise.sample(10) for _ in range(500)] + [noise.sample(1) for _ in range(50)])
    steps = np.abs(np.diff(x, axis=0))
    boundary = steps[9::10][:499]  # steps from the last sample of a chunk to the next
    inside = np.delete(steps[:5000], np.s_[9::10], axis=0)
    assert boundary.mean() < 1.5 * inside.mean()  # a restart would give ~0.01 m jumps
    assert steps[-50:].max() < 5 * inside.std() + inside.mean()
