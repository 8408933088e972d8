"""Pacing a recorded or generated wrist stream onto a clock (pure: no transport, no sleeps).

Schedule: sample ``i`` with stream time ``t_i`` is *due* at the monotonic time

    d_i = m_0 + (t_i - t_0) / speed + shift

where ``m_0`` is the clock reading at the first sample and ``shift`` accumulates give-ups.

Late samples (the process was descheduled, the VM stalled 40-145 ms, GC ran, ...) are
never dropped, because consumers (goal tracking, segmentation) need every frame and the
per-subject ``seq`` must have no gaps; and they are not sent as a burst either, which a
velocity estimator on arrival times would read as a teleport. Instead the pacer *catches
up at a bounded rate*: consecutive samples go out no closer than the nominal spacing
divided by ``catchup_factor`` (2: at most 300 Hz for a 150 Hz stream), so after a stall of
length L the stream is back on schedule after about ``L / (catchup_factor - 1)``, and the
long-run rate stays the nominal one. Only when a sample is more than ``max_lag_s`` behind
(a long suspension) does the pacer give up: it *rebases* the schedule (``shift`` grows by
the lateness) and continues at the nominal spacing from now.

The publish stamp is the due time ``d_i`` mapped to wall time by the caller: stamps keep
the stream's own spacing (1 / (rate * speed)) while catching up, and jump only across a
rebase, so velocities computed from stamps are the motion's true velocities, and the stamps
are close to the wall clock at sending, so end-to-end latencies can be measured against them.

:func:`replay` runs the loop with injected ``clock``/``wait``/``emit`` callables, so tests
drive it with a fake clock and the service with ``time.monotonic`` and ``Event.wait``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.common.formats import WristStream

__all__ = [
    "Pacer",
    "ReplayStats",
    "Sample",
    "Slot",
    "chunk_samples",
    "looped",
    "replay",
    "stream_samples",
]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Sample:
    """One wrist sample: stream time (s), position (m), optional quaternion (w, x, y, z)."""

    t_s: float
    position_m: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float] | None = None


def stream_samples(stream: WristStream, time_offset_s: float = 0.0) -> Iterator[Sample]:
    """The samples of ``stream`` in order, times shifted by ``time_offset_s``."""
    times = stream.times_s.tolist()
    positions = stream.positions_m.tolist()
    quats = stream.quats_wxyz.tolist() if stream.quats_wxyz is not None else None
    for i, t in enumerate(times):
        p = positions[i]
        q = (quats[i][0], quats[i][1], quats[i][2], quats[i][3]) if quats is not None else None
        yield Sample(t + time_offset_s, (p[0], p[1], p[2]), q)


def looped(stream: WristStream, laps: int | None = None) -> Iterator[Sample]:
    """``stream`` repeated ``laps`` times (forever if None) on one increasing timeline.

    Lap ``k`` is shifted by ``k * (duration + dt)`` with ``dt`` the mean sample spacing, so
    the spacing across the seam is nominal; the position jumps back to the first sample
    (consumers see a teleport once per lap, as with any looped recording).
    """
    if laps is not None and laps < 0:
        raise ValueError("laps must be >= 0")
    dt = 1.0 / stream.rate_hz if len(stream) > 1 else 1.0
    period = stream.duration_s + dt
    k = 0
    while laps is None or k < laps:
        yield from stream_samples(stream, k * period)
        k += 1


def chunk_samples(chunks: Iterable[tuple[FloatArray, FloatArray]]) -> Iterator[Sample]:
    """Flatten ``(times (N,), positions (N, 3))`` chunks (e.g. of a scenario) into samples."""
    for times, positions in chunks:
        for t, p in zip(times.tolist(), positions.tolist(), strict=True):
            yield Sample(t, (p[0], p[1], p[2]))


@dataclass
class ReplayStats:
    """What the pacing did: samples emitted, late ones, rebases and their total shift."""

    emitted: int = 0
    late: int = 0  # found after their due time (then caught up at the bounded rate)
    rebases: int = 0  # more than max_lag_s behind: the schedule was shifted
    shifted_s: float = 0.0  # total schedule shift
    max_lateness_s: float = 0.0  # worst lateness found before publishing


@dataclass(frozen=True, slots=True)
class Slot:
    """When to publish a sample (``publish_at_s``) and its scheduled time (``due_s``)."""

    publish_at_s: float
    due_s: float


class Pacer:
    """The schedule of the module docstring; call :meth:`slot` once per sample, in order."""

    def __init__(
        self, *, speed: float = 1.0, max_lag_s: float = 0.5, catchup_factor: float = 2.0
    ) -> None:
        if not (speed > 0 and math.isfinite(speed)):
            raise ValueError(f"speed must be a positive number, got {speed}")
        if max_lag_s < 0:
            raise ValueError(f"max_lag_s must be >= 0, got {max_lag_s}")
        if not catchup_factor > 1:
            raise ValueError(f"catchup_factor must be > 1, got {catchup_factor}")
        self.speed = speed
        self.max_lag_s = max_lag_s
        self.catchup_factor = catchup_factor
        self.stats = ReplayStats()
        self._anchor: tuple[float, float] | None = None  # (t_0, m_0)
        self._shift_s = 0.0
        self._last_t = -math.inf
        self._last_publish_s = -math.inf

    def slot(self, t_s: float, now_s: float) -> Slot:
        """The slot of the sample with stream time ``t_s``, asked at monotonic ``now_s``."""
        if not t_s > self._last_t:
            raise ValueError(f"stream time must increase: {t_s} after {self._last_t}")
        gap_s = (t_s - self._last_t) / self.speed  # nominal spacing (inf for the first)
        self._last_t = t_s
        if self._anchor is None:
            self._anchor = (t_s, now_s)
        t0, m0 = self._anchor
        due = m0 + (t_s - t0) / self.speed + self._shift_s
        lateness = now_s - due
        if lateness > 0:
            self.stats.late += 1
            self.stats.max_lateness_s = max(self.stats.max_lateness_s, lateness)
        if lateness > self.max_lag_s:
            self._shift_s += lateness
            self.stats.rebases += 1
            self.stats.shifted_s += lateness
            due = now_s
            publish_at = now_s
        else:
            publish_at = max(due, self._last_publish_s + gap_s / self.catchup_factor)
        self._last_publish_s = max(publish_at, now_s)
        return Slot(publish_at_s=publish_at, due_s=due)


def replay(
    samples: Iterable[Sample],
    pacer: Pacer,
    *,
    clock: Callable[[], float],
    wait: Callable[[float], bool],
    emit: Callable[[Sample, float], None],
) -> ReplayStats:
    """Emit ``samples`` on ``pacer``'s schedule until they end or ``wait`` reports a stop.

    ``clock()`` is a monotonic time in seconds; ``wait(seconds)`` blocks and returns True
    when the replay must stop (e.g. ``threading.Event.wait``); ``emit(sample, due_s)``
    publishes a sample with its scheduled monotonic time.
    """
    for sample in samples:
        slot = pacer.slot(sample.t_s, clock())
        # wait(0) too: a stream that is always late must still notice a stop.
        if wait(max(slot.publish_at_s - clock(), 0.0)):
            break
        emit(sample, slot.due_s)
        pacer.stats.emitted += 1
    return pacer.stats
