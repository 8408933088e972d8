"""When the adaptation service replans: on every prediction, and at least every period.

A replan holds the adaptation's thread for its whole solve (and, colocated, the GIL for
most of it). A periodic replan that is still running when the next human prediction
arrives makes that prediction wait for the whole solve: measured with
``benchmarks/adaptation_latency.py``, this queueing was the "wake" column's tail (p99 14-37
ms against a p50 below 1 ms). The schedule here avoids it at its source:

- the period counts from the *start* of the last replan, so a slow replan does not push
  the next periodic one towards the next prediction;
- a periodic replan that would not end ``guard_s`` before the next *expected* prediction
  waits for that prediction instead (its replan then uses the newer person), but never
  past ``max_delay_periods`` periods after the last replan started, nor ``grace_s`` after
  the prediction was due (a late or lost prediction costs at most that).

Predictions are "expected" only while they arrive regularly: the newest arrived less than
two intervals ago (the interval is a running mean of arrival gaps). All times are one
monotonic clock, in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["ArrivalClock", "ReplanSchedule", "next_replan_s"]


@dataclass
class ArrivalClock:
    """Running mean of the gaps between arrivals (predictions), and when the next is due."""

    smoothing: float = 0.2  # weight of the newest gap in the mean
    max_gap_s: float = 1.0  # longer gaps are pauses, not the rate
    last_s: float = float("-inf")
    interval_s: float = 0.0  # 0: not known yet

    def arrived(self, now_s: float) -> None:
        gap = now_s - self.last_s
        if 0.0 < gap <= self.max_gap_s:
            a = self.smoothing
            self.interval_s = gap if self.interval_s == 0.0 else (1 - a) * self.interval_s + a * gap
        self.last_s = now_s

    def expected_s(self, now_s: float) -> float | None:
        """When the next arrival is due, or None while arrivals are not regular."""
        if self.interval_s <= 0.0 or now_s - self.last_s > 2.0 * self.interval_s:
            return None
        return self.last_s + self.interval_s


@dataclass
class ReplanSchedule:
    """A running estimate of how long one replan takes (its recent high end)."""

    smoothing: float = 0.2
    estimate_s: float = 0.0

    def took(self, duration_s: float) -> None:
        a = self.smoothing
        # rise at once, decay slowly: the estimate follows the slow replans, not the mean
        self.estimate_s = max(duration_s, (1 - a) * self.estimate_s + a * duration_s)


def next_replan_s(
    last_start_s: float,
    period_s: float,
    expected_prediction_s: float | None,
    replan_estimate_s: float,
    *,
    guard_s: float = 0.002,
    grace_s: float = 0.01,
    max_delay_periods: float = 2.5,
) -> float:
    """When the next periodic replan starts (a prediction arriving earlier starts one at once).

    Args:
        last_start_s: when the last replan started.
        period_s: ``1 / replan_rate_hz``.
        expected_prediction_s: when the next prediction is due (:class:`ArrivalClock`), or
            None when predictions do not arrive regularly.
        replan_estimate_s: how long a replan takes (:class:`ReplanSchedule`).
        guard_s: a periodic replan must end this long before the prediction is due.
        grace_s: how long past its due time a prediction is waited for.
        max_delay_periods: a periodic replan is never later than this many periods after
            the last start.
    """
    due = last_start_s + period_s
    if expected_prediction_s is None or expected_prediction_s + grace_s <= due:
        return due  # none expected, or it comes (or is lost) well before: the period holds
    if due + replan_estimate_s + guard_s <= expected_prediction_s:
        return due  # it ends in time: the prediction finds the thread free
    return min(expected_prediction_s + grace_s, last_start_s + max_delay_periods * period_s)
