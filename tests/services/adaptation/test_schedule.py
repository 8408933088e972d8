"""The replan schedule: a periodic replan never makes the next prediction wait."""

from __future__ import annotations

import pytest

from kobo.services.adaptation.schedule import ArrivalClock, ReplanSchedule, next_replan_s

PERIOD_S = 0.05  # 20 Hz replans
PREDICTION_S = 0.1  # 10 Hz predictions


def test_without_predictions_the_period_counts_from_the_last_start() -> None:
    assert next_replan_s(1.0, PERIOD_S, None, 0.03) == pytest.approx(1.05)


def test_a_periodic_replan_that_ends_before_the_prediction_runs_on_time() -> None:
    # started 1.00, prediction due 1.10: a 20 ms replan at 1.05 ends at 1.07
    assert next_replan_s(1.0, PERIOD_S, 1.10, 0.02) == pytest.approx(1.05)


def test_a_periodic_replan_that_would_overlap_the_prediction_waits_for_it() -> None:
    # a 60 ms replan at 1.05 would still run at 1.10: wait for the prediction (+ grace)
    due = next_replan_s(1.0, PERIOD_S, 1.10, 0.06, grace_s=0.01)
    assert due == pytest.approx(1.11)


def test_a_prediction_due_just_before_the_period_is_waited_for() -> None:
    # due 1.048: a little late, it would find a periodic replan started at 1.05 running
    assert next_replan_s(1.0, PERIOD_S, 1.048, 0.02, grace_s=0.01) == pytest.approx(1.058)


def test_a_prediction_due_well_before_the_period_leaves_it_alone() -> None:
    assert next_replan_s(1.0, PERIOD_S, 1.02, 0.02, grace_s=0.01) == pytest.approx(1.05)


def test_waiting_for_a_prediction_is_bounded_by_max_delay_periods() -> None:
    due = next_replan_s(1.0, PERIOD_S, 1.3, 0.3, max_delay_periods=2.0)
    assert due == pytest.approx(1.10)


def test_arrival_clock_expects_the_next_prediction_one_mean_interval_later() -> None:
    clock = ArrivalClock()
    assert clock.expected_s(0.0) is None  # nothing seen yet
    for k in range(10):
        clock.arrived(k * PREDICTION_S)
    assert clock.expected_s(0.95) == pytest.approx(1.0)


def test_arrival_clock_expects_nothing_once_arrivals_stop() -> None:
    clock = ArrivalClock()
    for k in range(5):
        clock.arrived(k * PREDICTION_S)
    assert clock.expected_s(0.4 + 2.5 * PREDICTION_S) is None


def test_arrival_clock_ignores_pauses_in_the_mean() -> None:
    clock = ArrivalClock()
    for t in (0.0, 0.1, 0.2, 5.0, 5.1):  # a 4.8 s pause is not the rate
        clock.arrived(t)
    assert clock.interval_s == pytest.approx(0.1)


def test_replan_estimate_rises_at_once_and_decays_slowly() -> None:
    schedule = ReplanSchedule(smoothing=0.2)
    schedule.took(0.010)
    schedule.took(0.040)
    assert schedule.estimate_s == pytest.approx(0.040)
    schedule.took(0.010)
    assert schedule.estimate_s == pytest.approx(0.8 * 0.040 + 0.2 * 0.010)
