"""Goal-transition probabilities learned from the goal history (thesis eq. 3.14-3.15).

Notation: goals :math:`\\mathbf{g}_k` with stable ids; the history :math:`\\mathcal{G}` is
summarised by the last visited goal :math:`j` (a first-order Markov context), so the model
is a row-stochastic matrix ``P`` (K, K) with :math:`P_{jk} = p(\\mathbf{g}_k | \\mathcal{G}=j)`
and counts ``N`` (K, K) with :math:`N_{jk} = \\#\\mathbf{g}_k | \\mathcal{G}=j`.

One rule covers both equations. On the :math:`n`-th observed transition out of :math:`j`,
to :math:`k`, row :math:`j` is updated by eq. (3.15) with the effective rate
:math:`\\beta_n = \\max(\\beta, 1/n)`:

.. math::  P'_{jk} = P_{jk}(1 - \\beta_n) + \\beta_n, \\quad
           P'_{jl} = P_{jl}(1 - \\beta_n) \\; (l \\ne k).

With :math:`\\beta_n = 1/n` this recursion is exactly the running frequency
:math:`N_{jk} / \\sum_l N_{jl}` of eq. (3.14); once :math:`n > 1/\\beta` it becomes the
exponential decay of eq. (3.15), so the model follows a change in the person's habits
(e.g. caused by the robot). ``decay = 0`` keeps pure counting. A row with no observation
yet is uniform over the other goals (a person does not "transit" to where they are).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["TransitionModel"]

Array = npt.NDArray[np.float64]


class TransitionModel:
    """``P`` (K, K) and ``N`` (K, K) over goal ids, updated by eq. (3.14)-(3.15)."""

    def __init__(self, decay: float) -> None:
        if not 0.0 <= decay <= 1.0:
            raise ValueError("transition decay beta must lie in [0, 1]")
        self.decay = decay
        self._ids: list[int] = []
        self._p = np.zeros((0, 0))
        self._n = np.zeros((0, 0))

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(self._ids)

    @property
    def counts(self) -> Array:
        """``N`` (K, K), a copy."""
        return self._n.copy()

    def sync(self, ids: tuple[int, ...]) -> None:
        """Follow the goal model's ids: new goals get zero rows/columns, deleted ones go.

        A row that loses probability mass with a deleted column is renormalised.
        """
        if tuple(ids) == tuple(self._ids):
            return
        k = len(ids)
        p = np.zeros((k, k))
        n = np.zeros((k, k))
        old = {goal: i for i, goal in enumerate(self._ids)}
        idx = [old.get(goal, -1) for goal in ids]
        for a, ia in enumerate(idx):
            if ia < 0:
                continue
            for b, ib in enumerate(idx):
                if ib >= 0:
                    p[a, b] = self._p[ia, ib]
                    n[a, b] = self._n[ia, ib]
        sums = p.sum(axis=1)
        seen = sums > 0.0
        p[seen] /= sums[seen, None]
        n[~seen] = 0.0  # a row whose every target vanished starts afresh
        self._ids, self._p, self._n = list(ids), p, n

    def observe(self, from_id: int, to_id: int) -> None:
        """One transition ``from_id -> to_id`` (both must be known; self-loops ignored)."""
        if from_id == to_id:
            return
        j = self._ids.index(from_id)
        k = self._ids.index(to_id)
        self._n[j, k] += 1.0
        n = float(self._n[j].sum())
        beta = max(self.decay, 1.0 / n)
        row = self._p[j] * (1.0 - beta)
        row[k] += beta
        self._p[j] = row

    def row(self, from_id: int) -> Array:
        """:math:`p(\\mathbf{g} | \\mathcal{G} = j)`, shape (K,), ordered like :attr:`ids`."""
        row: Array = self.matrix()[self._ids.index(from_id)]
        return row

    def matrix(self) -> Array:
        """``P`` (K, K) with unseen rows uniform over the other goals (a new array)."""
        k = len(self._ids)
        p = self._p.copy()
        unseen = p.sum(axis=1) <= 0.0
        if np.any(unseen):
            fill = np.full((k, k), 1.0 / (k - 1) if k > 1 else 1.0)
            if k > 1:
                np.fill_diagonal(fill, 0.0)
            p[unseen] = fill[unseen]
        return p

    def restore(self, ids: tuple[int, ...], probabilities: Array, counts: Array) -> None:
        """Load a persisted model; rows of ``probabilities`` must sum to 1 or 0."""
        k = len(ids)
        if probabilities.shape != (k, k) or counts.shape != (k, k):
            raise ValueError("transition state does not match its ids")
        sums = probabilities.sum(axis=1)
        if (
            not np.all(np.isfinite(probabilities))
            or np.any(probabilities < 0.0)
            or not np.all((np.abs(sums - 1.0) < 1e-6) | (sums == 0.0))
        ):
            raise ValueError("transition probabilities are not row-stochastic")
        self._ids = list(ids)
        self._p = probabilities.astype(np.float64, copy=True)
        self._n = counts.astype(np.float64, copy=True)

    def raw_state(self) -> tuple[tuple[int, ...], Array, Array]:
        """``(ids, P without the uniform fill (K, K), N (K, K))`` copies."""
        return tuple(self._ids), self._p.copy(), self._n.copy()
