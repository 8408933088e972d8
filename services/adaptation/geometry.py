"""Segment-to-obstacle distances with analytic gradients (thesis eq. 3.2-3.3).

Notation (thesis section 3.2.1): the robot trajectory is discretised into points
``y_t = phi_t w`` (task space, metres); consecutive points form segments
``(y_{t-1}, y_t)``; ``o`` is an obstacle point (a predicted human particle).

Eq. 3.2 writes ``d_min = |v1 x v2| / |v1|`` with ``v1 = y_t - y_{t-1}``,
``v2 = y_{t-1} - o``: the distance to the *infinite line* through the segment. That
underestimates nothing but overestimates the risk of obstacles beyond the segment ends and
is undefined for a zero-length segment (the robot at rest). We use the distance to the
*closed segment* (the closest point ``p = y_{t-1} + s v1`` with ``s`` clamped to [0, 1]),
which equals eq. 3.2 whenever the foot of the perpendicular lies on the segment, and is the
point distance otherwise (thesis fig. 3.2 b).

Gradient (envelope theorem: ``s`` minimises ``|y_{t-1} + s v1 - o|``, so its variation does
not enter the first-order change, clamped or not)::

    n = (p - o) / |p - o|
    d d / d y_{t-1} = (1 - s) n,      d d / d y_t = s n

This is continuous in the segment end points everywhere except where ``d = 0``.

Eq. 3.3 takes the minimum over the obstacles ``O_t`` of a step. The plain minimum is not
differentiable where the closest obstacle changes, which makes SQP solvers zig-zag; we
offer the smooth soft-minimum ``-tau log sum exp(-d / tau)`` as well. It is a lower bound
of the minimum (by at most ``tau log |O_t|``), so a constraint on it is conservative.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = [
    "TranslatedPairs",
    "closest_points",
    "segment_distance_values",
    "segment_distances",
    "soft_min",
]

FloatArray = npt.NDArray[np.float64]

_TINY_M2 = 1e-18  # squared length under which a segment is a point


def segment_distances(
    starts_m: FloatArray, ends_m: FloatArray, obstacles_m: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Distance from every obstacle of a segment to that segment, with its gradient data.

    Args:
        starts_m: segment starts ``y_{t-1}``, shape (S, 3).
        ends_m: segment ends ``y_t``, shape (S, 3).
        obstacles_m: obstacles per segment ``O_t``, shape (S, P, 3).

    Returns:
        ``(d, s, n)``: distances shape (S, P); the clamped closest-point parameter ``s``
        shape (S, P); the unit vector ``n`` from the obstacle to the closest point shape
        (S, P, 3) (zero where ``d = 0``). ``dd/dy_{t-1} = (1 - s) n``, ``dd/dy_t = s n``.
    """
    d, s, (dx, dy, dz) = closest_points(starts_m, ends_m, obstacles_m)
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.where(d > 0.0, 1.0 / d, 0.0)
    n = np.stack((dx * inv, dy * inv, dz * inv), axis=-1)
    return d, s, n


def closest_points(
    starts_m: FloatArray, ends_m: FloatArray, obstacles_m: FloatArray
) -> tuple[FloatArray, FloatArray, tuple[FloatArray, FloatArray, FloatArray]]:
    """Distances, clamped parameters and the components of ``p - o``, each (..., S, P).

    Per-axis arithmetic on (..., S, P) planes: reductions over a length-3 axis are several
    times slower in numpy than three plain element-wise products.
    """
    v = ends_m - starts_m  # (..., S, 3)
    vx, vy, vz = (v[..., k, None] for k in range(3))  # (..., S, 1)
    rx = obstacles_m[..., 0] - starts_m[..., 0, None]  # (..., S, P): o - y_{t-1}
    ry = obstacles_m[..., 1] - starts_m[..., 1, None]
    rz = obstacles_m[..., 2] - starts_m[..., 2, None]
    length2 = vx * vx + vy * vy + vz * vz
    point = length2 <= _TINY_M2
    s = np.clip((rx * vx + ry * vy + rz * vz) / np.where(point, 1.0, length2), 0.0, 1.0)
    s = np.where(point, 0.0, s)
    dx, dy, dz = s * vx - rx, s * vy - ry, s * vz - rz
    d: FloatArray = np.sqrt(dx * dx + dy * dy + dz * dz)
    return d, s, (dx, dy, dz)


def segment_distance_values(
    starts_m: FloatArray, ends_m: FloatArray, obstacles_m: FloatArray
) -> FloatArray:
    """Distances only (no gradient data), batched over candidate trajectories.

    Args:
        starts_m: segment starts, shape (B, S, 3) (or (S, 3)).
        ends_m: segment ends, same shape.
        obstacles_m: obstacles per segment, shape (S, P, 3), shared by the batch.

    Returns:
        Distances shape (B, S, P) (or (S, P)) -- the same numbers as
        :func:`segment_distances`, at about half the cost (line searches, warm starts).
    """
    return closest_points(starts_m, ends_m, obstacles_m)[0]


def soft_min(d: FloatArray, tau: float) -> tuple[FloatArray, FloatArray]:
    """Row-wise soft minimum ``-tau log sum_p exp(-d_p / tau)`` and its weights.

    Args:
        d: distances, shape (S, P).
        tau: temperature in metres (> 0); ``tau -> 0`` gives the hard minimum of eq. 3.3.

    Returns:
        ``(m, weights)``: soft minima shape (S,) (``m <= min_p d``) and ``dm/dd`` shape
        (S, P) (non-negative, rows sum to 1).
    """
    if tau <= 0.0:
        raise ValueError(f"soft-min temperature must be > 0, got {tau}")
    hard = d.min(axis=1)
    z = np.exp(-(d - hard[:, None]) / tau)  # shifted so the largest term is 1
    total = z.sum(axis=1)
    m = hard - tau * np.log(total)
    return m, z / total[:, None]


class TranslatedPairs:
    """Capsule-axis pairs of which one side only translates: the fast path of eq. 3.1.

    Pair ``j`` of segment ``t`` joins the robot's link axis ``(y_t + o^a_{t,j}, y_t +
    o^b_{t,j})`` -- a capsule that moves with the TCP ``y_t`` as a whole (``rigid_pairs``
    in :mod:`.spatial`) -- and a fixed human axis ``(h^a_{t,j}, h^b_{t,j})``. In the
    closest-point solution of two segments (Ericson, Real-Time Collision Detection,
    5.1.9; :func:`kobo.common.bodies.segment_distances`) only the dot products with
    ``r = y_t + o^a - h^a`` depend on ``y_t``, and those are affine in ``y_t``. Everything
    else (directions, their products, the denominator, the degenerate cases) is computed
    once per replan here, so each of the solver's evaluations is a few dozen element-wise
    operations on (S, J) planes -- the same numbers as ``segment_distances`` (tested), at a
    fraction of the cost.

    Shapes: offsets and human ends (S, J, 3); ``y`` (..., S, 3); outputs (..., S, J).
    """

    def __init__(
        self,
        robot_starts_m: FloatArray,
        robot_ends_m: FloatArray,
        human_starts_m: FloatArray,
        human_ends_m: FloatArray,
    ) -> None:
        S, J = robot_starts_m.shape[:2]
        self.shape = (S, J)
        # Flat, axis-first layout: per component one contiguous (S J,) plane, so that every
        # operation of closest() is a plain element-wise one (numpy's broadcasting setup costs
        # several times the arithmetic at these sizes).
        n = S * J
        d1 = (robot_ends_m - robot_starts_m).reshape(n, 3).T.copy()  # robot axis direction
        d2 = (human_ends_m - human_starts_m).reshape(n, 3).T.copy()  # human axis direction
        r0 = (robot_starts_m - human_starts_m).reshape(n, 3).T.copy()  # r at y = 0
        self._seg = np.repeat(np.arange(S), J)  # the segment of each pair
        a = d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]
        e = d2[0] * d2[0] + d2[1] * d2[1] + d2[2] * d2[2]
        b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
        self._d1, self._d2, self._r0 = d1, d2, r0
        # c = d1 . r and f = d2 . r are affine in y: c0 + d1 . y, f0 + d2 . y.
        self._c0 = d1[0] * r0[0] + d1[1] * r0[1] + d1[2] * r0[2]
        self._f0 = d2[0] * r0[0] + d2[1] * r0[1] + d2[2] * r0[2]
        a_pt = a <= _TINY_M2
        e_pt = e <= _TINY_M2
        self._a_pt, self._e_pt = a_pt, e_pt
        self._degenerate = bool(np.any(a_pt) or np.any(e_pt))
        self._inv_a = 1.0 / np.where(a_pt, 1.0, a)
        self._inv_e = 1.0 / np.where(e_pt, 1.0, e)
        denom = a * e - b * b
        parallel = denom <= 1e-12 * np.maximum(a * e, _TINY_M2)
        # 0 for parallel axes: their unclamped s is 0 (Ericson's choice)
        inv_denom = np.where(parallel, 0.0, 1.0 / np.where(parallel, 1.0, denom))
        self._b = b
        # s (unclamped) = (b f - e c) / denom = sb f - se c
        self._sb, self._se = b * inv_denom, e * inv_denom
        self._b_inv_e, self._f_inv_e = b * self._inv_e, self._inv_e
        self._zero, self._one = np.zeros(n), np.ones(n)

    def closest(self, y: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Axis distances (..., S, J), the robot-side parameter ``s`` and ``diff`` (3, ..., S, J).

        ``diff`` points from the human axis' closest point to the robot's; for the robot
        moving with ``y_t``, ``d dist / d y_t = diff / dist`` (envelope theorem).
        """
        # y of each pair's segment, axis first: (3, ..., S J). At these sizes (a few hundred
        # pairs) every numpy call costs about a microsecond whatever it does: the arithmetic
        # below is written for few calls (in place, no Python-float operands, no stack).
        yt = y.T if y.ndim == 2 else np.moveaxis(y, -1, 0)
        yp = np.take(yt, self._seg, axis=-1)
        yx, yy, yz = yp[0], yp[1], yp[2]
        d1, d2 = self._d1, self._d2
        c = d1[0] * yx
        c += d1[1] * yy
        c += d1[2] * yz
        c += self._c0
        f = d2[0] * yx
        f += d2[1] * yy
        f += d2[2] * yz
        f += self._f0
        zero, one = self._zero, self._one
        s = self._sb * f
        s -= self._se * c
        np.maximum(s, zero, out=s)
        np.minimum(s, one, out=s)
        t = self._b_inv_e * s
        t += self._f_inv_e * f
        # t outside [0, 1]: clamp it and recompute s for the clamped t (Ericson 5.1.9).
        tc = np.minimum(np.maximum(t, zero), one)
        s_out = self._b * tc
        s_out -= c
        s_out *= self._inv_a
        np.maximum(s_out, zero, out=s_out)
        np.minimum(s_out, one, out=s_out)
        s = np.where(t != tc, s_out, s)
        t = tc
        if self._degenerate:
            e_pt, a_pt, inv_a = self._e_pt, self._a_pt, self._inv_a
            s = np.where(e_pt, np.clip(-c * inv_a, 0.0, 1.0), s)
            t = np.where(e_pt, 0.0, t)
            t = np.where(a_pt, np.clip(f * self._inv_e, 0.0, 1.0), t)
            s = np.where(a_pt, 0.0, s)
            t = np.where(a_pt & e_pt, 0.0, t)
        if y.ndim == 2:
            r0, d1, d2 = self._r0, self._d1, self._d2
        else:  # (3, 1, ..., n) against the batch axes
            lead1 = (3,) + (1,) * (y.ndim - 2) + (self._seg.size,)
            r0, d1, d2 = self._r0.reshape(lead1), self._d1.reshape(lead1), self._d2.reshape(lead1)
        diff = yp + r0
        diff += s * d1
        diff -= t * d2
        squared = diff * diff
        d: FloatArray = np.sqrt(squared[0] + squared[1] + squared[2])
        lead = y.shape[:-2] + self.shape
        return d.reshape(lead), s.reshape(lead), diff.reshape((3, *lead))
