from __future__ import annotations

import numpy as np
import pytest

from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS
from kobo.services.sim.motion import ReferenceGenerator, SampledPath

DT = 0.001
TOL = 1e-9


def _run_to(gen: ReferenceGenerator, target: np.ndarray, max_steps: int) -> np.ndarray:
    states = []
    zero = np.zeros(7)
    for _ in range(max_steps):
        done = gen.track(target, zero, zero)
        states.append(np.concatenate([gen.position, gen.velocity, gen.acceleration]))
        if done:
            break
    return np.array(states)


def _check_limits(states: np.ndarray) -> None:
    v, a = states[:, 7:14], states[:, 14:21]
    assert np.all(np.abs(v) <= PANDA_LIMITS.v_max * (1 + TOL))
    assert np.all(np.abs(a) <= PANDA_LIMITS.a_max * (1 + TOL))
    jerk = np.diff(a, axis=0) / DT
    assert np.all(np.abs(jerk) <= PANDA_LIMITS.j_max * (1 + 1e-6))


def test_reference_to_a_far_target_respects_velocity_acceleration_and_jerk_limits() -> None:
    gen = ReferenceGenerator(PANDA_LIMITS, DT)
    gen.reset(HOME_RAD)
    target = np.array([2.5, 1.2, -2.5, -0.5, 2.5, 3.5, -2.5])
    states = _run_to(gen, target, 10_000)
    _check_limits(states)
    np.testing.assert_allclose(gen.position, target, atol=1e-9)
    np.testing.assert_allclose(gen.velocity, 0.0, atol=1e-9)
    # the move is long enough to hit the velocity limit of some joint: limits are active
    assert np.any(np.isclose(np.abs(states[:, 7:14]).max(axis=0), PANDA_LIMITS.v_max, rtol=1e-6))


def test_brake_comes_to_rest_within_limits() -> None:
    gen = ReferenceGenerator(PANDA_LIMITS, DT)
    gen.reset(HOME_RAD)
    far = np.array([2.5, 1.2, -2.5, -0.5, 2.5, 3.5, -2.5])
    zero = np.zeros(7)
    for _ in range(300):  # get moving fast
        gen.track(far, zero, zero)
    assert np.abs(gen.velocity).max() > 1.0
    states = []
    for _ in range(2000):
        done = gen.brake()
        states.append(np.concatenate([gen.position, gen.velocity, gen.acceleration]))
        if done:
            break
    assert done
    _check_limits(np.array(states))
    np.testing.assert_allclose(gen.velocity, 0.0, atol=1e-9)


def test_tracking_a_feasible_moving_target_locks_on_to_it() -> None:
    gen = ReferenceGenerator(PANDA_LIMITS, DT)
    t = np.arange(0.0, 2.0, 0.02)
    path = SampledPath(t, np.array(HOME_RAD) + 0.3 * np.sin(np.pi * t)[:, None] * np.ones(7))
    gen.reset(path.sample(0.0).position)
    errors = []
    for k in range(1, 1900):  # the path ends (and stops abruptly) at 1.98 s
        s = path.sample(k * DT)  # the scheme of PandaSim: the path state one cycle ahead
        gen.track(s.position, s.velocity, s.acceleration)
        errors.append(np.abs(gen.position - s.position).max())
    # the path starts at 0.94 rad/s while the reference is at rest: catch up, then lock on
    # to within about one cycle of motion (0.94 rad/s x 1 ms)
    catch_up = int(0.6 / DT)
    assert max(errors[catch_up:]) < 3e-3
    assert max(errors[:catch_up]) > 3e-2  # the test can tell catching up from locked on


def test_sampled_path_interpolates_holds_at_ends_and_does_not_overshoot() -> None:
    times = np.array([0.0, 1.0, 2.0, 3.0])
    values = np.array([[0.0], [1.0], [1.0], [0.0]])
    path = SampledPath(times, values)
    for t_s, v in zip(times, values, strict=True):
        assert path.sample(float(t_s)).position == pytest.approx(v)
    dense = np.array([path.sample(t).position[0] for t in np.linspace(0, 3, 301)])
    assert dense.max() <= 1.0 + 1e-12 and dense.min() >= -1e-12
    after = path.sample(10.0)
    assert after.position == pytest.approx([0.0]) and after.velocity == pytest.approx([0.0])


@pytest.mark.parametrize(
    ("times", "message"),
    [([0.0, 0.5, 0.5], "strictly increasing"), ([-1.0, 0.0, 1.0], "start at >= 0")],
)
def test_sampled_path_refuses_bad_times(times: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        SampledPath(times, np.zeros((3, 7)))
