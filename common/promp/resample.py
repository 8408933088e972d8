"""Equidistant spatial re-sampling (thesis 2.3.1) and arc-length progress.

Re-sampling a path ``(T, D)`` at ``n`` points equally spaced in arc length decouples the
representation from the demonstrator's speed; its phase is then the arc-length fraction.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.ndimage import uniform_filter1d

__all__ = [
    "GrowingArclength",
    "arclength",
    "arclength_progress",
    "moving_mean",
    "resample_equidistant",
]

Array = npt.NDArray[np.float64]


def arclength_progress(
    path: npt.ArrayLike, min_step: float = 0.0, *, within_step: bool = False
) -> Array:
    """Cumulative arc length of ``path`` ``(T, D)`` divided by its total, shape ``(T,)``.

    With ``min_step > 0`` the arc length is that of the polyline through the samples that
    are at least ``min_step`` away from the previously kept one (a dead band): marker
    jitter while the hand rests would otherwise add spurious length (1 cm noise at 150 Hz
    adds ~0.4 m per second of rest). A path that does not move gets ``linspace(0, 1, T)``.
    ``within_step``: see :func:`arclength`.
    """
    cum = arclength(path, min_step, within_step=within_step)
    total = cum[-1]
    if not total > 0.0:
        return np.linspace(0.0, 1.0, cum.size)
    out: Array = cum / total
    return out


def moving_mean(path: npt.ArrayLike, times_s: npt.ArrayLike, window_s: float) -> Array:
    """``path`` ``(T, D)`` averaged over a centred window of about ``window_s`` seconds
    (an odd number of samples at the mean sample rate of ``times_s`` ``(T,)``, the end
    samples repeated beyond the ends); the path itself when the window is under 3 samples."""
    p = np.asarray(path, dtype=np.float64)
    t = np.asarray(times_s, dtype=np.float64)
    if t.size < 3 or not window_s > 0.0:
        return p
    dt = float(t[-1] - t[0]) / (t.size - 1)
    n = round(window_s / dt) | 1 if dt > 0.0 else 1
    if n < 3:
        return p
    out: Array = uniform_filter1d(p, n, axis=0, mode="nearest")
    return out


def arclength(path: npt.ArrayLike, min_step: float = 0.0, *, within_step: bool = False) -> Array:
    """Cumulative (dead-banded) arc length of ``path`` ``(T, D)``, shape ``(T,)``, from 0
    (see :func:`arclength_progress`).

    ``within_step``: also count, between the dead band's steps, how far the path has got
    from the last kept sample (its running maximum, so the length never decreases). The
    dead-banded length rises in steps of at least ``min_step``, and the time at which it
    passes a level then depends on where the steps happen to fall: one more resting sample
    before a motion moves them. Within the step the length follows the motion, and the
    path's last stretch, shorter than a step, counts too.
    """
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 2:
        raise ValueError(f"path must have shape (T, D) with T >= 2, got {p.shape}")
    if min_step > 0.0:
        # Sequential by nature (each step is measured from the last kept sample); plain
        # floats make it ~20x faster than numpy per sample (it runs at every decision).
        rows = p.tolist()
        out_cum = [0.0] * len(rows)
        anchor, length = rows[0], 0.0
        for i in range(1, len(rows)):
            step = math.dist(rows[i], anchor)
            if step >= min_step:
                length += step
                anchor = rows[i]
                out_cum[i] = length
            else:
                out_cum[i] = length + step if within_step else length
        cum = np.array(out_cum)
        if within_step:
            cum = np.maximum.accumulate(cum)
    else:
        steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(steps)])
    out: Array = cum
    return out


class GrowingArclength:
    """:func:`arclength` of a path that grows between calls (a motion observed as it unfolds).

    The dead band is sequential from the first sample, so the cumulative length up to a
    sample depends only on the samples before it: a call walks the samples from the first
    one that differs from the previous call's path (compared exactly), which is only the
    new ones while a raw path grows, and the last half window and the new ones while a
    smoothed path (:func:`moving_mean`) does. Results are identical to :func:`arclength`
    with the same ``min_step`` (> 0).
    """

    def __init__(self, min_step: float, *, within_step: bool = False) -> None:
        if not min_step > 0.0:
            raise ValueError("GrowingArclength needs min_step > 0")
        self.min_step = float(min_step)
        self.within_step = within_step
        # (path, cumulative length at each sample, index of the last kept sample after each
        # sample), replaced as one tuple so a call always reads a consistent snapshot
        # (callers may share one across threads).
        self._state: tuple[Array, list[float], list[int]] = (np.zeros((0, 0)), [], [])

    def __call__(self, path: npt.ArrayLike) -> Array:
        """Cumulative (dead-banded) arc length of ``path`` ``(T, D)``, shape ``(T,)``."""
        plain, within = self.lengths(path, within_step=self.within_step)
        return within if within is not None else plain

    def lengths(
        self, path: npt.ArrayLike, *, within_step: bool = True
    ) -> tuple[Array, Array | None]:
        """Both arc lengths of one walk over ``path`` ``(T, D)``: the dead-banded one and,
        with ``within_step``, the one counting within the steps (None without), ``(T,)``
        each, as :func:`arclength` gives them without and with ``within_step``."""
        p = np.asarray(path, dtype=np.float64)
        if p.ndim != 2 or p.shape[0] < 2:
            raise ValueError(f"path must have shape (T, D) with T >= 2, got {p.shape}")
        prev, cum, anchors = self._state
        same = 0
        if prev.shape[0] > 0 and prev.shape[1] == p.shape[1]:
            m = min(prev.shape[0], p.shape[0])
            differs = (p[:m] != prev[:m]).reshape(-1)
            first = int(differs.argmax()) if differs.size else 0  # the first that differs
            same = first // p.shape[1] if differs.size and differs[first] else m
        if same > 0:
            # The rows before ``same`` are this path's too, so are their anchors.
            cum, anchors = cum[:same], anchors[:same]
            length, anchor_i = cum[-1], anchors[-1]
        else:
            same, anchor_i, length = 1, 0, 0.0
            cum, anchors = [0.0], [0]
        anchor = p[anchor_i].tolist()
        step_min = self.min_step
        for i, row in enumerate(p[same:].tolist(), start=same):
            step = math.dist(row, anchor)
            if step >= step_min:
                length += step
                anchor, anchor_i = row, i
            cum.append(length)
            anchors.append(anchor_i)
        self._state = (p.copy(), cum, anchors)
        plain = np.array(cum)
        if not within_step:
            return plain, None
        # Within a step: the distance from the step's anchor (see arclength), vectorised.
        gap = p - np.take(p, anchors, axis=0)
        out = plain + np.sqrt(np.einsum("td,td->t", gap, gap))
        return plain, np.maximum.accumulate(out)


def resample_equidistant(path: npt.ArrayLike, n_samples: int) -> Array:
    """``n_samples`` points of ``path`` ``(T, D)`` equally spaced in arc length, ``(n, D)``.

    Linear interpolation between the recorded samples; samples with zero displacement are
    skipped so the interpolation is well defined.
    """
    if n_samples < 2:
        raise ValueError("n_samples must be at least 2")
    p = np.asarray(path, dtype=np.float64)
    s = arclength_progress(p)
    keep = np.concatenate([[True], np.diff(s) > 0.0])
    s, q = s[keep], p[keep]
    if s.size < 2:
        return np.repeat(p[:1], n_samples, axis=0)
    target = np.linspace(0.0, 1.0, n_samples)
    out: Array = np.stack([np.interp(target, s, q[:, d]) for d in range(p.shape[1])], axis=1)
    return out
