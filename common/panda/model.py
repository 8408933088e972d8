"""Loading the Panda MJCF and forward kinematics on it.

The model ships as package data (``common/panda/panda.xml``). Joint order is ``joint1`` ...
``joint7`` (qpos indices 0..6); the end effector is the site ``tcp`` (Franka Hand TCP,
0.1034 m beyond the flange). Poses: position ``p`` (3,) [m] in the base frame, orientation
as a unit quaternion ``(w, x, y, z)`` (4,).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources

import mujoco
import numpy as np
import numpy.typing as npt

from kobo.common.panda.limits import N_JOINTS

__all__ = ["EE_SITE", "Kinematics", "Pose", "load_model"]

EE_SITE = "tcp"
FloatArray = npt.NDArray[np.float64]


def load_model(timestep_s: float = 0.001) -> mujoco.MjModel:
    """The packaged Panda model with the physics step set to ``timestep_s``."""
    xml = resources.files("kobo.common.panda").joinpath("panda.xml").read_text(encoding="utf-8")
    try:
        model = mujoco.MjModel.from_xml_string(xml)
    except ValueError as exc:  # mujoco reports XML/compile errors as ValueError
        raise RuntimeError(f"common/panda/panda.xml does not compile: {exc}") from exc
    if model.nq != N_JOINTS or model.nu != N_JOINTS:
        raise RuntimeError(f"panda.xml must have {N_JOINTS} joints and actuators")
    model.opt.timestep = timestep_s
    return model


@dataclass(frozen=True, slots=True)
class Pose:
    position_m: FloatArray  # (3,)
    orientation_wxyz: FloatArray  # (4,)


class Kinematics:
    """Forward kinematics and site Jacobians on a private MjData (never the physics one).

    Not thread-safe: one instance per thread.
    """

    def __init__(self, model: mujoco.MjModel, site: str = EE_SITE) -> None:
        self.model = model
        self.data = mujoco.MjData(model)
        self.site_id = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site))
        if self.site_id < 0:
            raise ValueError(f"site {site!r} not in the model")
        self._jac = np.zeros((6, model.nv))

    def _set(self, q_rad: npt.ArrayLike) -> None:
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (N_JOINTS,):
            raise ValueError(f"q must have shape ({N_JOINTS},), got {q.shape}")
        self.data.qpos[:] = q
        mujoco.mj_kinematics(self.model, self.data)
        # mj_jacSite needs the com-based quantities of mj_comPos as well.
        mujoco.mj_comPos(self.model, self.data)

    def pose(self, q_rad: npt.ArrayLike) -> Pose:
        """End-effector pose for joint positions ``q`` (7,)."""
        self._set(q_rad)
        return site_pose(self.data, self.site_id)

    def pose_and_jacobian(self, q_rad: npt.ArrayLike) -> tuple[Pose, FloatArray]:
        """Pose and the geometric Jacobian ``J`` (6, 7): rows 0-2 linear, 3-5 angular."""
        self._set(q_rad)
        # The row blocks of one C-contiguous (6, nv) array are contiguous, as mj_jacSite wants.
        mujoco.mj_jacSite(self.model, self.data, self._jac[:3], self._jac[3:], self.site_id)
        return site_pose(self.data, self.site_id), self._jac.copy()


def site_pose(data: mujoco.MjData, site_id: int) -> Pose:
    """Pose of a site from an MjData whose kinematics are current."""
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, data.site_xmat[site_id])
    return Pose(position_m=data.site_xpos[site_id].copy(), orientation_wxyz=quat)
