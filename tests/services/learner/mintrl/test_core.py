"""Each line of Alg. 3-6 and eq. 4.1 against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.learner.mintrl import NO_INPUT, REJECT, Confidence, MintBatch, MintConfig, Why
from kobo.services.learner.mintrl.core import combined_reward

I = np.asarray


def batch(n: int = 1, confidence: Confidence = Confidence.OFF, **kw: float) -> MintBatch:
    available = np.ones((3, 3), dtype=bool)
    available[2, 2] = False
    return MintBatch(n, available, MintConfig(gamma=0.9, confidence=confidence, **kw))  # type: ignore[arg-type]


def test_q_update_alg3_uses_alpha_one_over_visits() -> None:
    b = batch()
    b.q[0, 1] = [2.0, 5.0, 1.0]
    b.visits[0, 0] = 4  # alpha = 1/4
    b.q[0, 0, 1] = 1.0
    delta = b.update_q(I([0]), I([0]), I([1]), I([3.0]), I([1]), I([False]))
    # target = 3 + 0.9 * max(2, 5, 1) = 7.5; delta = 6.5; Q = 1 + 6.5 / 4
    assert delta[0] == pytest.approx(6.5)
    assert b.q[0, 0, 1] == pytest.approx(1.0 + 6.5 / 4)


def test_q_update_max_over_available_and_no_bootstrap_at_terminal() -> None:
    b = batch()
    b.q[0, 2] = [1.0, 0.5, 99.0]  # action 2 is unavailable in state 2
    b.visits[0, 0] = 1
    b.update_q(I([0]), I([0]), I([0]), I([0.0]), I([2]), I([False]))
    assert b.q[0, 0, 0] == pytest.approx(0.9)
    b.visits[0, 1] = 2
    b.update_q(I([0]), I([1]), I([0]), I([10.0]), I([2]), I([True]))
    assert b.q[0, 1, 0] == pytest.approx(5.0)


def test_q_update_before_visit_is_refused() -> None:
    with pytest.raises(ValueError, match="v\\(s\\) = 0"):
        batch().update_q(I([0]), I([0]), I([0]), I([1.0]), I([1]), I([False]))


def test_advice_update_alg4() -> None:
    b = batch()
    idx, s = I([0]), I([1])
    # rejection: A[s, a_pi] -= 1, nothing executed so no feedback term
    b.update_advice(idx, s, I([2]), I([REJECT]), I([2]), I([1]), I([False]))
    assert b.advice[0, 1].tolist() == [0.0, 0.0, -1.0]
    # suggestion a_h = 0 executed with feedback +1: A[s, 0] += 1 + 1
    b.update_advice(idx, s, I([2]), I([0]), I([0]), I([1]), I([True]))
    assert b.advice[0, 1].tolist() == [2.0, 0.0, -1.0]
    # no advice, a = a_pi = 1, feedback -1
    b.update_advice(idx, s, I([1]), I([NO_INPUT]), I([1]), I([-1]), I([True]))
    assert b.advice[0, 1].tolist() == [2.0, -1.0, -1.0]


def test_advice_for_unavailable_action_is_refused_without_change() -> None:
    b = batch()
    with pytest.raises(ValueError, match="not available"):
        b.update_advice(I([0]), I([2]), I([0]), I([2]), I([2]), I([0]), I([True]))
    assert not b.advice.any()


def test_select_follows_single_advice_argmax_with_beta_zero() -> None:
    b = batch(n=200)
    b.advice[:, 0, 2] = 1.0
    b.q[:, 0, 0] = 5.0  # Q disagrees; with beta = 0 the advice module wins (eq. 4.7)
    b.visits[:, 0] = 1  # epsilon = 1: irrelevant for a single argmax of A
    a, why = b.select(np.arange(200), np.zeros(200, dtype=np.int64), np.random.default_rng(0))
    assert (a == 2).all() and (why == Why.ADVICE).all()


def test_select_epsilon_greedy_when_advice_indifferent() -> None:
    n = 4000
    b = batch(n=n)
    b.q[:, 0, 1] = 1.0
    b.visits[:, 0] = 4  # epsilon = 1/sqrt(4) = 0.5
    a, why = b.select(np.arange(n), np.zeros(n, dtype=np.int64), np.random.default_rng(1))
    # P(a = 1) = (1 - eps) + eps / 3 = 2/3
    assert np.mean(a == 1) == pytest.approx(2 / 3, abs=0.03)
    assert np.mean(why == Why.EXPLORE) == pytest.approx(0.5, abs=0.03)
    greedy = b.select(np.arange(n), np.zeros(n, dtype=np.int64), np.random.default_rng(1), False)
    assert (greedy[0] == 1).all()


def test_select_ties_in_advice_broken_by_q() -> None:
    b = batch(n=500)
    b.advice[:, 0, [0, 1]] = 2.0
    b.q[:, 0] = [0.0, 3.0, 9.0]  # action 2 has best Q but is not among argmax A
    b.visits[:, 0] = 10**6  # epsilon ~ 0
    a, why = b.select(np.arange(500), np.zeros(500, dtype=np.int64), np.random.default_rng(2))
    assert (a == 1).all() and (why == Why.ADVICE_GREEDY).all()


def test_select_never_picks_unavailable_actions() -> None:
    b = batch(n=3000)
    b.visits[:, 2] = 1  # epsilon = 1: uniform over available actions
    a, _ = b.select(np.arange(3000), np.full(3000, 2), np.random.default_rng(3))
    assert set(np.unique(a)) == {0, 1}


def test_resolve_eq41() -> None:
    b = batch(n=3)
    rng = np.random.default_rng(0)
    idx, s = np.arange(3), np.zeros(3, dtype=np.int64)
    a_pi = I([0, 0, 0])
    a_h = I([NO_INPUT, REJECT, 2])
    a, executed, questioned = b.resolve(idx, s, a_pi, a_h, np.ones(3, dtype=bool), rng)
    assert a.tolist()[0] == 0 and a.tolist()[2] == 2
    assert executed.tolist() == [True, False, True]
    assert not questioned.any()  # beta = 0: every suggestion is followed


def test_robot_questions_non_optimal_advice_with_probability_beta() -> None:
    n = 2000
    b = batch(n=n, confidence=Confidence.HEURISTIC)
    b.beta[:] = 0.3
    b.q[:, 0] = [5.0, 1.0, 0.0]
    rng = np.random.default_rng(4)
    idx, s = np.arange(n), np.zeros(n, dtype=np.int64)
    a_pi = np.full(n, 1)  # not optimal -> the robot offers argmax Q = 0
    question, robot = b.questions(idx, s, a_pi, np.full(n, 2), rng)
    assert np.mean(question) == pytest.approx(0.3, abs=0.03)
    assert (robot == 0).all()
    a, _, _ = b.resolve(idx, s, a_pi, np.full(n, 2), np.zeros(n, dtype=bool), rng)
    assert (a == 2).all()  # refused: the human's action stands (Alg. 2 line 19)
    a, _, q = b.resolve(idx, s, a_pi, np.full(n, 2), np.ones(n, dtype=bool), rng)
    assert set(a[q]) == {0} and set(a[~q]) == {2}
    optimal_advice, _ = b.questions(idx, s, a_pi, np.zeros(n, dtype=np.int64), rng)
    assert not optimal_advice.any()  # optimal according to Q: never questioned


def test_heuristic_confidence_alg6() -> None:
    b = batch(confidence=Confidence.HEURISTIC, delta_beta=0.2, i_min=7)
    betas = []
    for _ in range(14):
        b.end_episode(I([0]))
        betas.append(round(float(b.beta[0]), 6))
    assert betas == [0.0] * 7 + [0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 1.0]


def test_state_confidence_grows_with_stable_greedy_set() -> None:
    b = batch(confidence=Confidence.STATE, state_window=4)
    idx, s = I([0]), I([0])

    def conf() -> float:
        return float(b.confidence(idx, s)[0])

    b.visits[0, 0] = 1
    b.update_q(idx, s, I([0]), I([1.0]), I([1]), I([True]))
    assert conf() == 0.0  # one action tried: nothing to compare
    b.visits[0, 0] = 2
    b.update_q(idx, s, I([1]), I([-1.0]), I([1]), I([True]))  # greedy set {0} unchanged
    assert conf() == pytest.approx(1 / 4)  # k = 1 (the first update changed the set)
    b.update_q(idx, s, I([1]), I([-1.0]), I([1]), I([True]))
    b.update_q(idx, s, I([0]), I([1.0]), I([1]), I([True]))
    assert conf() == pytest.approx(3 / 4)
    b.update_q(idx, s, I([2]), I([0.0]), I([1]), I([True]))
    assert conf() == 1.0
    b.update_q(idx, s, I([1]), I([50.0]), I([1]), I([True]))  # argmax flips -> reset
    assert conf() == 0.0


def test_off_confidence_is_zero() -> None:
    b = batch()
    b.end_episode(I([0]))
    assert b.confidence(I([0]), I([0])).tolist() == [0.0]


def test_combined_reward_pays_on_entering_subgoal() -> None:
    subgoal = np.asarray([False, True, True])
    r = combined_reward(I([0.0, 0.0, 100.0]), subgoal, I([0, 1, 0]), I([1, 2, 0]), eta=10.0)
    assert r.tolist() == [10.0, 0.0, 100.0]


def test_arrays_round_trip_and_validation() -> None:
    b = batch(n=2)
    b.q[1, 2, 0] = 3.5
    b.advice[0, 1, 1] = -2
    b.visits[1, 0] = 7
    c = MintBatch.from_arrays(b.to_arrays(), b.config)
    for name in ("q", "advice", "visits", "beta", "stable", "tries", "episodes"):
        assert np.array_equal(getattr(b, name), getattr(c, name))
    arrays = b.to_arrays()
    del arrays["advice"]
    with pytest.raises(ValueError, match="missing table 'advice'"):
        MintBatch.from_arrays(arrays, b.config)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="gamma"):
        MintConfig(gamma=1.5)
