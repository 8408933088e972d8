"""The live learner: phases of Alg. 2, eq. 4.1 decisions, bad input, persistence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kobo.services.learner.choices import KITCHEN, SORTING
from kobo.services.learner.mintrl import Confidence, MintConfig
from kobo.services.learner.session import BadInputError, LiveLearner, Phase
from kobo.services.learner.store import load_learner, save_learner
from kobo.services.learner.tasks import make_task
from kobo.services.learner.tasks import sorting as so


def sorting(confidence: Confidence = Confidence.OFF, seed: int = 0) -> LiveLearner:
    return LiveLearner(
        make_task("sorting"), SORTING, MintConfig(gamma=0.9, confidence=confidence), seed=seed
    )


def test_suggestion_is_executed_and_learned() -> None:
    live = sorting()
    p = live.propose()
    assert p.state == so.state(so.EMPTY, so.HOME) and p.available == (1, 2, 3)
    assert live.advise("suggest", so.GO_OBJECT) is None
    d = live.execute()
    assert (d.action, d.source, d.next_state) == (
        so.GO_OBJECT,
        "human",
        so.state(so.EMPTY, so.OBJECT),
    )
    assert live.learn(feedback=1) is None
    # Alg. 4: +1 for the suggestion, +1 for the feedback
    assert live.learner.advice[0, p.state, so.GO_OBJECT] == 2.0
    assert live.state == so.state(so.EMPTY, so.OBJECT) and live.step == 1


def test_rejection_executes_nothing_and_lowers_advice() -> None:
    live = sorting()
    p = live.propose()
    live.advise("reject")
    d = live.execute()
    assert d.action == -1 and d.next_state == p.state
    q_before = live.learner.q.copy()
    live.learn()
    assert live.learner.advice[0, p.state, p.action] == -1.0
    assert np.array_equal(live.learner.q, q_before) and live.state == p.state


def test_no_input_executes_the_proposal() -> None:
    live = sorting()
    p = live.propose()
    live.advise("dont_know")
    assert live.execute().action == p.action


def test_bad_input_is_refused_without_changing_tables() -> None:
    live = sorting()
    q, a = live.learner.q.copy(), live.learner.advice.copy()
    with pytest.raises(BadInputError, match="not expected now"):
        live.advise("suggest", 1)  # no proposal yet: outside the advice window
    live.propose()
    with pytest.raises(BadInputError, match="unknown action id 17"):
        live.advise("suggest", 17)
    with pytest.raises(BadInputError, match="PICK-UP is not available"):
        live.advise("suggest", so.PICK_UP)
    with pytest.raises(BadInputError, match="not advice"):
        live.advise("feedback")
    with pytest.raises(BadInputError, match="not expected now"):
        live.learn(1)
    assert np.array_equal(q, live.learner.q) and np.array_equal(a, live.learner.advice)
    assert live.phase is Phase.ADVICE


def test_robot_questions_advice_against_its_q_function() -> None:
    live = sorting(Confidence.HEURISTIC)
    live.learner.beta[:] = 1.0
    s = so.state(so.EMPTY, so.HOME)
    live.learner.q[0, s] = [0.0, 5.0, -1.0, -1.0, 0.0, 0.0]
    live.propose()
    question = live.advise("suggest", so.GO_BOX1)
    assert question is not None and question.robot_actions == (so.GO_OBJECT,)
    assert question.message.startswith("I am not sure if it is a good idea to do GO-TO-BOX1")
    assert (
        "I think it is better to do GO-TO-OBJECT" in question.message and "Q(" in question.message
    )
    live.answer(accept=True)
    d = live.execute()
    assert d.action == so.GO_OBJECT and d.source == "robot_questioned"
    live.learn()
    # refused: the person's action stands
    live2 = sorting(Confidence.HEURISTIC)
    live2.learner.beta[:] = 1.0
    live2.learner.q[0, s] = [0.0, 5.0, -1.0, -1.0, 0.0, 0.0]
    live2.propose()
    assert live2.advise("suggest", so.GO_BOX2) is not None
    with pytest.raises(BadInputError, match="not one the robot offered"):
        live2.answer(accept=True, choice=so.GO_BOX1)
    live2.answer(accept=False)
    assert live2.execute().action == so.GO_BOX2


def test_episode_ends_and_state_modification() -> None:
    live = sorting()
    for action in (so.GO_OBJECT, so.PICK_UP):
        live.propose()
        live.advise("suggest", action)
        live.execute()
        assert live.learn() is None
    weight = live.state // 4
    box = so.GO_BOX1 if weight == so.LOW else so.GO_BOX2
    live.propose()
    live.advise("suggest", box)
    live.execute()
    live.learn()
    live.propose()
    live.advise("suggest", so.DROP)
    d = live.execute()
    assert d.reward == 10.0
    ended = live.learn()
    assert ended is not None and ended.outcome == "success" and ended.total_reward == 10.0
    assert ended.steps == 4 and live.episode == 1 and live.step == 0
    # eq. 4.5: the person moves the world to a state of their choice
    live.propose()
    live.advise("suggest", so.GO_OBJECT)
    live.execute()
    live.learn(state_override=so.state(so.EMPTY, so.BOX2))
    assert live.state == so.state(so.EMPTY, so.BOX2)


def test_kitchen_subgoal_reward_is_added() -> None:
    task = make_task("kitchen")
    live = LiveLearner(task, KITCHEN, MintConfig(gamma=0.9), subgoals=True, seed=1)
    from kobo.services.learner.tasks import kitchen as k

    live.start_episode(k.encode(k.BOWL, (k.IN_ARM, k.ON_SHELF, k.ON_SHELF), (0, 0, 0)))
    live.propose()
    live.advise("suggest", k.POUR)
    d = live.execute()
    assert d.reward == 10.0 and d.reward_mdp == 0.0  # eta * r_sg with eta = 10


def test_store_round_trip(tmp_path: Path) -> None:
    live = sorting()
    live.propose()
    live.advise("suggest", so.GO_OBJECT)
    live.execute()
    live.learn(1)
    path = tmp_path / "learner" / "sorting.npz"
    save_learner(path, live.learner, "sorting")
    config = live.learner.config
    loaded = load_learner(path, "sorting", config)
    assert loaded is not None
    assert np.array_equal(loaded.q, live.learner.q) and np.array_equal(
        loaded.advice, live.learner.advice
    )
    assert np.array_equal(loaded.visits, live.learner.visits)
    resumed = LiveLearner(make_task("sorting"), SORTING, config, learner=loaded)
    assert resumed.learner.advice[0, so.state(so.EMPTY, so.HOME), so.GO_OBJECT] == 2.0
    assert load_learner(tmp_path / "missing.npz", "sorting", config) is None
    with pytest.raises(ValueError, match="holds a 'sorting' learner, not 'kitchen'"):
        load_learner(path, "kitchen", config)
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a learner state file"):
        load_learner(tmp_path / "junk.npz", "sorting", config)
