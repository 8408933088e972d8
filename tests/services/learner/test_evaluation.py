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
