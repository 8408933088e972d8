"""A forward model of the Panda's last links along a task-space ProMP (issue 10, item 2).

The adaptation deforms the TCP path ``y(z; w)`` (eq. 3.1); the person can be hit by the
forearm, the wrist or the gripper as well. This module gives, for every phase ``z``, the
MJCF capsules of the last links (link5 to the fingers, :data:`kobo.common.bodies.LAST_LINKS`)
as *offsets from the TCP*:

    capsule_k(z; w) = (y(z; w) + a_k(z), y(z; w) + b_k(z)),     radius rho_k

Model: the joint positions ``q(z)`` come from inverse kinematics of the ProMP's *mean* path
(position-only damped least squares from the rest pose, as the simulator follows task-space
plans; :func:`kobo.common.bodies.follow_path`), the axis offsets ``a_k(z)``, ``b_k(z)`` from
forward kinematics on the MJCF. The offsets do not depend on ``w``: a deformed path moves
the link capsules with the TCP. That is what keeps the constraint Jacobians analytic and
cheap (``d capsule_k / d w = d y / d w``).

Error of the model: a deformation of ``delta`` metres changes the IK solution, so the real
links differ from the model's by a fraction of ``delta`` (the wrist rotates a little), and
the sim's IK carries its own posture history; ``kobo bench sharedspace`` measures it on every
replan as ``link_model_error_m_p95`` (largest distance of a model capsule end to the real
one), and the radii carry ``model_margin_m`` for it.

Shapes: ``phases`` (G,), ``starts_m`` / ``ends_m`` (G, K, 3), ``radii_m`` (K,), ``dq_dz``
(G, 7) (joint velocity per unit phase, for stopping times).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import numpy.typing as npt

from kobo.common.bodies import PandaBodies, follow_path
from kobo.common.panda.limits import HOME_RAD
from kobo.common.promp.task import TaskProMP

__all__ = ["LinkModel", "link_model", "tcp_only"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class LinkModel:
    """Link capsules as offsets from the TCP, per phase (see the module docstring)."""

    phases: FloatArray
    starts_m: FloatArray
    ends_m: FloatArray
    radii_m: FloatArray
    dq_dz: FloatArray
    q_rad: FloatArray | None = None  # (G, 7) the model's joint positions
    names: tuple[str, ...] = ()
    # which capsules of PandaBodies().capsules the model's are, to compare with a real robot
    indices: npt.NDArray[np.int64] | None = None

    @property
    def n_capsules(self) -> int:
        return int(self.radii_m.shape[0])

    def capsules(self, z: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Axis offsets ``(a, b)``, each (T, K, 3), at phases ``z`` (T,), interpolated."""
        # np.minimum/maximum, not np.clip: its wrapper costs more than the interpolation
        zz = np.minimum(np.maximum(np.asarray(z, dtype=np.float64).reshape(-1), 0.0), 1.0)
        k = self.n_capsules
        if self.phases.shape[0] == 1:
            return (
                np.broadcast_to(self.starts_m[0], (zz.size, k, 3)).copy(),
                np.broadcast_to(self.ends_m[0], (zz.size, k, 3)).copy(),
            )
        idx = np.minimum(np.maximum(np.searchsorted(self.phases, zz) - 1, 0), self.phases.size - 2)
        z0, z1 = self.phases[idx], self.phases[idx + 1]
        f = ((zz - z0) / np.maximum(z1 - z0, 1e-12))[:, None, None]
        a: FloatArray = (1.0 - f) * self.starts_m[idx] + f * self.starts_m[idx + 1]
        b: FloatArray = (1.0 - f) * self.ends_m[idx] + f * self.ends_m[idx + 1]
        return a, b

    def observed_offsets(self, q_rad: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Axis offsets ``(a, b)`` (K, 3) of the *real* robot at joints ``q_rad`` (7,).

        The same capsules as the model's, from the robot's actual posture relative to its
        actual TCP: the sim's (and a real Panda's) position-only IK carries its posture
        history, so after stops and retreats the arm is not where IK of the mean path puts
        it (measured: up to 17 cm on the last links, ``runs/`` in issue 10's branch).
        """
        if self.indices is None:
            return self.starts_m[0].copy(), self.ends_m[0].copy()
        robot = _shared_bodies()
        caps = robot.capsules(q_rad)
        tcp = robot.tcp()
        return caps.starts[self.indices] - tcp, caps.ends[self.indices] - tcp

    def joint_speed_per_phase(self, z: float) -> FloatArray:
        """``|dq/dz|`` (7,) at phase ``z`` (rad per unit phase)."""
        out: FloatArray = np.abs(
            np.array([np.interp(z, self.phases, self.dq_dz[:, j]) for j in range(7)])
        )
        return out


@cache
def _shared_bodies() -> PandaBodies:
    """One MJCF model for the observed postures (loading it costs about 0.4 s)."""
    return PandaBodies()


def tcp_only() -> LinkModel:
    """The thesis' model: the robot is its TCP (one point, radius 0)."""
    return LinkModel(
        phases=np.zeros(1), starts_m=np.zeros((1, 1, 3)), ends_m=np.zeros((1, 1, 3)),
        radii_m=np.zeros(1), dq_dz=np.zeros((1, 7)),
    )  # fmt: skip


def link_model(
    promp: TaskProMP,
    *,
    grid_points: int = 40,
    model_margin_m: float = 0.01,
    q0_rad: npt.ArrayLike = HOME_RAD,
    bodies: PandaBodies | None = None,
) -> LinkModel:
    """The forward model of ``promp``'s mean motion (see the module docstring)."""
    if grid_points < 2:
        raise ValueError("need grid_points >= 2")
    robot = bodies or PandaBodies()
    phases = np.linspace(0.0, 1.0, grid_points)
    q = follow_path(robot, promp.positions(phases), q0_rad)
    keep = np.array([robot.on_last_links(name) for name in robot.names])
    indices = np.flatnonzero(keep)
    starts, ends = [], []
    for qg in q:
        caps = robot.capsules(qg)
        tcp = robot.tcp()
        starts.append(caps.starts[indices] - tcp)
        ends.append(caps.ends[indices] - tcp)
    radii = robot.capsules(q[0]).radii[indices] + model_margin_m
    dq_dz = np.gradient(q, phases, axis=0)
    names = tuple(robot.names[i] for i in indices)
    return LinkModel(phases, np.stack(starts), np.stack(ends), radii, dq_dz, q, names, indices)
