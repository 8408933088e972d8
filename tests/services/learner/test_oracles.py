"""Simulated humans behave as specified."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.learner.mintrl import NO_INPUT, REJECT
from kobo.services.learner.oracles import Oracle, OracleSpec, parse_oracle
from kobo.services.learner.tasks import kitchen as k
from kobo.services.learner.tasks import make_task
from kobo.services.learner.tasks import sorting as so


def test_parse() -> None:
    assert parse_oracle("advice:0.2") == OracleSpec("advice", 0.2)
    assert parse_oracle("reject") == OracleSpec("reject")
    assert parse_oracle("feedback") == OracleSpec("feedback", 1.0)
    for bad, message in [
        ("advise:1", "unknown oracle 'advise'"),
        ("advice:x", "not a number"),
        ("advice:1.5", "outside"),
        ("reject:0.5", "takes no probability"),
    ]:
        with pytest.raises(ValueError, match=message):
            parse_oracle(bad)


def test_wrong_advice_needs_hypotheses() -> None:
    with pytest.raises(ValueError, match="needs a task with hypotheses"):
        Oracle([OracleSpec("wrong-advice", 1.0)], make_task("kitchen"))


def test_correct_advice_with_probability_p() -> None:
    task = make_task("kitchen")
    oracle = Oracle([OracleSpec("advice", 0.3)], task)
    n = 5000
    s = np.full(n, task.initial_states[0])
    a_pi = np.zeros(n, dtype=np.int64)
    a_h = oracle.advice(s, a_pi, np.zeros(n, dtype=np.int64), np.random.default_rng(0))
    given = a_h != NO_INPUT
    assert np.mean(given) == pytest.approx(0.3, abs=0.02)
    assert task.optimal[s[given], a_h[given]].all()


def test_reject_disasters_only() -> None:
    task = make_task("kitchen")
    oracle = Oracle([OracleSpec("reject")], task)
    floor = k.encode(k.SHELF, (k.IN_ARM, k.ON_SHELF, k.NEAR_BOWL), (0, 0, 0))
    s = np.asarray([floor, floor])
    a_pi = np.asarray([k.POUR, k.GO_BOWL])
    a_h = oracle.advice(s, a_pi, np.zeros(2, dtype=np.int64), np.random.default_rng(0))
    assert a_h.tolist() == [REJECT, NO_INPUT]


def test_feedback_correct_with_probability_p() -> None:
    task = make_task("kitchen")
    oracle = Oracle([OracleSpec("feedback", 1.0)], task)
    s0 = int(task.initial_states[0])
    best = int(np.flatnonzero(task.optimal[s0])[0])
    worse = int(np.flatnonzero(task.available[s0] & ~task.optimal[s0])[0])
    f = oracle.feedback(
        np.asarray([s0, s0]),
        np.asarray([best, worse]),
        np.zeros(2, dtype=np.int64),
        np.random.default_rng(0),
    )
    assert f.tolist() == [1, -1]
    rare = Oracle([OracleSpec("feedback", 0.2)], task)
    n = 5000
    f = rare.feedback(
        np.full(n, s0), np.full(n, best), np.zeros(n, dtype=np.int64), np.random.default_rng(1)
    )
    assert np.mean(f == 1) == pytest.approx(0.2, abs=0.02) and set(np.unique(f)) == {0, 1}


def test_structure_advice_never_names_a_box() -> None:
    task = make_task("sorting")
    oracle = Oracle([OracleSpec("structure")], task)
    s = np.arange(12)
    a_h = oracle.advice(
        s, np.zeros(12, dtype=np.int64), np.zeros(12, dtype=np.int64), np.random.default_rng(0)
    )
    assert a_h[so.state(so.EMPTY, so.HOME)] == so.GO_OBJECT
    assert a_h[so.state(so.EMPTY, so.OBJECT)] == so.PICK_UP
    holding = s >= 4
    assert (a_h[holding] == NO_INPUT).all()


def test_wrong_advice_is_uncorrelated_with_weight() -> None:
    task = make_task("sorting")
    oracle = Oracle([OracleSpec("wrong-advice", 1.0)], task)
    rng = np.random.default_rng(0)
    n = 4000
    s = np.full(n, so.state(so.LOW, so.OBJECT))
    believed = rng.integers(2, size=n)  # rule xor colour: random with respect to the weight
    a_h = oracle.advice(s, np.zeros(n, dtype=np.int64), believed, rng)
    assert set(np.unique(a_h)) == {so.GO_BOX1, so.GO_BOX2}
    assert np.mean(a_h == so.GO_BOX2) == pytest.approx(0.5, abs=0.03)  # half of it is wrong


def test_rejection_has_priority_and_refusal_probability() -> None:
    task = make_task("kitchen")
    oracle = Oracle(
        [OracleSpec("advice", 1.0), OracleSpec("reject"), OracleSpec("refuse", 0.25)], task
    )
    floor = k.encode(k.SHELF, (k.IN_ARM, k.ON_SHELF, k.NEAR_BOWL), (0, 0, 0))
    a_h = oracle.advice(
        np.asarray([floor]),
        np.asarray([k.POUR]),
        np.zeros(1, dtype=np.int64),
        np.random.default_rng(0),
    )
    assert a_h.tolist() == [REJECT]
    accepts = oracle.accepts(8000, np.random.default_rng(1))
    assert np.mean(accepts) == pytest.approx(0.75, abs=0.02)
    assert Oracle([], task).accepts(10, np.random.default_rng(0)).all()
    assert Oracle([OracleSpec("subgoals")], task).subgoals


@pytest.mark.parametrize("spec", ["advice:1.0", "feedback:0.5"])
def test_omniscient_oracles_are_refused_in_sorting(spec: str) -> None:
    with pytest.raises(ValueError, match=r"structure.*wrong-"):
        Oracle([parse_oracle(spec)], make_task("sorting"))


def test_rl_bench_refuses_advice_in_sorting_with_one_line() -> None:
    from click.testing import CliRunner

    from kobo.services.learner.cli import rl

    result = CliRunner().invoke(rl, ["bench", "--task", "sorting", "--oracle", "advice:1.0"])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "structure" in lines[0] and "wrong-advice" in lines[0]
