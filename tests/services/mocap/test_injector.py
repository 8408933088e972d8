"""Pacing logic on a fake clock: real rate, speed, bounded catch-up, rebase, stop."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.common.formats import WristStream
from kobo.services.mocap.injector import (
    Pacer,
    Sample,
    chunk_samples,
    looped,
    replay,
    stream_samples,
)

DT = 1 / 150.0


class FakeClock:
    """Monotonic time that only moves when the replay waits (plus injected stalls)."""

    def __init__(self, start_s: float = 100.0) -> None:
        self.now_s = start_s
        self.stalls: dict[int, float] = {}  # emitted-count -> seconds lost before the next
        self.overshoot_s = 0.0  # each wait oversleeps by this much
        self.emitted: list[tuple[Sample, float, float]] = []  # (sample, due, published at)
        self.stop_after: int | None = None

    def clock(self) -> float:
        return self.now_s

    def wait(self, seconds: float) -> bool:
        self.now_s += seconds + (self.overshoot_s if seconds > 0 else 0.0)
        return self.stop_after is not None and len(self.emitted) >= self.stop_after

    def emit(self, sample: Sample, due_s: float) -> None:
        self.emitted.append((sample, due_s, self.now_s))
        self.now_s += self.stalls.pop(len(self.emitted), 0.0)


def _samples(n: int, dt: float = DT) -> list[Sample]:
    return [Sample(i * dt, (float(i), 0.0, 0.0)) for i in range(n)]


def _run(fake: FakeClock, samples: list[Sample], **pacer: float) -> Pacer:
    p = Pacer(**pacer)
    replay(samples, p, clock=fake.clock, wait=fake.wait, emit=fake.emit)
    return p


def test_real_rate_publishes_every_sample_on_time() -> None:
    fake = FakeClock()
    pacer = _run(fake, _samples(300))
    published = np.array([at for _, _, at in fake.emitted])
    np.testing.assert_allclose(published - published[0], np.arange(300) * DT, atol=1e-9)
    assert [s.position_m[0] for s, _, _ in fake.emitted] == list(range(300))
    assert pacer.stats.emitted == 300 and pacer.stats.rebases == 0


@pytest.mark.parametrize("speed", [0.5, 2.0, 10.0])
def test_speed_scales_the_schedule(speed: float) -> None:
    fake = FakeClock()
    _run(fake, _samples(100), speed=speed)
    due = np.array([d for _, d, _ in fake.emitted])
    np.testing.assert_allclose(np.diff(due), DT / speed, rtol=1e-9)


def test_stall_is_caught_up_at_a_bounded_rate_without_drops() -> None:
    fake = FakeClock()
    fake.stalls = {100: 0.145}  # the VM stalls 145 ms after sample 100
    pacer = _run(fake, _samples(400))
    published = np.array([at for _, _, at in fake.emitted])
    due = np.array([d for _, d, _ in fake.emitted])
    assert len(published) == 400  # nothing dropped
    gaps = np.diff(published)
    assert gaps[99] == pytest.approx(0.145)  # the stall itself
    after = np.delete(gaps, 99)
    assert after.min() == pytest.approx(DT / 2.0)  # no burst: at most 2x the rate
    # back on schedule after ~ stall / (factor - 1) = 145 ms, then nominal again
    np.testing.assert_allclose(published[200:], due[200:], atol=1e-9)
    # the stamps (due times) keep the stream's own spacing: no shift, no gap
    np.testing.assert_allclose(due - due[0], np.arange(400) * DT, atol=1e-9)
    assert pacer.stats.rebases == 0 and pacer.stats.late > 10
    assert pacer.stats.max_lateness_s == pytest.approx(0.145 - DT)


@pytest.mark.parametrize("factor", [1.5, 4.0])
def test_catchup_factor_bounds_the_spacing(factor: float) -> None:
    fake = FakeClock()
    fake.stalls = {50: 0.1}
    _run(fake, _samples(300), catchup_factor=factor)
    published = np.array([at for _, _, at in fake.emitted])
    assert np.diff(published).min() == pytest.approx(DT / factor)


def test_long_stall_rebases_the_schedule() -> None:
    fake = FakeClock()
    fake.stalls = {100: 2.0}  # suspended for 2 s > max_lag_s
    pacer = _run(fake, _samples(300), max_lag_s=0.5)
    published = np.array([at for _, _, at in fake.emitted])
    due = np.array([d for _, d, _ in fake.emitted])
    assert len(published) == 300
    gaps = np.delete(np.diff(published), 99)
    np.testing.assert_allclose(gaps, DT, atol=1e-9)  # nominal right after the stall
    assert pacer.stats.rebases == 1
    assert pacer.stats.shifted_s == pytest.approx(2.0 - DT)
    assert np.all(np.diff(due) > 0)  # stamps stay increasing
    assert due[100] - due[99] == pytest.approx(2.0)  # the stamps show the gap


def test_oversleeping_does_not_accumulate_drift() -> None:
    fake = FakeClock()
    fake.overshoot_s = 0.0005  # every wait oversleeps 0.5 ms
    _run(fake, _samples(1000))
    published = np.array([at for _, _, at in fake.emitted])
    ideal = published[0] + np.arange(1000) * DT
    assert np.abs(published - ideal).max() < 0.001  # bounded, not 1000 * 0.5 ms


def test_stop_ends_the_replay() -> None:
    fake = FakeClock()
    fake.stop_after = 10
    pacer = _run(fake, _samples(100))
    assert pacer.stats.emitted == 10


def test_non_increasing_time_is_rejected() -> None:
    pacer = Pacer()
    pacer.slot(0.0, 0.0)
    with pytest.raises(ValueError, match="increase"):
        pacer.slot(0.0, 0.0)
    with pytest.raises(ValueError):
        Pacer(speed=0.0)
    with pytest.raises(ValueError):
        Pacer(catchup_factor=1.0)


def test_looped_stream_keeps_time_increasing_with_nominal_seam() -> None:
    stream = WristStream(
        times_s=np.arange(10, dtype=np.float64) * DT, positions_m=np.zeros((10, 3))
    )
    times = np.array([s.t_s for s in looped(stream, laps=3)])
    assert len(times) == 30
    np.testing.assert_allclose(np.diff(times), DT, rtol=1e-9)


def test_stream_and_chunk_samples() -> None:
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (3, 1))
    stream = WristStream(
        times_s=np.arange(3.0), positions_m=np.arange(9.0).reshape(3, 3), quats_wxyz=quats
    )
    samples = list(stream_samples(stream))
    assert samples[1] == Sample(1.0, (3.0, 4.0, 5.0), (1.0, 0.0, 0.0, 0.0))
    chunks = [(np.arange(2.0), np.zeros((2, 3))), (np.arange(2.0, 4.0), np.ones((2, 3)))]
    flat = list(chunk_samples(chunks))
    assert [s.t_s for s in flat] == [0.0, 1.0, 2.0, 3.0] and flat[3].position_m == (1, 1, 1)
