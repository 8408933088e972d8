"""Segmenting a wrist stream into motions by speed (start fast, stop after a slow hold).

Speed at sample ``t`` is the norm of the least-squares slope of the positions over the
samples of the last ``w`` seconds (a line fitted to the window). The two-point difference
``|p_t - p_{t-w}| / w`` it replaces is as fast to follow a motion but reads white marker
noise twice at full weight: at rest under 1 cm of white noise at 100-150 Hz it exceeded
0.2 m/s on 4.6 % of the samples (10 simulated minutes), each a chance of a spurious motion
start, the fitted slope on none (99.9th percentile 0.12-0.15 m/s). A clean minimum-jerk
start is found within 10 ms of the two-point rule. A motion starts when the speed exceeds
``start_speed_m_s``. It begins where the hand left rest: at the first sample of the window
of the last sample, at most ``lookback_s`` before, whose speed was below ``rest_speed_m_s``
and had been for ``rest_hold_s`` (hysteresis, as onsets are found in motion analysis), so
the start point is the resting position before the rise. It ends once the speed stayed
below ``stop_speed_m_s`` for ``stop_hold_s`` (the samples of that hold stay in the motion:
they show where the hand stopped).

Why the look back: a slow reach (the slowest skill of a lift-and-place generator, about 3 s
with its hold) stayed under the start speed through much of its rise, and a motion begun at
the window of the sample that crossed it missed 7-41 % of its path; the response, timed
from that start, came late. Without a look back (``lookback_s`` 0) the motion begins at the
crossing sample's window, as it did before. Why the run: under white marker noise a slow
start dips below the rest speed for a sample or two; the slowest reach of that generator
(0.06-0.16 m/s for its first second) was begun at such a dip, 0.78 s late.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt

__all__ = ["MotionSegmenter", "SegmentEvent"]

Array = npt.NDArray[np.float64]


@dataclass(frozen=True)
class SegmentEvent:
    kind: Literal["start", "update", "end"]
    times_s: Array  # (T,) the motion so far
    positions_m: Array  # (T, D)


class MotionSegmenter:
    """Feed samples one by one with :meth:`push`; a motion yields start/update/end events."""

    def __init__(
        self,
        start_speed_m_s: float,
        stop_speed_m_s: float,
        stop_hold_s: float,
        window_s: float,
        min_motion_s: float,
        *,
        rest_speed_m_s: float = 0.0,
        lookback_s: float = 0.0,
        rest_hold_s: float = 0.0,
    ) -> None:
        self.start_speed = start_speed_m_s
        self.rest_speed = rest_speed_m_s
        self.lookback_s = lookback_s
        self.rest_hold_s = rest_hold_s
        self.stop_speed = stop_speed_m_s
        self.stop_hold_s = stop_hold_s
        self.window_s = window_s
        self.min_motion_s = min_motion_s
        self._recent: deque[tuple[float, Array]] = deque()
        # At rest: the samples of the last lookback_s + window_s and each one's speed.
        self._history: deque[tuple[float, Array, float]] = deque()
        self._motion: list[tuple[float, Array]] | None = None
        self._slow_since: float | None = None
        self._last_fast_index = 0

    @property
    def moving(self) -> bool:
        return self._motion is not None

    def _speed(self) -> float:
        """The norm of the least-squares slope of the window's positions, m/s."""
        n = len(self._recent)
        if n < 2:
            return 0.0
        t = np.fromiter((s[0] for s in self._recent), dtype=np.float64, count=n)
        p = np.array([s[1] for s in self._recent])  # (n, D)
        t -= t.mean()
        spread = float(t @ t)
        if not spread > 0.0:
            return 0.0
        return float(np.linalg.norm(t @ (p - p.mean(axis=0)) / spread))

    def push(self, t: float, position: npt.ArrayLike) -> SegmentEvent | None:
        p = np.array(position, dtype=np.float64)
        if not (math.isfinite(t) and np.all(np.isfinite(p))):
            return None  # a dropped-out marker: NaN would poison the speed and the motion
        if self._recent and t <= self._recent[-1][0]:
            return None  # out of order or duplicate sample: ignore
        self._recent.append((t, p))
        while len(self._recent) > 2 and t - self._recent[1][0] >= self.window_s:
            self._recent.popleft()
        speed = self._speed()
        if self._motion is None:
            if self.lookback_s > 0.0:
                self._history.append((t, p, speed))
                horizon = self.lookback_s + self.window_s
                while len(self._history) > 2 and t - self._history[1][0] >= horizon:
                    self._history.popleft()
            # Only a window of at least half its length gives a speed above the jitter.
            if speed > self.start_speed and t - self._recent[0][0] >= 0.5 * self.window_s:
                self._motion = self._onset()
                self._history.clear()
                self._slow_since = None
                self._last_fast_index = len(self._motion) - 1
                return self._event("start")
            return None
        self._motion.append((t, p))
        if speed >= self.stop_speed:
            self._slow_since = None
            self._last_fast_index = len(self._motion) - 1
            return self._event("update")
        if self._slow_since is None:
            self._slow_since = t
        if t - self._slow_since < self.stop_hold_s:
            return self._event("update")
        # The hold is kept: the hand resting where it stopped is the best evidence of the
        # motion's end point (eq. 2.14 conditions on it), and demonstrations end at rest too.
        samples = self._motion
        self._motion = None
        if len(samples) < 2 or samples[-1][0] - samples[0][0] < self.min_motion_s:
            return None
        return SegmentEvent(
            "end", np.array([s[0] for s in samples]), np.array([s[1] for s in samples])
        )

    def _onset(self) -> list[tuple[float, Array]]:
        """The motion's samples so far, from where the hand left rest (module doc)."""
        begin = self._recent[0][0]
        if self.lookback_s > 0.0:
            now = self._history[-1][0]
            rested = self._last_rest(now)
            earliest = self._history[0][0]
            if rested is not None and rested >= now - self.lookback_s:
                begin = min(begin, rested - self.window_s)
            else:  # faster than rest throughout the look back: as far back as it goes
                begin = min(begin, max(earliest, now - self.lookback_s - self.window_s))
            return [(s[0], s[1]) for s in self._history if s[0] >= begin]
        return list(self._recent)

    def _last_rest(self, now: float) -> float | None:
        """The newest sample before ``now`` that ends a run of samples slower than the rest
        speed lasting at least ``rest_hold_s`` (module doc); None: none in the history."""
        run_end: float | None = None
        for t, _, speed in reversed(self._history):
            if t >= now:
                continue
            if speed >= self.rest_speed:
                run_end = None
                continue
            if run_end is None:
                run_end = t
            if run_end - t >= self.rest_hold_s:
                return run_end
        return None

    def _event(self, kind: Literal["start", "update"]) -> SegmentEvent:
        assert self._motion is not None
        return SegmentEvent(
            kind, np.array([s[0] for s in self._motion]), np.array([s[1] for s in self._motion])
        )
