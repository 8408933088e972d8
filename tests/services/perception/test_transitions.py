"""Goal transitions: counts (eq. 3.14) and exponential decay (eq. 3.15) by hand."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.perception.transitions import TransitionModel


def test_counts_then_decay_match_a_hand_computation() -> None:
    beta = 0.25
    model = TransitionModel(beta)
    model.sync((10, 11, 12))  # goals A, B, C with stable ids
    A, B, C = 10, 11, 12
    # unseen rows: uniform over the other goals
    np.testing.assert_allclose(model.row(A), [0.0, 0.5, 0.5])
    expected: list[tuple[int, list[float]]] = [
        # n = 1..4: 1/n >= beta, so P is the frequency of eq. 3.14
        (B, [0.0, 1.0, 0.0]),
        (B, [0.0, 1.0, 0.0]),
        (C, [0.0, 2 / 3, 1 / 3]),
        (B, [0.0, 3 / 4, 1 / 4]),
        # n = 5, 6: eq. 3.15 with beta = 0.25
        (C, [0.0, 0.75 * 0.75, 0.25 * 0.75 + 0.25]),
        (C, [0.0, 0.5625 * 0.75, 0.4375 * 0.75 + 0.25]),
    ]
    for target, row in expected:
        model.observe(A, target)
        np.testing.assert_allclose(model.row(A), row, atol=1e-12)
    np.testing.assert_allclose(model.counts[0], [0.0, 3.0, 3.0])
    # other rows are untouched by transitions out of A
    np.testing.assert_allclose(model.row(B), [0.5, 0.0, 0.5])


def test_pure_counting_without_decay() -> None:
    model = TransitionModel(0.0)
    model.sync((0, 1, 2))
    for target in (1, 1, 2, 1, 2, 1, 1):
        model.observe(0, target)
    np.testing.assert_allclose(model.row(0), [0.0, 5 / 7, 2 / 7])


def test_self_transitions_are_ignored_and_sync_follows_the_goal_model() -> None:
    model = TransitionModel(0.1)
    model.sync((0, 1))
    model.observe(0, 0)
    assert model.counts.sum() == 0.0
    model.observe(0, 1)
    model.sync((0, 1, 5))  # a goal appears: a zero column, its row is unseen
    expected = np.array([[0.0, 1.0, 0.0], [0.5, 0.0, 0.5], [0.5, 0.5, 0.0]])
    np.testing.assert_allclose(model.matrix(), expected)
    model.observe(0, 5)
    np.testing.assert_allclose(model.row(0), [0.0, 0.5, 0.5])
    model.sync((0, 5))  # goal 1 deleted: the row is renormalised
    np.testing.assert_allclose(model.row(0), [0.0, 1.0])


def test_restore_rejects_a_non_stochastic_matrix() -> None:
    model = TransitionModel(0.1)
    with pytest.raises(ValueError, match="row-stochastic"):
        model.restore((0, 1), np.array([[0.0, 0.7], [1.0, 0.0]]), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="decay"):
        TransitionModel(1.5)
