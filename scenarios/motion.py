"""Building blocks of synthetic human wrist motion: segments, grid sampling, marker noise.

Human reaching is goal-directed with a bell-shaped speed profile; the minimum-jerk profile
(Flash and Hogan 1985) is the classic model and is what the goal-directed motion model of
thesis eq. 3.12 assumes the wrist does: move towards a goal, then rest (a zero-velocity
point, eq. 3.9). A :class:`Segment` is one such piece, in continuous time::

    x(t) = x_0 + (x_1 - x_0) m(s) + b 16 s^2 (1 - s)^2,   s = (t - t_0) / T,
    m(s) = 10 s^3 - 15 s^4 + 6 s^5                        (minimum jerk)

with the via offset ``b`` (3,) bending the path (an arc over obstacles, the dip of a
stand-up); both terms have zero velocity at s = 0 and s = 1, so chained segments are C1.
Segments are sampled on one global grid ``t_n = n / rate_hz`` (integers, no float drift)
by :class:`StreamSampler`, which also adds :class:`MarkerNoise`.

Marker noise model (thesis: "accuracy up to 1 cm at 150 Hz"): accuracy is mostly a slowly
varying error (marker slip, occlusion, calibration), while frame-to-frame jitter of an
optical system is millimetres. Per axis the noise is white jitter with std
``white_std_m`` plus a smooth second-order Gauss-Markov error (double pole at
``a = exp(-dt / correlation_time_s)``) whose std makes the total per-axis standard
deviation ``std_m`` (default 1 cm). With the defaults (1 cm, 2 mm white, 0.2 s) the raw
finite-difference speed noise is dominated by the white part (~0.4 m/s per axis at 150 Hz);
a 10-sample moving-average velocity sees ~0.05 m/s, well below reaching speeds (~0.8 m/s).
Set ``white_std_m = std_m`` for i.i.d. 1 cm noise.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter

from kobo.common.formats import WristStream

__all__ = [
    "RATE_HZ",
    "MarkerNoise",
    "Piece",
    "SampledStream",
    "Segment",
    "StreamSampler",
    "min_jerk",
]

FloatArray = npt.NDArray[np.float64]

RATE_HZ = 150.0  # the thesis' motion-capture frame rate
_EPS = 1e-9


def min_jerk(s: npt.ArrayLike) -> FloatArray:
    """Minimum-jerk position profile m(s) for phase s in [0, 1] (clipped outside)."""
    u = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    return u**3 * (10.0 + u * (-15.0 + 6.0 * u))


def _vec3(value: npt.ArrayLike, name: str) -> FloatArray:
    a = np.array(value, dtype=np.float64, copy=True).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}")
    a.flags.writeable = False
    return a


class Piece(Protocol):
    """Anything a :class:`StreamSampler` can sample: a time span and positions in it."""

    @property
    def kind(self) -> str: ...

    @property
    def label(self) -> str: ...

    @property
    def t_start_s(self) -> float: ...

    @property
    def t_end_s(self) -> float: ...

    def position_at(self, times_s: npt.ArrayLike) -> FloatArray: ...


@dataclass(frozen=True, slots=True, eq=False)
class Segment:
    """One piece of wrist motion over ``[t_start_s, t_start_s + duration_s)``.

    ``kind`` is ``"reach"`` (towards ``label``'s goal), ``"dwell"`` (resting at a goal) or
    ``"rest"`` (resting at the seated start). ``label`` names the goal or skill.
    Positions: ``start_m``, ``end_m``, ``via_m`` (3,) metres; a dwell/rest has start = end.
    """

    kind: Literal["reach", "dwell", "rest"]
    label: str
    t_start_s: float
    duration_s: float
    start_m: FloatArray
    end_m: FloatArray
    via_m: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            raise ValueError(f"segment duration must be > 0, got {self.duration_s}")
        object.__setattr__(self, "start_m", _vec3(self.start_m, "start_m"))
        object.__setattr__(self, "end_m", _vec3(self.end_m, "end_m"))
        object.__setattr__(self, "via_m", _vec3(self.via_m, "via_m"))

    @property
    def t_end_s(self) -> float:
        return self.t_start_s + self.duration_s

    def position_at(self, times_s: npt.ArrayLike) -> FloatArray:
        """Positions (N, 3) at ``times_s`` (N,); times outside the segment clamp to its ends."""
        s = np.clip(
            (np.asarray(times_s, dtype=np.float64) - self.t_start_s) / self.duration_s, 0, 1
        )
        bump = 16.0 * s**2 * (1.0 - s) ** 2
        return (
            self.start_m
            + np.outer(min_jerk(s), self.end_m - self.start_m)
            + np.outer(bump, self.via_m)
        )

    def speed_at(self, times_s: npt.ArrayLike) -> FloatArray:
        """Speed |dx/dt| (N,) in m/s at ``times_s``: the bell profile of a reach, 0 at rest."""
        s = np.clip(
            (np.asarray(times_s, dtype=np.float64) - self.t_start_s) / self.duration_s, 0, 1
        )
        dm = 30.0 * s**2 * (1.0 - s) ** 2
        dbump = 32.0 * s * (1.0 - s) * (1.0 - 2.0 * s)
        velocity = np.outer(dm, self.end_m - self.start_m) + np.outer(dbump, self.via_m)
        return np.linalg.norm(velocity, axis=1) / self.duration_s  # type: ignore[no-any-return]


class MarkerNoise:
    """Stateful per-axis marker noise (see module docstring); ``sample(n)`` -> (n, 3) metres.

    Successive calls continue one stationary process, so a stream sampled in chunks has the
    same statistics as one sampled at once.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        *,
        std_m: float = 0.01,
        white_std_m: float = 0.002,
        correlation_time_s: float = 0.2,
        rate_hz: float = RATE_HZ,
    ) -> None:
        if std_m < 0 or not 0 <= white_std_m <= std_m:
            raise ValueError(f"need 0 <= white_std_m <= std_m, got {white_std_m}, {std_m}")
        if correlation_time_s <= 0 or rate_hz <= 0:
            raise ValueError("correlation_time_s and rate_hz must be > 0")
        self._rng = rng
        self._white = white_std_m
        self._smooth = math.sqrt(std_m**2 - white_std_m**2)
        a = math.exp(-1.0 / (rate_hz * correlation_time_s))
        self._phi = (2.0 * a, -(a**2))
        # AR(2) x_k = 2a x_{k-1} - a^2 x_{k-2} + e_k has variance s_e^2 (1+a^2)/(1-a^2)^3.
        self._drive = self._smooth * math.sqrt((1.0 - a**2) ** 3 / (1.0 + a**2))
        # Start in the stationary distribution: lag-1 correlation rho = 2a / (1 + a^2).
        rho = 2.0 * a / (1.0 + a**2)
        x1 = rng.standard_normal(3) * self._smooth
        x0 = rho * x1 + math.sqrt(1.0 - rho**2) * self._smooth * rng.standard_normal(3)
        self._state = (x0, x1)  # (x_{k-1}, x_{k-2})

    def sample(self, n: int) -> FloatArray:
        if n <= 0:
            return np.zeros((0, 3))
        drive = self._rng.standard_normal((n, 3)) * self._drive
        white = self._rng.standard_normal((n, 3)) * self._white
        x1, x2 = self._state
        p1, p2 = self._phi
        # The AR(2) recursion as an IIR filter (scipy's direct form II transposed), started
        # from the carried state: zi = [p1 x_{k-1} + p2 x_{k-2}, p2 x_{k-1}].
        zi = np.stack([p1 * x1 + p2 * x2, p2 * x1])
        smooth, _ = lfilter([1.0], [1.0, -p1, -p2], drive, axis=0, zi=zi)
        last = smooth[-1]
        previous = smooth[-2] if n >= 2 else x1
        self._state = (last, previous)
        out: FloatArray = smooth + white
        return out


@dataclass(frozen=True, slots=True, eq=False)
class SampledStream:
    """A finite sampled scenario: noisy stream, the clean positions, and its segments."""

    stream: WristStream
    clean_positions_m: FloatArray  # (T, 3) positions before marker noise
    segments: tuple[Piece, ...]


class StreamSampler:
    """Samples a sequence of contiguous segments on the grid ``t_n = n / rate_hz``.

    ``chunks(segments)`` yields ``(times_s (N,), noisy (N, 3), clean (N, 3), segment)`` per
    segment, lazily, so an infinite segment generator gives an endless stream.
    """

    def __init__(self, noise: MarkerNoise | None, rate_hz: float = RATE_HZ) -> None:
        if rate_hz <= 0:
            raise ValueError("rate_hz must be > 0")
        self.rate_hz = rate_hz
        self._noise = noise

    def chunks(
        self, segments: Iterable[Piece]
    ) -> Iterator[tuple[FloatArray, FloatArray, FloatArray, Piece]]:
        for seg in segments:
            first = math.ceil(seg.t_start_s * self.rate_hz - _EPS)
            stop = math.ceil(seg.t_end_s * self.rate_hz - _EPS)
            if stop <= first:
                continue
            times = np.arange(first, stop, dtype=np.float64) / self.rate_hz
            clean = seg.position_at(times)
            noisy = clean + self._noise.sample(len(times)) if self._noise is not None else clean
            yield times, noisy, clean, seg

    def collect(self, segments: Iterable[Piece], duration_s: float) -> SampledStream:
        """Sample until ``duration_s`` (stream times in ``[0, duration_s)``)."""
        times: list[FloatArray] = []
        noisy: list[FloatArray] = []
        clean: list[FloatArray] = []
        used: list[Piece] = []
        for t, x, c, seg in self.chunks(segments):
            keep = t < duration_s - _EPS
            if not np.any(keep):
                break
            times.append(t[keep])
            noisy.append(x[keep])
            clean.append(c[keep])
            used.append(seg)
            if not keep[-1]:
                break
        if not times:
            raise ValueError(f"duration_s {duration_s} gives no samples")
        return SampledStream(
            stream=WristStream(times_s=np.concatenate(times), positions_m=np.vstack(noisy)),
            clean_positions_m=np.vstack(clean),
            segments=tuple(used),
        )
