"""The MJCF against Franka's published modified-DH kinematics, and its collision setup."""

from __future__ import annotations

import mujoco
import numpy as np

from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS
from kobo.common.panda.model import Kinematics, load_model

# Franka docs (Craig convention): a_{i-1} [m], d_i [m], alpha_{i-1} [rad]
DH = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
]


def _rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def dh_tcp(q: np.ndarray) -> np.ndarray:
    t = np.eye(4)
    for (a, d, alpha), theta in zip(DH, q, strict=True):
        t = t @ _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(theta) @ _trans(0, 0, d)
    flange = t @ _trans(0, 0, 0.107)
    tcp: np.ndarray = flange @ _rot_z(-np.pi / 4) @ _trans(0, 0, 0.1034)
    return tcp


def test_tcp_matches_published_dh_kinematics_on_random_configurations() -> None:
    kin = Kinematics(load_model())
    rng = np.random.default_rng(3)
    for _ in range(50):
        q = rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max)
        expected = dh_tcp(q)
        pose = kin.pose(q)
        np.testing.assert_allclose(
            pose.position_m, expected[:3, 3], atol=1e-7
        )  # the MJCF quaternions carry 8 digits
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, pose.orientation_wxyz)
        np.testing.assert_allclose(
            mat.reshape(3, 3), expected[:3, :3], atol=1e-7
        )  # the MJCF quaternions carry 8 digits


def test_joint_ranges_are_frankas_limits() -> None:
    model = load_model()
    np.testing.assert_allclose(model.jnt_range[:, 0], PANDA_LIMITS.q_min)
    np.testing.assert_allclose(model.jnt_range[:, 1], PANDA_LIMITS.q_max)
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 1], PANDA_LIMITS.tau_max)
    assert np.all(model.body_gravcomp[2:] == 1.0)  # every moving body compensated


def test_home_and_zero_poses_have_no_contacts_and_adjacent_links_never_collide() -> None:
    model = load_model()
    data = mujoco.MjData(model)
    for q in (np.array(HOME_RAD), np.zeros(7)):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        assert data.ncon == 0
    rng = np.random.default_rng(0)
    for _ in range(300):
        data.qpos[:] = rng.uniform(PANDA_LIMITS.q_min, PANDA_LIMITS.q_max)
        mujoco.mj_forward(model, data)
        for contact in data.contact[: data.ncon]:
            b1 = model.geom_bodyid[contact.geom1]
            b2 = model.geom_bodyid[contact.geom2]
            assert model.body_parentid[b1] != b2 and model.body_parentid[b2] != b1
