"""A forward model of the Panda's last links along a task-space ProMP (issue 10, item 2).

The adaptation deforms the TCP path ``y(z; w)`` (eq. 3.1); the person can be hit by the
forearm, the wrist or the gripper as well. This module gives, for every phase ``z``, a few
spheres that cover the last links (link5 to the fingers) as *offsets from the TCP*:

    point_k(z; w) = y(z; w) + o_k(z),     radius rho_k

Model: the joint positions ``q(z)`` come from inverse kinematics of the ProMP's *mean* path
(position-only damped least squares from the rest pose, as the simulator follows task-space
plans; :func:`kobo.common.bodies.follow_path`), the offsets ``o_k(z)`` from forward
kinematics on the MJCF capsules. The offsets do not depend on ``w``: a deformed path moves
the covering spheres with the TCP. That is what keeps the constraint Jacobians analytic and
cheap (``d point_k / d w = d y / d w``).

Error of the model: a deformation of ``delta`` metres changes the IK solution, so the real
links differ from the model's by a fraction of ``delta`` (the wrist rotates a little);
``kobo bench sharedspace`` measures it on every replan as ``link_model_error_m`` (distance of
each model sphere centre to the same body point of the real robot's configuration; p95 and
max are reported), and the radii carry ``model_margin_m`` for it.

Cover: dense points along the capsules of :data:`~kobo.common.bodies.LAST_LINKS` (spacing
3 cm, each a sphere of its capsule's radius plus half the spacing) are grouped around ``K``
centres chosen by farthest-point sampling at the middle of the motion; each centre is itself
a body point, and its radius at each grid phase is the largest ``|p_i - c| + r_i`` over its
group, so the ``K`` spheres cover the links at every grid phase (between grid phases the
larger radius of the two neighbours is used).

Shapes: ``phases`` (G,), ``offsets_m`` (G, K, 3), ``radii_m`` (G, K), ``dq_dz`` (G, 7)
(joint velocity per unit phase, for stopping times).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.common.bodies import PandaBodies, follow_path
from kobo.common.panda.limits import HOME_RAD
from kobo.common.promp.task import TaskProMP

__all__ = ["LinkModel", "link_model", "tcp_only"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class LinkModel:
    """Covering spheres of the last links as offsets from the TCP, per phase (see module)."""

    phases: FloatArray
    offsets_m: FloatArray
    radii_m: FloatArray
    dq_dz: FloatArray
    q_rad: FloatArray | None = None  # (G, 7) the model's joint positions
    # (K,) which of the dense body points (PandaBodies(spacing_m=0.03).points) the spheres
    # are centred on, to compare the model with a real configuration
    centres: npt.NDArray[np.int64] | None = None

    @property
    def n_points(self) -> int:
        return int(self.radii_m.shape[-1])

    def offsets(self, z: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Offsets (T, K, 3) and radii (T, K) at phases ``z`` (T,), linearly interpolated."""
        zz = np.clip(np.asarray(z, dtype=np.float64).reshape(-1), 0.0, 1.0)
        if self.phases.shape[0] == 1:
            k = self.n_points
            return (
                np.broadcast_to(self.offsets_m, (zz.size, k, 3)).copy(),
                np.broadcast_to(self.radii_m, (zz.size, k)).copy(),
            )
        idx = np.clip(np.searchsorted(self.phases, zz) - 1, 0, self.phases.size - 2)
        z0, z1 = self.phases[idx], self.phases[idx + 1]
        f = ((zz - z0) / np.maximum(z1 - z0, 1e-12))[:, None]
        offsets: FloatArray = (1.0 - f[:, :, None]) * self.offsets_m[idx] + f[
            :, :, None
        ] * self.offsets_m[idx + 1]
        radii: FloatArray = np.maximum(self.radii_m[idx], self.radii_m[idx + 1])
        return offsets, radii

    def joint_speed_per_phase(self, z: float) -> FloatArray:
        """``|dq/dz|`` (7,) at phase ``z`` (rad per unit phase)."""
        out: FloatArray = np.abs(
            np.array([np.interp(z, self.phases, self.dq_dz[:, j]) for j in range(7)])
        )
        return out


def tcp_only() -> LinkModel:
    """The thesis' model: the robot is its TCP (one point, radius 0)."""
    return LinkModel(
        phases=np.zeros(1), offsets_m=np.zeros((1, 1, 3)), radii_m=np.zeros((1, 1)),
        dq_dz=np.zeros((1, 7)),
    )  # fmt: skip


def _farthest_points(points: FloatArray, k: int) -> npt.NDArray[np.int64]:
    """Indices of ``k`` points chosen by farthest-point sampling (first: the last point)."""
    chosen = [points.shape[0] - 1]  # the finger tips: the part that reaches into boxes
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    while len(chosen) < min(k, points.shape[0]):
        nxt = int(np.argmax(dist))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(points - points[nxt], axis=1))
    return np.array(chosen, dtype=np.int64)


def link_model(
    promp: TaskProMP,
    *,
    n_points: int = 6,
    grid_points: int = 40,
    model_margin_m: float = 0.01,
    q0_rad: npt.ArrayLike = HOME_RAD,
    bodies: PandaBodies | None = None,
) -> LinkModel:
    """The forward model of ``promp``'s mean motion (see the module docstring)."""
    if n_points < 1 or grid_points < 2:
        raise ValueError("need n_points >= 1 and grid_points >= 2")
    dense = bodies or PandaBodies(spacing_m=0.03)
    phases = np.linspace(0.0, 1.0, grid_points)
    q = follow_path(dense, promp.positions(phases), q0_rad)
    pts, tcp = [], []
    for qg in q:
        p = dense.points(qg)
        pts.append(p.positions_m)
        tcp.append(dense.tcp())
    points = np.stack(pts)  # (G, N, 3)
    tcps = np.stack(tcp)  # (G, 3)
    radii = dense.points(q[0]).radii_m  # (N,), the same at every q
    mid = grid_points // 2
    centres = _farthest_points(points[mid], n_points)
    group = np.argmin(
        np.linalg.norm(points[mid][:, None, :] - points[mid][centres][None, :, :], axis=2), axis=1
    )
    cover = np.zeros((grid_points, centres.size))
    for c in range(centres.size):
        members = np.flatnonzero(group == c)
        gap = np.linalg.norm(points[:, members, :] - points[:, centres[c], None, :], axis=2)
        cover[:, c] = np.max(gap + radii[members][None, :], axis=1)
    offsets = points[:, centres, :] - tcps[:, None, :]
    dq_dz = np.gradient(q, phases, axis=0)
    return LinkModel(phases, offsets, cover + model_margin_m, dq_dz, q, centres)
