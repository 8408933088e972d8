"""Temporal scaling (eq. 3.4-3.8): slow-down profile, stop at the stop phase, re-acceleration."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kobo.services.adaptation.config import TemporalConfig
from kobo.services.adaptation.temporal import (
    TemporalScaler,
    collision_phase,
    logistic_velocity,
    slowdown_parameters,
)


def test_slope_of_eq_3_8_gives_eps_stop_at_the_stop_phase() -> None:
    gamma, zbar_c, m = slowdown_parameters(70.0, 10.0, 25.0, 0.1, 0.1)
    assert gamma == 25.0 and zbar_c == 45.0
    sigma = logistic_velocity(np.array([0.0, zbar_c, 70.0]), 1.0, 0.0, m, zbar_c, 0.1)
    assert sigma[0] == pytest.approx(1.0, abs=1e-3)
    assert sigma[2] == pytest.approx(0.1)  # sigma(z_stop) = eps_stop
    # At z_c the velocity deviates from dz_0 by eps_start / (1 + eps_start) (eq. 3.4).
    assert sigma[1] == pytest.approx(1.0 - 0.1 / 1.1)


def test_eq_3_7_shortens_the_slowdown_when_the_stop_is_close() -> None:
    gamma, zbar_c, _ = slowdown_parameters(30.0, 20.0, 25.0, 0.1, 0.1)
    assert gamma < 10.0 and zbar_c > 20.0  # z_stop - gamma > z_n


def _run(
    scaler: TemporalScaler, blocked_until_s: float, zbar_stop: float, seconds: float
) -> list[tuple[float, float, float, str]]:
    t, dt = 0.0, 0.01
    trace: list[tuple[float, float, float, str]] = []
    while t < seconds:
        t += dt
        scaler.update(zbar_stop if t < blocked_until_s else math.inf, t)
        st = scaler.step(dt, t)
        trace.append((t, st.z, st.sigma, st.regime))
    return trace


def test_reaches_the_stop_phase_and_reaccelerates_when_clear() -> None:
    scaler = TemporalScaler(TemporalConfig(duration_s=4.0, clear_hold_s=0.2))
    trace = _run(scaler, blocked_until_s=8.0, zbar_stop=50.0, seconds=14.0)
    while_blocked = [row for row in trace if row[0] < 8.0]
    # Smooth slow-down: the velocity decreases monotonically, then the robot stops at z_stop.
    sigmas = np.array([row[2] for row in while_blocked])
    assert np.all(np.diff(sigmas) <= 1e-12)
    assert while_blocked[-1][3] == "stopped" and while_blocked[-1][2] == 0.0
    # Stops at z_stop, or within gamma_min before it (the last crawl becomes a hard stop).
    assert 0.5 - 0.005 - 1e-9 <= while_blocked[-1][1] <= 0.5
    assert max(row[1] for row in while_blocked) <= 0.5 + 1e-12
    # Re-acceleration after the clear hold, back to cruise at full speed, then the end.
    after = [row for row in trace if row[0] >= 8.0]
    assert any(row[3] == "accelerate" for row in after)
    assert after[-1][1] == 1.0
    cruise = [row for row in after if row[3] == "cruise"]
    assert cruise and cruise[0][2] == 1.0


def test_collision_right_ahead_is_a_hard_stop() -> None:
    scaler = TemporalScaler(TemporalConfig(duration_s=4.0), z0=0.4)
    scaler.update(40.2, 0.0)  # crossing 0.2 % of the path ahead
    st = scaler.step(0.01, 0.01)
    assert st.regime == "stopped" and st.sigma == 0.0 and st.z == pytest.approx(0.4)


def test_no_reacceleration_before_the_clear_hold() -> None:
    scaler = TemporalScaler(TemporalConfig(duration_s=4.0, clear_hold_s=0.5), z0=0.4)
    scaler.update(40.0, 0.0)
    assert scaler.update(math.inf, 0.1).regime == "stopped"
    assert scaler.update(math.inf, 0.7).regime == "accelerate"


def test_schedule_does_not_change_the_state() -> None:
    scaler = TemporalScaler(TemporalConfig(duration_s=2.0), z0=0.1)
    before = scaler.state
    times, phases = scaler.schedule(1.0, 0.1, 0.0)
    assert scaler.state == before
    assert times.shape == phases.shape == (11,)
    np.testing.assert_allclose(phases, np.minimum(0.1 + times / 2.0, 1.0))


def test_collision_phase_is_the_first_blocked_phase() -> None:
    phases = np.linspace(0.0, 1.0, 11)
    path = np.stack([phases, np.zeros(11), np.zeros(11)], axis=1)
    obstacle = np.array([[0.62, 0.05, 0.0]])
    z = collision_phase(path, phases, obstacle, 0.1)
    assert z == pytest.approx(0.5)  # first hit at 0.6, one grid step back
    assert collision_phase(path, phases, obstacle + 1.0, 0.1) == math.inf


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="eps_start"):
        TemporalConfig(eps_start=1.5)
    with pytest.raises(ValueError, match="non-negative"):
        TemporalScaler(TemporalConfig()).step(-1.0, 0.0)


def test_robot_inside_the_zone_may_leave_but_not_approach() -> None:
    phases = np.linspace(0.0, 1.0, 11)
    path = np.stack([phases, np.zeros(11), np.zeros(11)], axis=1)
    # A person came to the robot's current point from behind: moving on leads out.
    behind = np.array([[-0.05, 0.0, 0.0]])
    assert collision_phase(path, phases, behind, 0.2) == math.inf
    # ... and re-enters further on: stop before the re-entry.
    both = np.array([[-0.05, 0.0, 0.0], [0.8, 0.0, 0.0]])
    assert collision_phase(path, phases, both, 0.2) == pytest.approx(0.5)
    # A person just ahead of the robot: moving on approaches, so stop here.
    ahead = np.array([[0.12, 0.0, 0.0]])
    assert collision_phase(path, phases, ahead, 0.2) == 0.0


def test_stopped_robot_goes_again_when_the_stop_moves_a_slowdown_ahead() -> None:
    cfg = TemporalConfig(duration_s=4.0, gamma_opt=25.0, clear_hold_s=0.0)
    scaler = TemporalScaler(cfg, z0=0.3)
    assert scaler.update(30.2, 0.0).regime == "stopped"
    assert scaler.update(40.0, 0.1).regime == "stopped"  # only 10 ahead: stay
    assert scaler.update(70.0, 0.2).regime == "accelerate"  # 40 ahead: go


def test_the_fast_schedule_is_the_schedule_of_repeated_steps() -> None:
    """schedule() on plain floats against the reference loop of step(), in every regime."""
    rng = np.random.default_rng(11)
    config = TemporalConfig(duration_s=2.0)
    regimes: set[str] = set()
    for _ in range(300):
        scaler = TemporalScaler(config, z0=float(rng.uniform(0.0, 0.9)))
        now = 0.0
        for _ in range(int(rng.integers(0, 6))):  # a random history of stops and clearings
            now += float(rng.uniform(0.0, 0.6))
            ahead = 100.0 * scaler.state.z + float(rng.uniform(-5.0, 40.0))
            scaler.update(ahead if rng.random() < 0.6 else math.inf, now)
            scaler.step(float(rng.uniform(0.0, 0.2)), now)
        scaler.set_speed_cap(float(rng.choice([1.0, rng.uniform(0.0, 1.0)])))
        regimes.add(scaler.state.regime)
        before = scaler.state
        dt = float(rng.uniform(0.005, 0.1))
        times, phases = scaler.schedule(1.0, dt, now)
        assert scaler.state == before
        ref_times, ref_phases = scaler._schedule_by_steps(1.0, dt, now)
        np.testing.assert_array_equal(times, ref_times)
        np.testing.assert_allclose(phases, ref_phases, rtol=0.0, atol=1e-12)
    assert regimes == {"cruise", "decelerate", "stopped", "accelerate"}
