"""Smoothed wrist velocity and zero-velocity points (thesis section 3.2.3, goal tracker).

Notation: wrist observations :math:`\\mathbf{o}_t \\in \\mathbb{R}^3` (metres) at times
:math:`t` (seconds). A *zero-velocity point* :math:`\\mathbf{p}_i` is where "the change in
wrist position stays below a predefined threshold for a certain amount of time"; it is the
goal candidate fed to the incremental GMM of eq. (3.9)-(3.11).

Why a smoothed estimate: with 1 cm marker noise at 150 Hz a finite difference has a noise
of about ``0.01 * sqrt(2) * 150 = 2 m/s`` per axis, more than a reach. The velocity here is
the slope of a least-squares line through the samples of the last ``window_s`` seconds
(a first-order Savitzky-Golay derivative), whose noise is
``sigma / sqrt(sum (t - mean t)^2)`` -- about 2 cm/s for a 0.25 s window. The smoothed
position is that line evaluated at the newest time. A stop starts when the speed falls
below ``speed_threshold_m_s`` and ends when it rises above ``exit_speed_m_s`` (hysteresis,
so noise near the threshold does not split a stop); once it has lasted ``min_duration_s``
it yields one point: the mean of the raw samples of the stop so far.

Both classes do O(1) work per sample (running sums) and never mutate their inputs.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.services.perception.config import ZeroVelocityConfig

__all__ = ["StopEvent", "VelocityEstimate", "VelocityEstimator", "ZeroVelocityDetector"]

Array = npt.NDArray[np.float64]


Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class VelocityEstimate:
    """Smoothed state at the newest sample.

    Attributes:
        position_m: (3,), least-squares line evaluated at the newest time.
        velocity_m_s: (3,), slope of that line (zeros while ``valid`` is False).
        speed_m_s: norm of ``velocity_m_s``.
        valid: False until the window holds ``min_window_samples`` samples.
    """

    position_m: Vec3
    velocity_m_s: Vec3
    speed_m_s: float
    valid: bool


class VelocityEstimator:
    """Sliding-window least-squares velocity over the last ``window_s`` seconds.

    O(1) per sample: running sums of :math:`t, t^2, x, t x` are updated as samples enter and
    leave the window (plain floats -- at 3-D, numpy's per-call overhead would dominate).
    Times are kept relative to a reference that is moved to the newest sample every
    ``rebase_every`` samples, when the sums are recomputed from the window, so neither large
    mocap stamps nor accumulated rounding can cancel the :math:`\\sum (t - \\bar t)^2` term.
    """

    def __init__(
        self, window_s: float, min_samples: int = 5, capacity: int = 512, rebase_every: int = 256
    ) -> None:
        if window_s <= 0.0 or min_samples < 2 or capacity < min_samples:
            raise ValueError("need window_s > 0, min_samples >= 2, capacity >= min_samples")
        self.window_s = window_s
        self.min_samples = min_samples
        self._cap = capacity
        self._rebase_every = rebase_every
        self._buf: collections.deque[tuple[float, float, float, float]] = collections.deque()
        self.reset()

    def reset(self) -> None:
        self._buf.clear()
        self._ref = math.nan
        self._since_rebase = 0
        self._sums = [0.0] * 8  # t, tt, x, y, z, tx, ty, tz

    def __len__(self) -> int:
        return len(self._buf)

    def _rebase(self, ref: float) -> None:
        shift = self._ref - ref
        self._ref = ref
        buf = collections.deque((t + shift, x, y, z) for t, x, y, z in self._buf)
        self._buf = buf
        sums = [0.0] * 8
        for t, x, y, z in buf:
            sums[0] += t
            sums[1] += t * t
            sums[2] += x
            sums[3] += y
            sums[4] += z
            sums[5] += t * x
            sums[6] += t * y
            sums[7] += t * z
        self._sums = sums
        self._since_rebase = 0

    def push(self, stamp_s: float, x: float, y: float, z: float) -> VelocityEstimate:
        """Add one sample (time strictly after the previous one) and estimate at it."""
        if self._ref != self._ref:  # NaN: first sample after a reset
            self._ref = stamp_s
        t = stamp_s - self._ref
        buf = self._buf
        st, stt, sx, sy, sz, stx, sty, stz = self._sums
        buf.append((t, x, y, z))
        st += t
        stt += t * t
        sx += x
        sy += y
        sz += z
        stx += t * x
        sty += t * y
        stz += t * z
        cutoff = t - self.window_s
        while buf[0][0] < cutoff or len(buf) > self._cap:
            t0, x0, y0, z0 = buf.popleft()
            st -= t0
            stt -= t0 * t0
            sx -= x0
            sy -= y0
            sz -= z0
            stx -= t0 * x0
            sty -= t0 * y0
            stz -= t0 * z0
        self._sums = [st, stt, sx, sy, sz, stx, sty, stz]
        self._since_rebase += 1
        if self._since_rebase >= self._rebase_every:
            self._rebase(stamp_s)
            st, stt, sx, sy, sz, stx, sty, stz = self._sums
            t = 0.0
        n = len(self._buf)
        if n < self.min_samples:
            return VelocityEstimate((x, y, z), (0.0, 0.0, 0.0), 0.0, valid=False)
        tm = st / n
        den = stt - st * tm
        if not den > 0.0:
            return VelocityEstimate((x, y, z), (0.0, 0.0, 0.0), 0.0, valid=False)
        vx = (stx - tm * sx) / den
        vy = (sty - tm * sy) / den
        vz = (stz - tm * sz) / den
        lead = t - tm
        position = (sx / n + vx * lead, sy / n + vy * lead, sz / n + vz * lead)
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        return VelocityEstimate(position, (vx, vy, vz), speed, valid=True)


@dataclass(frozen=True, slots=True)
class StopEvent:
    """What the detector saw at one sample.

    Attributes:
        resting: the wrist is in a stop that has lasted ``min_duration_s``.
        point_m: shape (3,), the new zero-velocity point :math:`\\mathbf{p}_i` (once per
            stop, at the sample where it reaches ``min_duration_s``), else None.
        rest_elapsed_s: time since the current stop began (0 when moving).
        ended_stop_s: duration of a confirmed stop that ended at this sample, else None.
    """

    resting: bool
    point_m: Array | None
    rest_elapsed_s: float
    ended_stop_s: float | None


class ZeroVelocityDetector:
    """Speed below a threshold for a minimum time -> one zero-velocity point per stop."""

    def __init__(self, config: ZeroVelocityConfig) -> None:
        self.config = config
        self._in_stop = False
        self._emitted = False
        self._stop_start_s = 0.0
        self._sum = (0.0, 0.0, 0.0)
        self._count = 0
        self.points_emitted = 0

    def reset(self) -> None:
        """Forget a stop in progress (after a gap in the stream)."""
        self._in_stop = False
        self._emitted = False
        self._count = 0

    @property
    def in_stop(self) -> bool:
        return self._in_stop

    def step(self, stamp_s: float, raw_m: Vec3, estimate: VelocityEstimate) -> StopEvent:
        """Advance with one accepted sample (raw position (3,) and its smoothed estimate)."""
        cfg = self.config
        ended: float | None = None
        if not estimate.valid:
            return StopEvent(False, None, 0.0, None)
        if self._in_stop and estimate.speed_m_s > cfg.exit_speed_m_s:
            if self._emitted:
                ended = stamp_s - self._stop_start_s
            self._in_stop = False
        elif not self._in_stop and estimate.speed_m_s < cfg.speed_threshold_m_s:
            self._in_stop = True
            self._emitted = False
            self._stop_start_s = stamp_s
            self._sum = (0.0, 0.0, 0.0)
            self._count = 0
        if not self._in_stop:
            return StopEvent(False, None, 0.0, ended)
        a, b, c = self._sum
        self._sum = (a + raw_m[0], b + raw_m[1], c + raw_m[2])
        self._count += 1
        elapsed = stamp_s - self._stop_start_s
        point: Array | None = None
        if not self._emitted and elapsed >= cfg.min_duration_s:
            self._emitted = True
            self.points_emitted += 1
            point = np.array(self._sum) / self._count
        return StopEvent(self._emitted, point, elapsed, ended)
