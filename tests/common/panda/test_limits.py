from __future__ import annotations

import numpy as np
import pytest

from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS, JointLimits


def test_clip_position_changes_only_out_of_range_joints_and_reports_them() -> None:
    q = np.array(HOME_RAD)
    q[1] = 2.5  # above 1.7628
    q[3] = 0.2  # above -0.0698
    original = q.copy()
    result = PANDA_LIMITS.clip_position(q)
    assert result.clipped
    assert result.mask.tolist() == [False, True, False, True, False, False, False]
    assert result.value[1] == pytest.approx(1.7628)
    assert result.value[3] == pytest.approx(-0.0698)
    np.testing.assert_array_equal(result.value[[0, 2, 4, 5, 6]], original[[0, 2, 4, 5, 6]])
    np.testing.assert_array_equal(q, original)  # input untouched


def test_clip_position_of_a_trajectory_marks_joints_clipped_in_any_sample() -> None:
    path = np.tile(np.array(HOME_RAD), (5, 1))
    path[2, 5] = -1.0  # below -0.0175
    result = PANDA_LIMITS.clip_position(path)
    assert result.value.shape == (5, 7)
    assert result.mask.tolist() == [False] * 5 + [True, False]
    assert np.all(result.value >= PANDA_LIMITS.q_min) and np.all(result.value <= PANDA_LIMITS.q_max)


def test_within_limits_is_not_clipped_and_margin_moves_bounds_inward() -> None:
    assert not PANDA_LIMITS.clip_position(HOME_RAD).clipped
    at_max = PANDA_LIMITS.q_max
    result = PANDA_LIMITS.clip_position(at_max, margin_rad=0.01)
    np.testing.assert_allclose(result.value, at_max - 0.01)


def test_scaled_limits_scale_rates_but_not_positions() -> None:
    half = PANDA_LIMITS.scaled(0.5, 0.25, 1.0)
    np.testing.assert_allclose(half.v_max, PANDA_LIMITS.v_max * 0.5)
    np.testing.assert_allclose(half.a_max, PANDA_LIMITS.a_max * 0.25)
    np.testing.assert_allclose(half.q_max, PANDA_LIMITS.q_max)
    with pytest.raises(ValueError, match="velocity scale"):
        PANDA_LIMITS.scaled(1.5, 1.0, 1.0)


def test_inconsistent_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="position_min_rad must be below"):
        JointLimits(
            position_min_rad=(1.0,) * 7,
            position_max_rad=(0.0,) * 7,
            velocity_max_rad_s=(1.0,) * 7,
            acceleration_max_rad_s2=(1.0,) * 7,
            jerk_max_rad_s3=(1.0,) * 7,
            torque_max_nm=(1.0,) * 7,
        )
