"""Belief (eq. 3.12-3.13), prediction, bad-sample gate and persistence of one subject."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kobo.scenarios.pickplace import LAYOUT, pickplace_stream
from kobo.services.perception import Perception, StateError, TrackerConfig
from kobo.services.perception.belief import _belief_scalar, _belief_vectorised, belief_update

from .synthetic import reach_and_stop

GOALS = np.array([LAYOUT.position(g) for g in ("D", "E", "B", "C")])
START = LAYOUT.position("A")


def test_belief_update_matches_a_hand_computation() -> None:
    goals = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    o_prev = np.zeros(3)
    o_t = np.array([0.01, 0.0, 0.0])  # moved 1 cm towards goal 0
    b, loglik = belief_update(
        np.array([0.5, 0.5]), np.array([0.5, 0.5]), 0.0, o_prev, o_t, 1.0, 0.01, goals, 1e-2
    )
    var = 1e-2 * 0.01
    # o_hat_0 = o_t exactly; o_hat_1 = (0, 0.01, 0): residual^2 = 2e-4
    lik = np.exp(-np.array([0.0, 2e-4]) / (2 * var)) / (2 * math.pi * var) ** 1.5
    np.testing.assert_allclose(np.exp(loglik), lik, rtol=1e-9)
    np.testing.assert_allclose(b, lik / lik.sum(), rtol=1e-9)


@pytest.mark.parametrize("capture_m", [0.0, 0.05])
def test_scalar_and_vectorised_belief_paths_agree(capture_m: float) -> None:
    rng = np.random.default_rng(1)
    for k in (1, 3, 8):
        goals = rng.uniform(-0.3, 0.3, (k, 3))
        goals[0] = [0.01, 0.0, 0.0]  # one goal inside the capture radius
        belief = rng.dirichlet(np.ones(k))
        prior = np.zeros(k) if k == 1 else rng.dirichlet(np.ones(k))
        prior[0] = 0.0 if k > 1 else 1.0  # a zero prior entry must not warn or NaN
        args = (belief, prior, 0.02, (0.0, 0.0, 0.0), (0.004, -0.001, 0.002), 0.7, 1 / 150)
        b1, l1 = _belief_scalar(*args, goals, 2.4e-3, capture_m)
        b2, l2 = _belief_vectorised(*args, goals, 2.4e-3, capture_m)
        np.testing.assert_allclose(b1, b2, rtol=1e-10, atol=1e-300)
        np.testing.assert_allclose(l1, l2, rtol=1e-12)
        assert abs(b1.sum() - 1.0) < 1e-12


@pytest.mark.parametrize("goal", range(4))
@pytest.mark.parametrize("seed", [0, 1])
def test_belief_converges_to_the_true_goal_before_half_way(goal: int, seed: int) -> None:
    times, noisy, clean = reach_and_stop(
        [START, GOALS[goal]], move_s=0.9, stop_s=0.2, noise_m=0.01, seed=seed
    )
    p = Perception()
    p.seed_goals(GOALS)
    total = np.linalg.norm(GOALS[goal] - START)
    converged_at = None
    for t, x, c in zip(times, noisy, clean, strict=True):
        u = p.update(float(t), x)
        ok = u.most_likely == p.goal_ids[goal] and u.probabilities[goal] > 0.9
        if ok and converged_at is None:
            converged_at = np.linalg.norm(c - START) / total
        elif not ok and np.linalg.norm(c - START) / total < 0.95:
            converged_at = None  # must stay converged, not flicker past it
    assert converged_at is not None and converged_at < 0.5


def test_nan_teleport_and_stale_samples_are_rejected_and_change_nothing() -> None:
    times, noisy, _ = reach_and_stop([START, *GOALS, START], noise_m=0.01, seed=7)
    clean_run = Perception()
    for t, x in zip(times, noisy, strict=True):
        clean_run.update(float(t), x)
    dirty_run = Perception()
    rng = np.random.default_rng(0)
    injected = {"nan": 0, "teleport": 0, "stale": 0}
    for i, (t, x) in enumerate(zip(times, noisy, strict=True)):
        u = dirty_run.update(float(t), x)
        assert u.accepted
        if i % 37 == 5:
            kind = ("nan", "teleport", "stale")[int(rng.integers(3))]
            bad_t, bad_x = float(t) + 1e-4, x.copy()
            if kind == "nan":
                bad_x[int(rng.integers(3))] = np.nan
            elif kind == "teleport":
                bad_x = bad_x + np.array([1.5, 0.0, 0.0])
            else:
                bad_t = float(t) - 0.5
            r = dirty_run.update(bad_t, bad_x)
            assert not r.accepted and r.rejection == kind
            injected[kind] += 1
    assert dirty_run.to_bytes() == clean_run.to_bytes()
    np.testing.assert_array_equal(dirty_run.belief, clean_run.belief)
    s = dirty_run.stats
    assert (s.rejected_nan, s.rejected_teleport, s.rejected_stale) == (
        injected["nan"],
        injected["teleport"],
        injected["stale"],
    )
    assert s.accepted == len(times) == clean_run.stats.accepted
    assert dirty_run.update(float(times[-1]) + 1.0, [np.inf, 0.0, 0.0]).rejection == "nan"


def test_a_long_gap_allows_a_distant_sample_and_restarts_the_window() -> None:
    p = Perception()
    times, noisy, _ = reach_and_stop([START], stop_s=0.5, noise_m=0.0)
    for t, x in zip(times, noisy, strict=True):
        p.update(float(t), x)
    assert p.update(float(times[-1]) + 1.0, START + np.array([2.0, 0.0, 0.0])).accepted
    assert p.stats.window_resets == 1
    # a marker that jumps 1 m and stays there: rejected until 5 m/s * gap admits it, then
    # the window restarts instead of seeing a 1 m step as velocity
    here = START + np.array([2.0, 0.0, 0.0])
    t = float(times[-1]) + 1.0
    verdicts = []
    for i in range(1, 60):
        u = p.update(t + i / 150.0, here + np.array([0.0, 1.0, 0.0]))
        verdicts.append(u.rejection)
    first_ok = verdicts.index("")
    assert set(verdicts[:first_ok]) == {"teleport"} and 20 < first_ok < 35
    assert p.stats.window_resets == 2
    assert np.linalg.norm(u.velocity_m_s) < 1e-9


def test_goals_transitions_and_stays_are_learned_from_a_stream() -> None:
    scenario = pickplace_stream(3, 60.0)
    p = Perception()
    stream = scenario.sampled.stream
    for t, x in zip(stream.times_s, stream.positions_m, strict=True):
        p.update(float(t), x)
    g = p.goals
    nearest = {
        name: int(np.argmin(np.linalg.norm(g.means_m - pos, axis=1)))
        for name, pos in scenario.goals_m.items()
    }
    for name, pos in scenario.goals_m.items():
        assert np.linalg.norm(g.means_m[nearest[name]] - pos) < 0.05
    P = p.transition_matrix
    # the task always goes B -> C and C -> D or E
    assert P[nearest["B"], nearest["C"]] > 0.9
    assert P[nearest["C"], nearest["D"]] + P[nearest["C"], nearest["E"]] > 0.9
    assert 0.4 < p.dwell_s < 2.5
    # stays are learned per goal: assembling at B (1.5-2.5 s) outlasts grasping at D/E/C
    stay = {name: p.dwell_by_goal_s[p.goal_ids[i]] for name, i in nearest.items()}
    assert stay["B"] > 1.2 and max(stay["D"], stay["E"], stay["C"]) < 1.1


def test_predictions_carry_times_and_head_for_the_believed_goal() -> None:
    goal = 2  # B
    times, noisy, clean = reach_and_stop([START, GOALS[goal]], move_s=1.0, noise_m=0.005)
    p = Perception(TrackerConfig(seed=3))
    p.seed_goals(GOALS)
    half = next(i for i, c in enumerate(clean) if np.linalg.norm(c - START) > 0.2)
    for t, x in zip(times[:half], noisy[:half], strict=True):
        p.update(float(t), x)
    stamp = float(times[half - 1])
    particles, ptimes = p.predict(stamp + 0.01, m_particles=200, s_steps=30, dt_s=0.05)
    assert particles.shape == (200, 30, 3)
    np.testing.assert_allclose(ptimes, stamp + 0.01 + 0.05 * np.arange(1, 31))
    closest = np.linalg.norm(particles - GOALS[goal], axis=2).min(axis=1)  # (M,)
    assert np.mean(closest < 0.05) > 0.8
    with pytest.raises(ValueError, match="m_particles"):
        p.predict(stamp, m_particles=0)


def test_resting_particles_move_on_to_the_likely_next_goal() -> None:
    p = Perception(TrackerConfig(seed=4))
    transitions = np.array(
        [[0, 0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0.5, 0.5, 0, 0]], dtype=float
    )
    p.seed_goals(GOALS, transitions=transitions)
    times, noisy, _ = reach_and_stop([GOALS[2]], stop_s=0.6, noise_m=0.005)  # rest at B
    for t, x in zip(times, noisy, strict=True):
        u = p.update(float(t), x)
    assert u.at_goal == p.goal_ids[2]
    assert u.most_likely == p.goal_ids[3]  # belief is about the next goal: C
    particles, _ = p.predict(m_particles=100, s_steps=30, dt_s=0.05)

    # within 1.5 s: finish the stay at B, reach C (0.42 m), stay there
    def closest(goal: int) -> np.ndarray:
        return np.asarray(np.linalg.norm(particles - GOALS[goal], axis=2).min(axis=1))

    assert np.mean(closest(3) < 0.06) > 0.8
    assert np.mean((closest(0) > 0.1) & (closest(1) > 0.1)) > 0.9


def test_without_goals_particles_extrapolate_the_velocity() -> None:
    p = Perception(TrackerConfig(seed=5))
    v = np.array([0.3, 0.0, 0.0])
    for i in range(60):
        p.update(10.0 + i / 150.0, START + v * i / 150.0)
    particles, _ = p.predict(m_particles=50, s_steps=10, dt_s=0.1)
    mean_end = particles[:, -1].mean(axis=0)
    expected = START + v * (59 / 150.0 + 1.0)
    assert np.linalg.norm(mean_end - expected) < 0.02
    with pytest.raises(ValueError, match="no accepted"):
        Perception().predict()


def test_state_round_trips_and_bad_files_are_named(tmp_path: pytest.TempPathFactory) -> None:
    scenario = pickplace_stream(5, 30.0)
    p = Perception()
    stream = scenario.sampled.stream
    for t, x in zip(stream.times_s, stream.positions_m, strict=True):
        p.update(float(t), x)
    path = tmp_path / "s.perception.msgpack"  # type: ignore[operator]
    p.save(path)
    q = Perception()
    q.load(path)
    assert q.to_bytes() == p.to_bytes()
    np.testing.assert_array_equal(q.goals.means_m, p.goals.means_m)
    np.testing.assert_array_equal(q.transition_matrix, p.transition_matrix)
    assert q.goal_ids == p.goal_ids and q.dwell_s == p.dwell_s
    assert q.dwell_by_goal_s == p.dwell_by_goal_s and len(p.dwell_by_goal_s) >= 4
    path.write_bytes(b"\x93garbage")
    with pytest.raises(StateError, match=str(path)):
        q.load(path)
    with pytest.raises(StateError, match="cannot read"):
        q.load(tmp_path / "missing.msgpack")  # type: ignore[operator]


def test_a_never_seen_transition_can_still_win_the_belief() -> None:
    # learned: D -> B always; now the person goes D -> E (P[D, E] = 0 by eq. 3.14)
    transitions = np.array(
        [[0, 0, 1, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0.5, 0.5, 0, 0]], dtype=float
    )
    times, noisy, clean = reach_and_stop([GOALS[0], GOALS[1]], move_s=0.9, noise_m=0.01)
    p = Perception()
    p.seed_goals(GOALS, transitions=transitions)
    total = np.linalg.norm(GOALS[1] - GOALS[0])
    settled = None
    for t, x, c in zip(times, noisy, clean, strict=True):
        u = p.update(float(t), x)
        progress = np.linalg.norm(c - GOALS[0]) / total
        if u.at_goal == p.goal_ids[0]:
            assert u.most_likely == p.goal_ids[2]  # resting at D: B is expected next
        if u.most_likely == p.goal_ids[1] and settled is None:
            settled = progress
        elif u.most_likely != p.goal_ids[1] and 0.0 < progress < 0.95:
            settled = None
    assert settled is not None and settled < 0.5
    # learned by eq. 3.15: the seeded row is worth 10 counts, n = 11 > 1 / beta
    assert p.transition_matrix[0, 1] == pytest.approx(0.1)
