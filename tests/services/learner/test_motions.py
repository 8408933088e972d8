"""One sim command per task action."""

from __future__ import annotations

import numpy as np

from kobo.common import messages as m
from kobo.services.learner.motions import PLACES_M, POUR_RAD, motion_for, place_of
from kobo.services.learner.tasks import kitchen as k
from kobo.services.learner.tasks import sorting as so

HOME_Q = (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785)


def test_go_to_is_a_task_target_at_the_place() -> None:
    cmd = motion_for("sorting", "GO-TO-BOX2", so.state(so.EMPTY, so.HOME), None, 7)
    assert isinstance(cmd, m.TaskTarget) and cmd.command_id == 7
    assert cmd.position_m == PLACES_M["box2"]


def test_grasp_dips_at_the_arm_place_and_returns() -> None:
    s = k.encode(k.SHELF, (k.ON_SHELF, k.NEAR_BOWL, k.ON_SHELF), (0, 0, 0))
    assert place_of("kitchen", s) == "shelf"
    cmd = motion_for("kitchen", "GRASP-SUGAR", s, None, 3)
    assert isinstance(cmd, m.TaskTrajectory)
    path = cmd.positions_m.to_numpy()
    assert path.shape == (3, 3) and np.allclose(path[0], PLACES_M["shelf"])
    assert np.allclose(path[2], path[0]) and path[1, 2] < path[0, 2]
    assert np.all(np.diff(cmd.times_s.to_numpy()) > 0)


def test_pour_turns_the_wrist_from_the_current_configuration() -> None:
    s = k.encode(k.BOWL, (k.IN_ARM, k.ON_SHELF, k.NEAR_BOWL), (0, 0, 0))
    assert motion_for("kitchen", "POUR", s, None, 1) is None  # needs the joint state
    cmd = motion_for("kitchen", "POUR", s, HOME_Q, 2)
    assert isinstance(cmd, m.JointTrajectory)
    q = cmd.positions_rad.to_numpy()
    assert np.allclose(q[0], HOME_Q) and np.allclose(q[2], HOME_Q)
    assert np.allclose(q[1] - q[0], [0, 0, 0, 0, 0, 0, POUR_RAD])
    near_limit = (*HOME_Q[:6], 2.5)
    cmd = motion_for("kitchen", "POUR", s, near_limit, 3)
    assert isinstance(cmd, m.JointTrajectory)
    assert cmd.positions_rad.to_numpy()[1, 6] == 2.5 - POUR_RAD  # turns the other way
