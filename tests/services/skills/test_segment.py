"""Motion segmentation by speed on a noisy wrist stream."""

from __future__ import annotations

import numpy as np

from kobo.services.skills.config import SkillsConfig
from kobo.services.skills.segment import MotionSegmenter


def test_finds_each_motion_under_marker_noise() -> None:
    rng = np.random.default_rng(0)
    rate = 150.0
    pieces = []
    pos = np.zeros(3)
    for goal in (np.array([0.4, 0.1, 0.2]), np.zeros(3), np.array([0.0, 0.4, 0.3])):
        pieces.append(np.repeat(pos[None], int(0.8 * rate), axis=0))  # rest
        s = np.linspace(0, 1, int(1.2 * rate))
        profile = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum jerk
        pieces.append(pos + np.outer(profile, goal - pos))
        pos = goal
    pieces.append(np.repeat(pos[None], int(0.8 * rate), axis=0))
    path = np.concatenate(pieces)
    drift = np.cumsum(rng.normal(0, 0.0005, path.shape), axis=0)
    drift -= np.linspace(0, 1, path.shape[0])[:, None] * drift[-1]  # bounded slow drift
    noisy = path + rng.normal(0, 0.002, path.shape) + 0.01 * drift / max(np.abs(drift).max(), 1e-9)
    seg = MotionSegmenter(0.10, 0.05, 0.25, 0.2, 0.3)
    kinds, ends = [], []
    for i, p in enumerate(noisy):
        ev = seg.push(i / rate, p)
        if ev is not None and ev.kind != "update":
            kinds.append(ev.kind)
            if ev.kind == "end":
                ends.append(ev)
    assert kinds == ["start", "end"] * 3
    goals = (np.array([0.4, 0.1, 0.2]), np.zeros(3), np.array([0.0, 0.4, 0.3]))
    for k, (ev, goal) in enumerate(zip(ends, goals, strict=True)):
        reach_end_s = 0.8 + 1.2 + k * 2.0
        assert ev.times_s[-1] >= reach_end_s + 0.2  # the hold at the goal is kept
        assert np.linalg.norm(ev.positions_m[-1] - goal) < 0.05
        # The 1.2 s reach, plus the kept hold (0.25 s) and up to a speed window's lag.
        assert 1.2 < ev.times_s[-1] - ev.times_s[0] < 1.6 + 0.25 + 0.2
        hold = ev.positions_m[ev.times_s > ev.times_s[-1] - 0.25]
        assert hold.shape[0] > 10 and np.all(np.linalg.norm(hold - goal, axis=1) < 0.05)


def test_white_marker_noise_at_rest_starts_no_motion() -> None:
    # 1 cm of white noise at 150 Hz: the two-point speed over the window read it as
    # faster than 0.2 m/s on about 5 % of the samples, each a spurious motion start (an
    # activation, a robot response) at a hand that does not move.
    rng = np.random.default_rng(1)
    rate = 150.0
    seg = MotionSegmenter(0.2, 0.15, 0.25, 0.2, 0.3)
    rest = rng.normal(0.0, 0.01, (int(60 * rate), 3))
    events = [seg.push(i / rate, p) for i, p in enumerate(rest)]
    assert [e.kind for e in events if e is not None] == []


def test_a_slow_reach_begins_where_the_hand_left_rest() -> None:
    # 39 cm in 2.5 s (smoothstep, 6 mm white noise at 60 Hz): the speed crosses 0.2 m/s
    # half a second in, and a motion begun at that sample's window missed up to a
    # fifth of the path. Looking back to the last sample slower than 0.1 m/s finds the
    # rest.
    rate = 60.0
    u = np.arange(0.0, 2.5, 1.0 / rate) / 2.5
    reach = np.outer(u * u * (3.0 - 2.0 * u), [0.3, 0.25, 0.0])
    clean = np.concatenate([np.zeros((60, 3)), reach, np.repeat(reach[-1:], 60, 0)])

    def begin_s(lookback_s: float, seed: int) -> float:
        path = clean + np.random.default_rng(seed).normal(0.0, 0.006, clean.shape)
        seg = MotionSegmenter(0.2, 0.15, 0.25, 0.2, 0.3, rest_speed_m_s=0.1, lookback_s=lookback_s)
        events = [seg.push(i / rate, p) for i, p in enumerate(path)]
        starts = [e for e in events if e is not None and e.kind == "start"]
        assert len(starts) == 1 and events[-1] is None
        return float(starts[0].times_s[0]) - 1.0  # the reach starts after 1 s of rest

    for seed in range(5):
        assert -0.3 < begin_s(1.0, seed) < 0.35
        assert begin_s(0.0, seed) > 0.45  # the crossing sample's window alone


def test_a_noisy_dip_below_the_rest_speed_does_not_begin_a_slow_reach_late() -> None:
    # 3 s for 39 cm under 6 mm of white noise at 60 Hz: the speed hovers near the rest speed
    # for most of a second and dips below it for a sample or two. The look back ends at a
    # run of slow samples (rest_hold_s), not at the last slow one.
    rate = 60.0
    u = np.arange(0.0, 3.0, 1.0 / rate) / 3.0
    reach = np.outer(u * u * (3.0 - 2.0 * u), [0.3, 0.25, 0.0])
    clean = np.concatenate([np.zeros((60, 3)), reach, np.repeat(reach[-1:], 60, 0)])

    def latest_begin_s(rest_hold_s: float) -> float:
        latest = -np.inf
        for seed in range(40):
            path = clean + np.random.default_rng(seed).normal(0.0, 0.006, clean.shape)
            seg = MotionSegmenter(
                0.2, 0.15, 0.25, 0.2, 0.3, rest_speed_m_s=0.1, lookback_s=1.0,
                rest_hold_s=rest_hold_s,
            )  # fmt: skip
            events = [seg.push(i / rate, p) for i, p in enumerate(path)]
            starts = [e for e in events if e is not None and e.kind == "start"]
            assert len(starts) == 1
            latest = max(latest, float(starts[0].times_s[0]) - 1.0)  # the reach starts at 1 s
        return latest

    assert SkillsConfig().motion_rest_hold_s > 0.0
    assert latest_begin_s(SkillsConfig().motion_rest_hold_s) < 0.55  # 0.48 s: 7 % of the path
    assert latest_begin_s(0.0) > 0.8  # the last slow sample: 0.92 s, 23 % of the path


def test_the_look_back_begins_a_brisk_reach_at_its_rest_not_far_into_it() -> None:
    rate = 150.0
    s = np.linspace(0.0, 1.0, int(1.0 * rate))
    reach = np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, [0.4, 0.1, 0.2])
    path = np.concatenate([np.zeros((150, 3)), reach, np.repeat(reach[-1:], 150, 0)])
    path = path + np.random.default_rng(0).normal(0.0, 0.002, path.shape)
    begins = []
    for lookback_s in (0.0, 1.0):
        seg = MotionSegmenter(0.2, 0.15, 0.25, 0.2, 0.3, rest_speed_m_s=0.1, lookback_s=lookback_s)
        events = [seg.push(i / rate, p) for i, p in enumerate(path)]
        begins.append(next(e for e in events if e is not None and e.kind == "start").times_s[0])
    # The reach starts at 1.0 s: found a little earlier, never far into the rest.
    assert 0.9 <= begins[1] <= begins[0] <= 1.05


def test_out_of_order_samples_ignored() -> None:
    seg = MotionSegmenter(0.1, 0.05, 0.25, 0.2, 0.3)
    assert seg.push(1.0, (0, 0, 0)) is None
    assert seg.push(0.5, (5, 5, 5)) is None
    assert not seg.moving


def test_non_finite_samples_never_enter_a_motion() -> None:
    # A NaN sample inside a motion would reach the decision and the robot trajectory.
    seg = MotionSegmenter(0.1, 0.05, 0.25, 0.2, 0.3)
    rate = 100.0
    path = np.concatenate(
        [np.zeros((50, 3)), np.outer(np.linspace(0.0, 0.5, 100), [1.0, 0.0, 0.0])]
    )
    path = np.concatenate([path, np.repeat(path[-1:], 60, axis=0)])
    events = []
    for i, p in enumerate(path):
        if i in (70, 71, 120):
            assert seg.push(i / rate, (np.nan, 0.0, 0.0)) is None
            assert seg.push(i / rate + 0.001, (0.0, np.inf, 0.0)) is None
            continue
        ev = seg.push(i / rate, p)
        if ev is not None:
            events.append(ev)
    assert [e.kind for e in events if e.kind != "update"] == ["start", "end"]
    assert all(np.all(np.isfinite(e.positions_m)) for e in events)
