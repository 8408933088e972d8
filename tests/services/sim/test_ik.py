from __future__ import annotations

import numpy as np
import pytest

from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS
from kobo.common.panda.model import Kinematics, load_model
from kobo.services.sim.ik import DampedLeastSquaresIK, IKSettings, rotation_error


@pytest.fixture(scope="module")
def ik() -> DampedLeastSquaresIK:
    return DampedLeastSquaresIK(Kinematics(load_model()), PANDA_LIMITS, IKSettings())


@pytest.mark.parametrize("target", [(0.5, 0.2, 0.3), (0.4, -0.3, 0.6), (0.6, 0.4, 0.05)])
def test_reachable_position_target_is_reached_inside_the_limits(
    ik: DampedLeastSquaresIK, target: tuple[float, float, float]
) -> None:
    seed = np.array(HOME_RAD)
    result = ik.solve(target, seed)
    assert result.converged
    assert np.all(result.q_rad >= PANDA_LIMITS.q_min) and np.all(result.q_rad <= PANDA_LIMITS.q_max)
    # check with an independent forward-kinematics instance
    reached = Kinematics(load_model()).pose(result.q_rad).position_m
    assert np.linalg.norm(reached - np.array(target)) <= 1e-4
    np.testing.assert_array_equal(seed, np.array(HOME_RAD))  # seed untouched


def test_position_and_orientation_target_is_reached(ik: DampedLeastSquaresIK) -> None:
    kin = Kinematics(load_model())
    goal_q = np.array([0.4, 0.1, -0.2, -1.9, 0.3, 2.0, 0.2])
    goal = kin.pose(goal_q)
    result = ik.solve(goal.position_m, np.array(HOME_RAD), orientation_wxyz=goal.orientation_wxyz)
    assert result.converged
    pose = kin.pose(result.q_rad)
    assert np.linalg.norm(pose.position_m - goal.position_m) <= 1e-4
    assert np.linalg.norm(rotation_error(goal.orientation_wxyz, pose.orientation_wxyz)) <= 1e-3


def test_unreachable_target_gives_the_closest_pose_and_says_so(ik: DampedLeastSquaresIK) -> None:
    target = np.array([1.5, 0.0, 0.3])  # the Panda reaches ~0.85 m
    start = Kinematics(load_model()).pose(np.array(HOME_RAD)).position_m
    result = ik.solve(target, np.array(HOME_RAD))
    assert not result.converged
    assert result.position_error_m < np.linalg.norm(target - start) - 0.3
    assert np.all(result.q_rad >= PANDA_LIMITS.q_min) and np.all(result.q_rad <= PANDA_LIMITS.q_max)


def test_rotation_error_is_the_rotation_vector_between_orientations() -> None:
    identity = np.array([1.0, 0, 0, 0])
    about_z = np.array([np.cos(0.25), 0, 0, np.sin(0.25)])  # 0.5 rad about z
    np.testing.assert_allclose(rotation_error(about_z, identity), [0, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(rotation_error(-about_z, identity), [0, 0, 0.5], atol=1e-12)
    np.testing.assert_allclose(rotation_error(identity, identity), 0.0, atol=1e-12)


def test_bad_targets_are_refused(ik: DampedLeastSquaresIK) -> None:
    with pytest.raises(ValueError, match="3 finite numbers"):
        ik.solve((np.nan, 0.0, 0.3), np.array(HOME_RAD))
    with pytest.raises(ValueError, match="non-zero quaternion"):
        ik.solve((0.5, 0.0, 0.3), np.array(HOME_RAD), orientation_wxyz=(0, 0, 0, 0))
