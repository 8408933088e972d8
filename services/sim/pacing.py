"""Running sim time against the wall clock: catch-up with a cap, and the real-time factor.

The physics advances in fixed steps ``Δt`` on its own clock (sim time ``t``). Each wall
tick (wall time ``w``) the pacer says how many steps are due so that ``t`` follows
``t* = t₀ + (w - w₀)``. After a stall of the VM (40-145 ms measured) the backlog is worked
off at most ``max_steps_per_tick`` steps per tick, so one tick never freezes the loop for
long; backlog beyond ``max_lag_s`` is dropped (the anchor ``t₀`` moves, sim time slips and
the dropped amount is counted) rather than raced through. The real-time factor is
``Δt_sim / Δw`` over a sliding window of ``window_s`` wall seconds.
"""

from __future__ import annotations

import collections
import math

__all__ = ["Pacer"]


class Pacer:
    """Catch-up policy; pure (the caller supplies wall and sim times in seconds)."""

    def __init__(
        self, dt_s: float, max_steps_per_tick: int, max_lag_s: float, window_s: float = 2.0
    ) -> None:
        if dt_s <= 0 or max_steps_per_tick < 1 or max_lag_s <= 0 or window_s <= 0:
            raise ValueError("dt_s, max_steps_per_tick, max_lag_s and window_s must be > 0")
        self.dt_s = dt_s
        self.max_steps_per_tick = max_steps_per_tick
        self.max_lag_s = max_lag_s
        self.window_s = window_s
        self.dropped_s = 0.0  # sim time given up after stalls
        self.capped_ticks = 0  # ticks that hit the step cap
        self._wall0 = 0.0
        self._sim0 = 0.0
        self._history: collections.deque[tuple[float, float]] = collections.deque()
        self._started = False

    def start(self, wall_s: float, sim_s: float) -> None:
        """Anchor sim time ``sim_s`` to wall time ``wall_s``."""
        self._wall0, self._sim0 = wall_s, sim_s
        self._history.clear()
        self._history.append((wall_s, sim_s))
        self._started = True

    def lag_s(self, wall_s: float, sim_s: float) -> float:
        """How far sim time is behind where it should be (negative: ahead)."""
        return self._sim0 + (wall_s - self._wall0) - sim_s

    def steps_due(self, wall_s: float, sim_s: float) -> int:
        """Physics steps to run now (0 .. max_steps_per_tick)."""
        if not self._started:
            self.start(wall_s, sim_s)
        lag = self.lag_s(wall_s, sim_s)
        if lag > self.max_lag_s:
            # Give up the excess for good: racing through it would run the robot (and its
            # watchdog) far faster than real time right after a stall.
            excess = lag - self.max_lag_s
            self._sim0 -= excess
            self.dropped_s += excess
            lag = self.max_lag_s
        steps = max(0, math.floor(lag / self.dt_s + 1e-6))  # round-off of summed steps
        if steps > self.max_steps_per_tick:
            self.capped_ticks += 1
            steps = self.max_steps_per_tick
        return steps

    def record(self, wall_s: float, sim_s: float) -> None:
        """Note the clocks after a tick's steps (feeds the real-time factor)."""
        self._history.append((wall_s, sim_s))
        while len(self._history) > 2 and wall_s - self._history[1][0] >= self.window_s:
            self._history.popleft()

    @property
    def real_time_factor(self) -> float:
        """Sim seconds per wall second over the window (0 before two ticks)."""
        if len(self._history) < 2:
            return 0.0
        (w0, s0), (w1, s1) = self._history[0], self._history[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else 0.0
