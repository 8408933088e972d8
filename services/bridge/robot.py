"""The Panda's link capsules posed by forward kinematics, as Rerun draws capsules (pure).

The packaged MJCF (:func:`kobo.common.panda.model.load_model`) models every link as capsule
geoms. MuJoCo compiles a capsule ``fromto`` into a centre ``geom_xpos`` (3,), a frame
``geom_xmat`` (3, 3) whose z axis runs along the capsule, a radius ``size[0]`` and a half
length ``size[1]``. Rerun's ``Capsules3D`` instead starts a capsule at its instance
translation and extends it ``length`` along the instance's +z, so for each geom::

    translation = xpos - half_length * z_axis,   length = 2 * half_length,
    quaternion  = xmat as (x, y, z, w)

Shapes: N capsule geoms of the robot (the world body's table and floor are left out);
``translations_m`` (N, 3), ``quaternions_xyzw`` (N, 4), ``lengths_m`` / ``radii_m`` (N,).

Not thread-safe (one private ``MjData``); the bridge uses it from its drain thread.
"""

from __future__ import annotations

import mujoco
import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from kobo.common.panda.limits import N_JOINTS
from kobo.common.panda.model import load_model

__all__ = ["RobotCapsules"]

FloatArray = npt.NDArray[np.float64]


class RobotCapsules:
    """Capsule geoms of the Panda and their world poses for a joint configuration."""

    def __init__(self) -> None:
        self._model = load_model()
        self._data = mujoco.MjData(self._model)
        model = self._model
        capsule = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        robot_capsules = [
            g for g in range(model.ngeom) if model.geom_type[g] == capsule and model.geom_bodyid[g]
        ]
        self._geoms = np.array(robot_capsules, dtype=np.int64)
        self.radii_m: FloatArray = model.geom_size[self._geoms, 0].copy()
        self._half_lengths_m: FloatArray = model.geom_size[self._geoms, 1].copy()
        self.lengths_m: FloatArray = 2.0 * self._half_lengths_m
        self.names: tuple[str, ...] = tuple(
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, int(g)) or f"geom{g}"
            for g in self._geoms
        )

    def __len__(self) -> int:
        return int(self._geoms.size)

    def pose(self, q_rad: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """``(translations_m (N, 3), quaternions_xyzw (N, 4))`` at joint positions ``q`` (7,).

        ValueError for a ``q`` of another shape or with non-finite entries.
        """
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise ValueError(f"joint positions must be {N_JOINTS} finite values, got {q.shape}")
        self._data.qpos[:] = q
        mujoco.mj_kinematics(self._model, self._data)
        centres = self._data.geom_xpos[self._geoms]
        frames = self._data.geom_xmat[self._geoms].reshape(-1, 3, 3)
        translations = centres - self._half_lengths_m[:, None] * frames[:, :, 2]
        quaternions = Rotation.from_matrix(frames).as_quat()  # scalar last, as Rerun wants
        return np.array(translations, dtype=np.float64), np.asarray(quaternions, dtype=np.float64)
