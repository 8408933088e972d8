from __future__ import annotations

import pytest

from kobo.services.sim.pacing import Pacer

DT = 0.001


def test_steady_ticks_run_the_steps_that_are_due_and_report_real_time() -> None:
    pacer = Pacer(DT, max_steps_per_tick=25, max_lag_s=0.25, window_s=1.0)
    wall, sim = 100.0, 0.0
    pacer.start(wall, sim)
    for _ in range(400):
        wall += 0.005
        n = pacer.steps_due(wall, sim)
        assert n == 5
        sim += n * DT
        pacer.record(wall, sim)
    assert pacer.real_time_factor == pytest.approx(1.0, rel=1e-6)
    assert pacer.capped_ticks == 0 and pacer.dropped_s == 0.0


def test_after_a_stall_catch_up_is_capped_per_tick_and_excess_backlog_dropped() -> None:
    pacer = Pacer(DT, max_steps_per_tick=25, max_lag_s=0.1, window_s=10.0)
    wall, sim = 0.0, 0.0
    pacer.start(wall, sim)
    wall += 0.145  # a VM stall
    n = pacer.steps_due(wall, sim)
    assert n == 25
    assert pacer.capped_ticks == 1
    assert pacer.dropped_s == pytest.approx(0.045)
    sim += n * DT
    # subsequent ticks keep catching up at the cap until the backlog is gone
    steps = [n]
    for _ in range(20):
        wall += 0.005
        k = pacer.steps_due(wall, sim)
        sim += k * DT
        steps.append(k)
        pacer.record(wall, sim)
    assert steps[1] == 25 and steps[-1] == 5
    assert pacer.lag_s(wall, sim) == pytest.approx(0.0, abs=DT)


def test_real_time_factor_reflects_a_slow_loop() -> None:
    pacer = Pacer(DT, max_steps_per_tick=2, max_lag_s=10.0, window_s=100.0)
    wall, sim = 0.0, 0.0
    pacer.start(wall, sim)
    for _ in range(100):
        wall += 0.005  # 5 steps due, only 2 allowed: the sim runs at 0.4x
        sim += pacer.steps_due(wall, sim) * DT
        pacer.record(wall, sim)
    assert pacer.real_time_factor == pytest.approx(0.4, rel=1e-6)
