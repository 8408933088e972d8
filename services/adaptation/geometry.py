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

__all__ = ["closest_points", "segment_distance_values", "segment_distances", "soft_min"]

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
