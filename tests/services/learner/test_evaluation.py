"""Experiments: thresholds, summary statistics and the qualitative results R6-R9 (small)."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.learner.evaluation import Experiment, ExperimentResult, run_experiment
from kobo.services.learner.mintrl import Confidence
from kobo.services.learner.oracles import parse_oracle


def run(
    task: str,
    *oracles: str,
    confidence: str = "off",
    runs: int = 20,
    episodes: int = 60,
    seed: int = 0,
) -> ExperimentResult:
    return run_experiment(
        Experiment(
            task=task,
            oracles=tuple(parse_oracle(o) for o in oracles),
            confidence=Confidence(confidence),
            runs=runs,
            episodes=episodes,
            seed=seed,
        )
    )


def test_episodes_to_threshold_and_summary() -> None:
    result = run("sorting", runs=3, episodes=4)
    rewards = np.asarray([[0.0, 10.0, 10.0, 10.0], [0.0, 0.0, 0.0, 9.0], [10.0, 0.0, 0.0, 0.0]])
    fixed = ExperimentResult(
        experiment=result.experiment,
        params=result.params,
        rewards=rewards,
        confidence=np.zeros_like(rewards),
        threshold=10.0,
        seconds=0.0,
    )
    assert fixed.episodes_to_threshold.tolist() == [2, -1, 1]
    summary = fixed.summary()
    assert summary["median"] == 1.5 and summary["never"] == 1 and summary["median_all"] == 2.0
    data = fixed.to_json()
    assert set(data) >= {"settings", "episodes_to_threshold", "curve"}
    assert data["curve"] == pytest.approx([10 / 3, 10 / 3, 10 / 3, 19 / 3], abs=1e-3)


def test_same_seed_same_result_and_progress_is_reported() -> None:
    seen: list[int] = []
    a = run_experiment(
        Experiment(task="sorting", runs=5, episodes=6, seed=3), lambda e, n, r: seen.append(e)
    )
    b = run("sorting", runs=5, episodes=6, seed=3)
    assert np.array_equal(a.rewards, b.rewards)
    assert seen == [1, 2, 3, 4, 5, 6]


def test_correct_advice_speeds_up_the_kitchen() -> None:
    advice = run("kitchen", "advice:1", episodes=40).summary()
    none = run("kitchen", episodes=40).summary()
    median = advice["median"]
    assert advice["never"] == 0 and median is not None and median < 15
    assert none["never"] > 10  # without input the kitchen needs ~100 episodes


def test_sorting_learns_without_input_and_confidence_counters_wrong_advice() -> None:
    none = run("sorting", runs=40).summary()
    median = none["median"]
    assert none["never"] == 0 and median is not None and 8 <= median <= 25
    wrong = run("sorting", "wrong-advice:1", runs=40).summary()
    confident = run("sorting", "wrong-advice:1", confidence="heuristic", runs=40).summary()
    assert wrong["never"] >= 4  # following the colour rule keeps some seeds from 100 %
    assert confident["never"] == 0


def test_both_evaluations_are_reported_and_never_change_training() -> None:
    shared = run_experiment(Experiment(task="sorting", runs=6, episodes=8, seed=4))
    greedy = run_experiment(Experiment(task="sorting", runs=6, episodes=8, seed=4, eval_policy="q"))
    # the policy evaluated (or how) draws from its own stream: training is the same
    assert np.array_equal(shared.evaluations["q"], greedy.evaluations["q"])
    assert np.array_equal(shared.evaluations["shared"], greedy.evaluations["shared"])
    assert np.array_equal(greedy.rewards, greedy.evaluations["q"])
    data = shared.to_json()
    assert set(data["evaluations"]) == {"shared", "q"}  # type: ignore[arg-type]
    assert data["evaluations"]["q"]["curve"] == pytest.approx(  # type: ignore[index]
        list(shared.evaluations["q"].mean(axis=0)), abs=1e-3
    )


def test_user_defined_subgoals_match_the_tasks_own_and_speed_up_the_kitchen() -> None:
    from kobo.services.learner.subgoals import parse_subgoal, subgoal_masks
    from kobo.services.learner.tasks import make_task

    kitchen = make_task("kitchen")
    goals = [parse_subgoal("bowl=SUGAR"), parse_subgoal("bowl=LEMON-JUICE")]
    masks = subgoal_masks(kitchen, goals)
    assert np.array_equal(masks.any(axis=0), kitchen.subgoal_states)
    with pytest.raises(ValueError, match="never 'SALT'"):
        subgoal_masks(kitchen, [parse_subgoal("bowl=SALT")])
    with pytest.raises(ValueError, match="no state variable 'colour'"):
        subgoal_masks(kitchen, [parse_subgoal("colour=red")])
    own = tuple(tuple(g.items()) for g in goals)
    base = run("kitchen", runs=10, episodes=120, seed=5)
    defined = run_experiment(
        Experiment(task="kitchen", runs=10, episodes=120, seed=5, subgoals=own)
    )
    assert defined.rewards[:, 60:].mean() > base.rewards[:, 60:].mean()


def test_state_modification_undoes_known_wrong_steps() -> None:
    from kobo.services.learner.oracles import Oracle, OracleSpec
    from kobo.services.learner.tasks import make_task
    from kobo.services.learner.tasks import sorting as so

    task = make_task("sorting")
    oracle = Oracle([OracleSpec("modify", 1.0)], task)
    home = so.state(so.EMPTY, so.HOME)
    s = np.asarray([home, home, so.state(so.LOW, so.OBJECT)])
    a = np.asarray([so.GO_BOX1, so.GO_OBJECT, so.GO_BOX2])  # wrong, right, a box choice
    s2 = np.asarray([so.state(so.EMPTY, so.BOX1), so.state(so.EMPTY, so.OBJECT), 7])
    done = np.zeros(3, dtype=bool)
    after = oracle.modify(s, a, s2, np.ones(3, dtype=bool), done, np.random.default_rng(0))
    # structure mistakes are undone (eq. 4.5: s_h = s); the box choice is not known to anyone
    assert after.tolist() == [home, so.state(so.EMPTY, so.OBJECT), 7]
    result = run("sorting", "structure", "modify:1", runs=10, episodes=20)
    assert result.rewards.shape == (10, 20)
