"""Body geometry of the shared workspace: capsules of the person and the Panda, and clearance.

One pure module (no transport) used by the adaptation service, the benchmark harness and the
bridge, so that "how far apart are robot and person" means the same everywhere (issue 10).

Notation (metres, robot base frame of :mod:`kobo.common.panda`, z up):

- A *capsule* is the set of points within radius ``r`` of the segment ``a -> b``. A body set
  is :class:`Capsules`: ``starts`` (N, 3), ``ends`` (N, 3), ``radii`` (N,), ``names`` (N,).
- The *clearance* of two capsules is ``|c_A - c_B| - r_A - r_B`` with ``c_A``, ``c_B`` the
  closest points of the two axes (:func:`segment_distances`); negative when they overlap.
  The clearance of two sets is the minimum over all pairs (:func:`clearance`).
- Gradient (envelope theorem: ``s``, ``t`` minimise the axis distance, so their variation
  does not enter the first-order change): with ``n = (c_A - c_B) / |c_A - c_B|``,
  ``d clearance / d a_A = (1 - s) n`` and ``d clearance / d b_A = s n``; the adaptation's
  constraint Jacobians are built from this (``services/adaptation``).

The person (:class:`ArmModel`): upper arm (shoulder -> elbow), forearm (elbow -> wrist) and
hand (wrist -> a point ``hand_m`` further along the forearm), three capsules. The shoulder is
fixed per seated or standing person; the elbow comes from a two-link arm given shoulder and
wrist (:meth:`ArmModel.elbow`): the elbow lies on the circle of points ``upper_arm_m`` from
the shoulder and ``forearm_m`` from the wrist, at the point nearest to a preferred direction
(down and out, how a seated person's elbow hangs). A wrist out of reach makes the arm
straight and the shoulder follows the wrist (the person leans in). A stream that carries
elbow and shoulder markers is used as it is (:meth:`ArmModel.capsules`).

The robot (:class:`PandaBodies`): the capsule geoms of the packaged MJCF
(``common/panda/panda.xml``), posed by MuJoCo forward kinematics -- the same geometry the
simulator collides with. :meth:`PandaBodies.points` samples points along the last links and
the gripper (spheres that cover those capsules), which the adaptation constrains.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = [
    "LAST_LINKS",
    "ArmModel",
    "BodyPoints",
    "Capsules",
    "Clearance",
    "PandaBodies",
    "clearance",
    "follow_path",
    "pairwise_clearance",
    "segment_distances",
    "vector_lengths",
]

FloatArray = npt.NDArray[np.float64]

_TINY_M2 = 1e-18  # squared length under which a segment is a point


def vector_lengths(x: FloatArray, keepdims: bool = False) -> FloatArray:
    """``np.linalg.norm(x, axis=-1, keepdims=keepdims)``, the same numbers (its own formula
    for vectors) without its argument handling, a third of its cost on small arrays."""
    squared = x * x
    summed = (
        np.add.reduce(squared, axis=-1, keepdims=True)
        if keepdims
        else np.add.reduce(squared, axis=-1)
    )
    out: FloatArray = np.sqrt(summed)
    return out


@dataclass(frozen=True, eq=False)
class Capsules:
    """A set of capsules: ``starts`` (N, 3), ``ends`` (N, 3), ``radii`` (N,), ``names`` (N,)."""

    starts: FloatArray
    ends: FloatArray
    radii: FloatArray
    names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        n = self.starts.shape[0]
        if self.starts.shape != (n, 3) or self.ends.shape != (n, 3):
            raise ValueError(f"capsule ends must have shape (N, 3): {self.starts.shape}")
        if self.radii.shape != (n,) or np.any(self.radii < 0.0):
            raise ValueError("capsule radii must have shape (N,) and be >= 0")
        if self.names and len(self.names) != n:
            raise ValueError("one name per capsule")

    def __len__(self) -> int:
        return int(self.starts.shape[0])

    @staticmethod
    def concat(parts: list[Capsules]) -> Capsules:
        names: tuple[str, ...] = ()
        if all(p.names for p in parts):
            names = tuple(n for p in parts for n in p.names)
        return Capsules(
            starts=np.concatenate([p.starts for p in parts]),
            ends=np.concatenate([p.ends for p in parts]),
            radii=np.concatenate([p.radii for p in parts]),
            names=names,
        )


def segment_distances(
    a0: FloatArray, a1: FloatArray, b0: FloatArray, b1: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Closest points of segments ``a0 -> a1`` and ``b0 -> b1``, broadcast over leading axes.

    Args:
        a0, a1, b0, b1: end points, shape (..., 3), mutually broadcastable.

    Returns:
        ``(d, s, t, diff)``: axis distances (...), the parameters ``s`` on A and ``t`` on B
        in [0, 1] (...), and ``diff = c_A - c_B`` (..., 3). Degenerate (point) segments
        and parallel pairs are handled (Ericson, Real-Time Collision Detection, 5.1.9).
    """
    # Ericson's steps with a numpy call count kept low (this runs 5-8 times per replan,
    # mostly on a handful of pairs, where each call's overhead is the cost): no np.clip
    # (its wrapper costs more than the arithmetic), shared subexpressions once, and the
    # degenerate and parallel cases only when present -- the same numbers (tested).
    d1 = a1 - a0
    d2 = b1 - b0
    r = a0 - b0
    a = np.einsum("...k,...k->...", d1, d1)
    e = np.einsum("...k,...k->...", d2, d2)
    f = np.einsum("...k,...k->...", d2, r)
    c = np.einsum("...k,...k->...", d1, r)
    b = np.einsum("...k,...k->...", d1, d2)
    a_pt = a <= _TINY_M2
    e_pt = e <= _TINY_M2
    any_a, any_e = bool(a_pt.any()), bool(e_pt.any())
    safe_a = np.where(a_pt, 1.0, a) if any_a else a
    safe_e = np.where(e_pt, 1.0, e) if any_e else e
    ae = a * e
    denom = ae - b * b
    parallel = denom <= 1e-12 * np.maximum(ae, _TINY_M2)
    num = b * f - c * e
    if parallel.any():
        s = np.where(parallel, 0.0, _unit(num / np.where(parallel, 1.0, denom)))
    else:
        s = _unit(num / denom)
    t = (b * s + f) / safe_e
    # t outside [0, 1]: clamp it and recompute s for the clamped t.
    s_at_0 = _unit(-c / safe_a)
    s = np.where(t < 0.0, s_at_0, s)
    s = np.where(t > 1.0, _unit((b - c) / safe_a), s)
    t = _unit(t)
    # Degenerate segments.
    if any_e:
        s = np.where(e_pt, s_at_0, s)
        t = np.where(e_pt, 0.0, t)
    if any_a:
        t = np.where(a_pt, _unit(f / safe_e), t)
        s = np.where(a_pt, 0.0, s)
        if any_e:
            both = a_pt & e_pt
            s = np.where(both, 0.0, s)
            t = np.where(both, 0.0, t)
    diff = (a0 + s[..., None] * d1) - (b0 + t[..., None] * d2)
    d: FloatArray = np.sqrt(np.einsum("...k,...k->...", diff, diff))
    return d, s, t, diff


def _unit(x: FloatArray) -> FloatArray:
    """``np.clip(x, 0, 1)`` (up to the sign of a zero) without its wrapper's overhead."""
    out: FloatArray = np.minimum(np.maximum(x, 0.0), 1.0)
    return out


def pairwise_clearance(a: Capsules, b: Capsules) -> FloatArray:
    """Clearance of every capsule of ``a`` to every capsule of ``b``, shape (len(a), len(b))."""
    d, _, _, _ = segment_distances(
        a.starts[:, None, :], a.ends[:, None, :], b.starts[None, :, :], b.ends[None, :, :]
    )
    out: FloatArray = d - a.radii[:, None] - b.radii[None, :]
    return out


@dataclass(frozen=True)
class Clearance:
    """The closest pair of two body sets.

    Attributes:
        distance_m: clearance (surface to surface; < 0: overlap).
        index_a, index_b: the capsules of the closest pair.
        point_a_m, point_b_m: the closest points of their axes, (3,) each.
        param_a: where on capsule ``index_a``'s axis the closest point lies, in [0, 1].
    """

    distance_m: float
    index_a: int
    index_b: int
    point_a_m: FloatArray
    point_b_m: FloatArray
    param_a: float

    @property
    def direction(self) -> FloatArray:
        """Unit vector from B's closest point to A's (zero when they coincide), (3,)."""
        diff = self.point_a_m - self.point_b_m
        norm = float(np.linalg.norm(diff))
        out: FloatArray = diff / norm if norm > 0.0 else np.zeros(3)
        return out


def clearance(a: Capsules, b: Capsules) -> Clearance:
    """The minimum clearance between the sets ``a`` and ``b`` (both non-empty)."""
    if len(a) == 0 or len(b) == 0:
        raise ValueError("clearance needs two non-empty capsule sets")
    d, s, t, _ = segment_distances(
        a.starts[:, None, :], a.ends[:, None, :], b.starts[None, :, :], b.ends[None, :, :]
    )
    gap = d - a.radii[:, None] - b.radii[None, :]
    i, j = np.unravel_index(int(np.argmin(gap)), gap.shape)
    sa, tb = float(s[i, j]), float(t[i, j])
    pa = a.starts[i] + sa * (a.ends[i] - a.starts[i])
    pb = b.starts[j] + tb * (b.ends[j] - b.starts[j])
    return Clearance(float(gap[i, j]), int(i), int(j), pa, pb, sa)


# --- the person ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class ArmModel:
    """A human arm of three capsules with a two-link elbow model (see the module docstring).

    Attributes:
        upper_arm_m, forearm_m: link lengths shoulder -> elbow -> wrist (adult averages).
        hand_m: capsule axis length of the hand beyond the wrist, along the forearm.
        upper_arm_radius_m, forearm_radius_m, hand_radius_m: capsule radii.
        elbow_hint: preferred direction of the elbow from the shoulder-wrist line, (3,)
            (down, and out to the person's side; for a right arm of a person facing -x,
            "out" is +y).
    """

    upper_arm_m: float = 0.30
    forearm_m: float = 0.27
    hand_m: float = 0.08
    upper_arm_radius_m: float = 0.05
    forearm_radius_m: float = 0.04
    hand_radius_m: float = 0.05
    elbow_hint: tuple[float, float, float] = (0.0, 1.0, -0.5)

    def __post_init__(self) -> None:
        if min(self.upper_arm_m, self.forearm_m) <= 0.0 or self.hand_m < 0.0:
            raise ValueError("arm link lengths must be positive")
        if min(self.upper_arm_radius_m, self.forearm_radius_m, self.hand_radius_m) < 0.0:
            raise ValueError("arm radii must be >= 0")

    def elbow(self, shoulder_m: npt.ArrayLike, wrist_m: npt.ArrayLike) -> FloatArray:
        """Elbow position(s) of the two-link arm, shape (..., 3) (broadcast of both inputs).

        Out of reach (``|wrist - shoulder| > upper + forearm``) the arm is straight: the
        elbow sits ``forearm_m`` from the wrist on the line to the shoulder.
        """
        shoulder = np.asarray(shoulder_m, dtype=np.float64)
        wrist = np.asarray(wrist_m, dtype=np.float64)
        shoulder, wrist = np.broadcast_arrays(shoulder, wrist)
        axis = wrist - shoulder
        return self._elbow(shoulder, wrist, axis, vector_lengths(axis, keepdims=True))

    def _elbow(
        self, shoulder: FloatArray, wrist: FloatArray, axis: FloatArray, dist: FloatArray
    ) -> FloatArray:
        """:meth:`elbow` given ``axis = wrist - shoulder`` (..., 3) and its length (..., 1)."""
        l1, l2 = self.upper_arm_m, self.forearm_m
        u = np.where(dist > 1e-9, axis / np.maximum(dist, 1e-9), np.array([0.0, 0.0, -1.0]))
        # Too close (folded arm): the wrist cannot be nearer than |l1 - l2|.
        dist_c = np.clip(dist, abs(l1 - l2) + 1e-6, l1 + l2)
        along = (l1 * l1 - l2 * l2 + dist_c * dist_c) / (2.0 * dist_c)
        height = np.sqrt(np.maximum(l1 * l1 - along * along, 0.0))
        hint = np.asarray(self.elbow_hint, dtype=np.float64)
        hint = hint / np.linalg.norm(hint)
        perp = hint - np.sum(hint * u, axis=-1, keepdims=True) * u
        norm = vector_lengths(perp, keepdims=True)
        if np.all(norm > 1e-6):  # the usual case: the same numbers without the fallback
            perp = perp / np.maximum(norm, 1e-9)
        else:
            # The hint along the arm (rare): any perpendicular will do.
            fallback = np.cross(u, np.array([1.0, 0.0, 0.0]))
            perp = np.where(norm > 1e-6, perp / np.maximum(norm, 1e-9), fallback)
        perp = perp / np.maximum(vector_lengths(perp, keepdims=True), 1e-9)
        elbow = shoulder + along * u + height * perp
        out_of_reach = dist > l1 + l2
        if not np.any(out_of_reach):
            out: FloatArray = elbow
            return out
        # Out of reach: straight arm ending at the wrist.
        straight = wrist - l2 * u
        out = np.where(out_of_reach, straight, elbow)
        return out

    def shoulder_for(self, shoulder_m: npt.ArrayLike, wrist_m: npt.ArrayLike) -> FloatArray:
        """The shoulder as the arm uses it: moved towards an out-of-reach wrist (leaning in)."""
        shoulder = np.asarray(shoulder_m, dtype=np.float64)
        wrist = np.asarray(wrist_m, dtype=np.float64)
        shoulder, wrist = np.broadcast_arrays(shoulder, wrist)
        reach = self.upper_arm_m + self.forearm_m
        axis = shoulder - wrist
        dist = vector_lengths(axis, keepdims=True)
        out: FloatArray = np.where(
            dist > reach, wrist + axis * (reach / np.maximum(dist, 1e-9)), shoulder
        )
        return out

    def segments(
        self,
        wrist_m: npt.ArrayLike,
        shoulder_m: npt.ArrayLike,
        elbow_m: npt.ArrayLike | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(shoulder, elbow, wrist, hand_tip)``, each (..., 3), for wrists (..., 3).

        ``elbow_m`` given (a marker): used as it is, and so is ``shoulder_m``; otherwise the
        elbow comes from the two-link model and the shoulder may lean in.
        """
        wrist = np.asarray(wrist_m, dtype=np.float64)
        if elbow_m is None:
            shoulder = self.shoulder_for(shoulder_m, wrist)
            elbow = self.elbow(shoulder, wrist)
        else:
            shoulder, elbow, wrist = np.broadcast_arrays(
                np.asarray(shoulder_m, dtype=np.float64),
                np.asarray(elbow_m, dtype=np.float64),
                wrist,
            )
        fore = wrist - elbow
        norm = np.maximum(vector_lengths(fore, keepdims=True), 1e-9)
        tip = wrist + self.hand_m * fore / norm
        return shoulder, elbow, wrist, tip

    @property
    def radii(self) -> FloatArray:
        """Radii of upper arm, forearm, hand, shape (3,)."""
        return np.array([self.upper_arm_radius_m, self.forearm_radius_m, self.hand_radius_m])

    def capsules(
        self,
        wrist_m: npt.ArrayLike,
        shoulder_m: npt.ArrayLike,
        elbow_m: npt.ArrayLike | None = None,
    ) -> Capsules:
        """The arm of one person: upper arm, forearm and hand (wrist (3,))."""
        shoulder, elbow, wrist, tip = self.segments(wrist_m, shoulder_m, elbow_m)
        return Capsules(
            starts=np.stack([shoulder, elbow, wrist]).reshape(3, 3),
            ends=np.stack([elbow, wrist, tip]).reshape(3, 3),
            radii=self.radii,
            names=("upper_arm", "forearm", "hand"),
        )

    def hand_capsules(
        self, wrists_m: FloatArray, shoulder_m: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Forearm and hand capsules around many predicted wrists (particles).

        Args:
            wrists_m: particles, shape (..., 3).
            shoulder_m: the person's shoulder, (3,).

        Returns:
            ``(starts, ends, radii)``: shapes (..., 2, 3), (..., 2, 3) and (2,) -- capsule
            0 is the forearm (elbow -> wrist), 1 the hand (wrist -> tip).
        """
        # segments(wrists_m, shoulder_m) fused, the same numbers (tested): the distance to
        # the shoulder once, no leaning where every wrist is within reach (the usual case),
        # and the outputs written in place (the person's capsules are built every replan).
        wrist = np.asarray(wrists_m, dtype=np.float64)
        fixed = np.asarray(shoulder_m, dtype=np.float64)
        reach = self.upper_arm_m + self.forearm_m
        back = fixed - wrist  # (..., 3): shoulder_for's axis
        wrist = np.broadcast_to(wrist, back.shape)
        dist = vector_lengths(back, keepdims=True)
        leaning = dist > reach
        if np.any(leaning):
            shoulder = np.where(leaning, wrist + back * (reach / np.maximum(dist, 1e-9)), fixed)
            axis = wrist - shoulder
            dist = vector_lengths(axis, keepdims=True)
        else:
            # wrist - shoulder is -(shoulder - wrist) exactly, and so is its length
            shoulder = np.broadcast_to(fixed, back.shape)
            axis = -back
        elbow = self._elbow(shoulder, wrist, axis, dist)
        fore = wrist - elbow
        norm = np.maximum(vector_lengths(fore, keepdims=True), 1e-9)
        starts = np.empty((*wrist.shape[:-1], 2, 3))
        ends = np.empty((*wrist.shape[:-1], 2, 3))
        starts[..., 0, :] = elbow
        starts[..., 1, :] = wrist
        ends[..., 0, :] = wrist
        ends[..., 1, :] = wrist + self.hand_m * fore / norm
        return starts, ends, np.array([self.forearm_radius_m, self.hand_radius_m])


# --- the robot ----------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class BodyPoints:
    """Points (spheres) along robot links: ``positions_m`` (K, 3), ``radii_m`` (K,), names."""

    positions_m: FloatArray
    radii_m: FloatArray
    names: tuple[str, ...]


# The links the adaptation constrains: the forearm (link5 on), the wrist and the gripper --
# the parts that sweep through the shared space at the height of a person's hand.
LAST_LINKS: tuple[str, ...] = ("link5", "link6", "link7", "hand")


@dataclass
class PandaBodies:
    """The Panda's capsule geoms posed by forward kinematics (private MjData; not thread-safe).

    ``capsules(q)`` gives every link capsule of the arm (not the table); ``points(q)``
    spheres along the ``links`` named (default :data:`LAST_LINKS`) that cover them, spaced
    at most ``spacing_m`` (a sphere of the capsule radius + half the spacing covers the
    capsule between two samples).
    """

    links: tuple[str, ...] = LAST_LINKS
    spacing_m: float = 0.06
    _model: object = field(init=False, repr=False)
    _data: object = field(init=False, repr=False)

    def __post_init__(self) -> None:
        import mujoco

        from kobo.common.panda.model import load_model

        model = load_model()
        self._model = model
        self._data = mujoco.MjData(model)
        capsule = int(mujoco.mjtGeom.mjGEOM_CAPSULE)
        ids, names = [], []
        for g in range(model.ngeom):
            body = model.geom_bodyid[g]
            if int(model.geom_type[g]) != capsule or body == 0:
                continue
            ids.append(g)
            body_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body)
            names.append(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or body_name)
        self._ids = np.array(ids, dtype=np.int64)
        self.names = tuple(names)
        self._half = np.array([model.geom_size[g][1] for g in ids])
        self._radius = np.array([model.geom_size[g][0] for g in ids])
        body_names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, model.geom_bodyid[g]) for g in ids
        ]
        self._on_last = np.array([b in self.links for b in body_names])
        # Samples per chosen capsule (ends included), and the radius that covers the gaps.
        self._samples = [
            max(int(np.ceil(2.0 * h / self.spacing_m)), 1) + 1 for h in self._half[self._on_last]
        ]
        self._tcp = int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp"))

    def _pose(self, q_rad: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        import mujoco

        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (7,):
            raise ValueError(f"q must have shape (7,), got {q.shape}")
        data = self._data
        data.qpos[:] = q  # type: ignore[attr-defined]
        mujoco.mj_kinematics(self._model, data)
        pos = np.array(data.geom_xpos[self._ids])  # type: ignore[attr-defined]
        axis = np.array(data.geom_xmat[self._ids]).reshape(-1, 3, 3)[:, :, 2]  # type: ignore[attr-defined]
        return pos, axis

    def capsules(self, q_rad: npt.ArrayLike) -> Capsules:
        """Every arm capsule at joint positions ``q`` (7,)."""
        pos, axis = self._pose(q_rad)
        half = self._half[:, None] * axis
        return Capsules(pos - half, pos + half, self._radius.copy(), self.names)

    def on_last_links(self, geom: str) -> bool:
        """The capsule ``geom`` belongs to one of ``links``."""
        return bool(self._on_last[self.names.index(geom)])

    def tcp(self) -> FloatArray:
        """The TCP of the last pose computed, (3,)."""
        return np.array(self._data.site_xpos[self._tcp])  # type: ignore[attr-defined]

    def points(self, q_rad: npt.ArrayLike) -> BodyPoints:
        """Spheres covering the capsules of ``links`` at ``q`` (see the class docstring)."""
        caps = self.capsules(q_rad)
        starts, ends = caps.starts[self._on_last], caps.ends[self._on_last]
        radii = caps.radii[self._on_last]
        names = [n for n, keep in zip(self.names, self._on_last, strict=True) if keep]
        out_p, out_r, out_n = [], [], []
        for a, b, r, n, k in zip(starts, ends, radii, names, self._samples, strict=True):
            f = np.linspace(0.0, 1.0, k)
            gap = float(np.linalg.norm(b - a)) / max(k - 1, 1)
            out_p.append(a + f[:, None] * (b - a))
            out_r.append(np.full(k, r + 0.5 * gap))
            out_n.extend([n] * k)
        return BodyPoints(np.concatenate(out_p), np.concatenate(out_r), tuple(out_n))


def follow_path(
    bodies: PandaBodies,
    path_m: FloatArray,
    q0_rad: npt.ArrayLike,
    *,
    iterations: int = 30,
    first_iterations: int = 200,
    damping: float = 0.05,
    tolerance_m: float = 1e-4,
    nullspace_gain: float = 0.05,
) -> FloatArray:
    """Joint positions (T, 7) that put the TCP on ``path_m`` (T, 3), warm-started in order.

    Position-only damped least squares with a null-space pull towards ``q0_rad`` (how the
    simulator's IK follows a task-space plan: the hand's orientation is free), inside the
    joint limits. Used to build forward models of the robot's links along a motion; not a
    controller.
    """
    import mujoco

    from kobo.common.panda.limits import PANDA_LIMITS

    model, data = bodies._model, bodies._data
    q_rest = np.asarray(q0_rad, dtype=np.float64).copy()
    q = q_rest.copy()
    lo, hi = PANDA_LIMITS.q_min, PANDA_LIMITS.q_max
    jac_p = np.zeros((3, 7))
    out = np.empty((path_m.shape[0], 7))
    for i, target in enumerate(path_m):
        for _ in range(first_iterations if i == 0 else iterations):
            data.qpos[:] = q  # type: ignore[attr-defined]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            err = target - np.array(data.site_xpos[bodies._tcp])  # type: ignore[attr-defined]
            if float(err @ err) < tolerance_m**2:
                break
            mujoco.mj_jacSite(model, data, jac_p, None, bodies._tcp)
            jjt = jac_p @ jac_p.T + damping**2 * np.eye(3)
            step = jac_p.T @ np.linalg.solve(jjt, err)
            pinv_j = jac_p.T @ np.linalg.solve(jac_p @ jac_p.T + 1e-9 * np.eye(3), jac_p)
            step = step + (np.eye(7) - pinv_j) @ (nullspace_gain * (q_rest - q))
            largest = float(np.max(np.abs(step)))
            if largest > 0.2:
                step *= 0.2 / largest
            q = np.clip(q + step, lo, hi)
        out[i] = q
    return out
