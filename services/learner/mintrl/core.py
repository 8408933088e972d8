"""The MINT-RL learner of thesis Algorithms 2-6 for ``N`` learners at once.

Every method takes ``idx: (m,)`` -- which of the ``N`` learners act (distinct, except in
the read-only :meth:`MintBatch.select`) -- and their states ``s: (m,)``. The learner owns its
tables and updates them in place; the caller's arrays are never written.

Algorithm map:

- Alg. 2 line 5, ``v[s] += 1``: :meth:`MintBatch.visit`.
- Alg. 5 / eq. 4.7 / eq. 4.9, shared control with epsilon-greedy: :meth:`MintBatch.select`.
- Alg. 2 lines 9-23 and eq. 4.1, taking (or questioning) advice: :meth:`MintBatch.questions`
  and :meth:`MintBatch.resolve`.
- Alg. 3 / eq. 4.8, tabular Q-learning with alpha = 1/v(s): :meth:`MintBatch.update_q`.
- Alg. 4, the tabular human-advice module: :meth:`MintBatch.update_advice`.
- eq. 4.3-4.6, subgoal rewards: :func:`combined_reward`.
- Alg. 6, heuristic self-confidence, and the state-dependent one: :meth:`MintBatch.end_episode`
  and :meth:`MintBatch.confidence`.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum, StrEnum

import numpy as np
import numpy.typing as npt

__all__ = [
    "NO_INPUT",
    "REJECT",
    "Confidence",
    "MintBatch",
    "MintConfig",
    "Why",
    "combined_reward",
    "random_true",
]

NO_INPUT = -2  # a_h = empty set
REJECT = -1  # a_h = -1

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]


class Confidence(StrEnum):
    """How beta is computed: never (0), Alg. 6, or per state from the convergence of Q."""

    OFF = "off"
    HEURISTIC = "heuristic"
    STATE = "state"


class Why(IntEnum):
    """Which branch of Alg. 5 chose a_pi."""

    ADVICE = 0  # a single argmax of A(s, .)
    ADVICE_EXPLORE = 1  # random among the argmax of A (probability epsilon)
    ADVICE_GREEDY = 2  # argmax Q among the argmax of A
    EXPLORE = 3  # random available action (probability epsilon)
    GREEDY = 4  # argmax Q (eq. 4.9)


WHY_TEXT = {
    Why.ADVICE: "the advice module prefers it",
    Why.ADVICE_EXPLORE: "exploring among the actions the advice module prefers",
    Why.ADVICE_GREEDY: "best Q among the actions the advice module prefers",
    Why.EXPLORE: "exploring (epsilon-greedy)",
    Why.GREEDY: "best Q-value",
}


@dataclass(frozen=True, slots=True)
class MintConfig:
    """Learner parameters; see :mod:`kobo.services.learner.choices` for the values used.

    ``state_window`` ``K`` defines the state-dependent self-confidence (thesis section 4.4,
    future work: "consider the convergence of the Q-function in different regions of the
    state space"). In state ``s`` let ``k(s)`` count the consecutive Q-updates (eq. 4.8)
    after which the greedy set ``argmax_a Q(s, a)`` stayed the same; then
    ``beta(s) = min(1, k(s) / K)`` once at least two actions of ``s`` have been tried, else 0.
    The robot only questions advice where it has compared alternatives itself and its
    preference has stopped changing.
    """

    gamma: float
    confidence: Confidence = Confidence.OFF
    delta_beta: float = 0.2
    i_min: int = 7
    state_window: int = 5

    def __post_init__(self) -> None:
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma {self.gamma} must be in [0, 1]")
        if not 0.0 <= self.delta_beta <= 1.0:
            raise ValueError(f"delta_beta {self.delta_beta} must be in [0, 1]")
        if self.state_window < 1:
            raise ValueError(f"state_window {self.state_window} must be at least 1")


def random_true(mask: BoolArray, rng: np.random.Generator) -> IntArray:
    """Per row, a uniformly random column where ``mask`` is True; ``mask: (m, A)`` -> ``(m,)``.

    Rows without a True entry give 0 (callers never pass such rows).
    """
    u = rng.random(mask.shape)
    out: IntArray = np.argmax(np.where(mask, u, -1.0), axis=1).astype(np.int64)
    return out


def _argmax_set(values: FloatArray, allowed: BoolArray) -> BoolArray:
    """``allowed`` entries within a relative 1e-9 of the row maximum; ``(m, A)``."""
    masked = np.where(allowed, values, -np.inf)
    best = masked.max(axis=1, keepdims=True)
    out: BoolArray = allowed & (masked >= best - 1e-9 * np.maximum(1.0, np.abs(best)))
    return out


def combined_reward(
    reward_mdp: FloatArray, subgoal: BoolArray, s: IntArray, s_next: IntArray, eta: float
) -> FloatArray:
    """eq. 4.6 ``r = r_mdp + eta r_sg`` with eq. 4.3-4.4 paid on entering a subgoal state.

    ``subgoal: (S,)`` marks the states where some ``r_sg^i = 1`` (one subgoal, or the union
    of the human's definitions); ``(I, S)`` holds one row per subgoal ``i`` and pays
    ``sum_i r_sg^i`` (eq. 4.4) for those entered; ``reward_mdp, s, s_next: (m,)``.
    """
    masks = subgoal[None, :] if subgoal.ndim == 1 else subgoal
    entered = (masks[:, s_next] & ~masks[:, s]).sum(axis=0)
    return np.asarray(np.asarray(reward_mdp, dtype=np.float64) + eta * entered, np.float64)


class MintBatch:
    """``N`` MINT-RL learners: ``q, advice: (N, S, A)``, ``visits: (N, S)``, ``beta: (N,)``.

    ``available: (S, A)`` masks every max / argmax / random choice to the actions that exist
    in a state. All tables start at zero (Alg. 2 lines 1-3).
    """

    def __init__(self, n: int, available: BoolArray, config: MintConfig) -> None:
        if n < 1:
            raise ValueError(f"need at least one learner, got {n}")
        S, A = available.shape
        self.config = config
        self.available = np.array(available, dtype=bool)  # own copy
        self.available.setflags(write=False)
        self.q = np.zeros((n, S, A))
        self.advice = np.zeros((n, S, A))
        self.visits = np.zeros((n, S), dtype=np.int64)
        self.beta = np.zeros(n)
        self.stable = np.zeros((n, S), dtype=np.int64)  # k(s) of the state confidence
        self.tries = np.zeros((n, S, A), dtype=np.int64)  # Q-updates per (s, a)
        self.episodes = np.zeros(n, dtype=np.int64)

    @property
    def n(self) -> int:
        return int(self.q.shape[0])

    # --- self-confidence ---------------------------------------------------------------
    def confidence(self, idx: IntArray, s: IntArray) -> FloatArray:
        """beta for learners ``idx`` in states ``s``; ``(m,)``."""
        mode = self.config.confidence
        if mode is Confidence.OFF:
            return np.zeros(len(idx))
        if mode is Confidence.HEURISTIC:
            return np.asarray(self.beta[idx], dtype=np.float64)
        beta = np.minimum(self.stable[idx, s] / self.config.state_window, 1.0)
        compared = (self.tries[idx, s] > 0).sum(axis=1) >= 2
        return np.where(compared, beta, 0.0)

    def end_episode(self, idx: IntArray) -> None:
        """Count a finished episode; Alg. 6: ``if i > I_min: beta = min(beta + delta, 1)``."""
        self.episodes[idx] += 1
        if self.config.confidence is Confidence.HEURISTIC:
            grow = self.episodes[idx] > self.config.i_min
            self.beta[idx] = np.where(
                grow, np.minimum(self.beta[idx] + self.config.delta_beta, 1.0), self.beta[idx]
            )

    # --- Alg. 2 line 5 and Alg. 5 ------------------------------------------------------
    def visit(self, idx: IntArray, s: IntArray) -> None:
        """Alg. 2 line 5: ``v[s] = v[s] + 1``."""
        self.visits[idx, s] += 1

    def select(
        self,
        idx: IntArray,
        s: IntArray,
        rng: np.random.Generator,
        explore: bool = True,
        use_advice: bool = True,
    ) -> tuple[IntArray, IntArray]:
        """Alg. 5 (shared control with epsilon-greedy): ``(a_pi, why)``, both ``(m,)``.

        With probability ``1 - beta`` and if A(s, .) is not indifferent over the available
        actions (eq. 4.7), the candidates are argmax A; otherwise all available actions.
        One candidate is taken as is; among several, a random one with probability
        ``epsilon = 1/sqrt(v(s))``, else a random argmax of Q (eq. 4.9). ``explore=False``
        sets epsilon = 0 (policy evaluation); ``use_advice=False`` ignores A (greedy-Q
        evaluation). Read-only.
        """
        avail = self.available[s]  # (m, A)
        m = len(idx)
        beta = self.confidence(idx, s)
        a_set = _argmax_set(self.advice[idx, s], avail)
        indifferent = a_set.sum(axis=1) == avail.sum(axis=1)
        follow = (rng.random(m) <= 1.0 - beta) & ~indifferent & use_advice
        candidates = np.where(follow[:, None], a_set, avail)
        greedy = _argmax_set(self.q[idx, s], candidates)
        if explore:
            epsilon = 1.0 / np.sqrt(np.maximum(self.visits[idx, s], 1))
            explored = rng.random(m) < epsilon
        else:
            explored = np.zeros(m, dtype=bool)
        a_pi = random_true(np.where(explored[:, None], candidates, greedy), rng)
        single = candidates.sum(axis=1) == 1
        why = np.where(
            follow,
            np.where(single, Why.ADVICE, np.where(explored, Why.ADVICE_EXPLORE, Why.ADVICE_GREEDY)),
            np.where(explored & ~single, Why.EXPLORE, Why.GREEDY),
        ).astype(np.int64)
        return a_pi, why

    # --- Alg. 2 lines 9-23, eq. 4.1 ----------------------------------------------------
    def q_optimal(self, idx: IntArray, s: IntArray) -> BoolArray:
        """argmax_a Q(s, a) over the available actions as a mask ``(m, A)``."""
        return _argmax_set(self.q[idx, s], self.available[s])

    def questions(
        self,
        idx: IntArray,
        s: IntArray,
        a_pi: IntArray,
        a_h: IntArray,
        rng: np.random.Generator,
    ) -> tuple[BoolArray, IntArray]:
        """Alg. 2 lines 12-15: ``(question, robot_action)``, both ``(m,)``.

        The robot questions a suggestion ``a_h >= 0`` that is not optimal according to Q,
        with probability beta. ``robot_action`` is what it offers instead: ``a_pi`` if that is
        optimal according to Q, else a random argmax of Q(s, .).
        """
        self._check_advice(s, a_h)
        m = len(idx)
        rows = np.arange(m)
        optimal = self.q_optimal(idx, s)
        suggested = a_h >= 0
        not_optimal = suggested & ~optimal[rows, np.maximum(a_h, 0)]
        beta = self.confidence(idx, s)
        question = not_optimal & (rng.random(m) < beta)
        robot_action = np.where(optimal[rows, a_pi], a_pi, random_true(optimal, rng))
        return question, robot_action

    def resolve(
        self,
        idx: IntArray,
        s: IntArray,
        a_pi: IntArray,
        a_h: IntArray,
        accepts: BoolArray,
        rng: np.random.Generator,
    ) -> tuple[IntArray, BoolArray, BoolArray]:
        """eq. 4.1 with Alg. 2 lines 9-23: ``(a, executed, questioned)``, all ``(m,)``.

        ``a_h``: :data:`NO_INPUT` -> ``a = a_pi``; :data:`REJECT` -> nothing is executed
        (``executed`` False); a suggestion -> ``a_h``, unless the robot questions it and the
        human ``accepts`` the robot's counter-suggestion.
        """
        question, robot_action = self.questions(idx, s, a_pi, a_h, rng)
        a = np.where(a_h >= 0, a_h, a_pi)
        a = np.where(question & accepts, robot_action, a)
        return a.astype(np.int64), a_h != REJECT, question

    # --- Alg. 3 and Alg. 4 -------------------------------------------------------------
    def update_q(
        self,
        idx: IntArray,
        s: IntArray,
        a: IntArray,
        r: FloatArray,
        s_next: IntArray,
        terminal: BoolArray,
    ) -> FloatArray:
        """Alg. 3 / eq. 4.8 with ``alpha = 1/v(s)``; returns the TD errors ``delta: (m,)``.

        ``delta = r + gamma max_a' Q(s', a') - Q(s, a)`` (no bootstrap when ``terminal``; the
        max runs over the actions available in ``s'``). Requires ``v(s) >= 1``.
        """
        visits = self.visits[idx, s]
        if np.any(visits < 1):
            raise ValueError("update_q before visit: v(s) = 0")
        alpha = 1.0 / visits
        next_q = np.where(self.available[s_next], self.q[idx, s_next], -np.inf).max(axis=1)
        target = np.asarray(r, dtype=np.float64) + np.where(
            terminal, 0.0, self.config.gamma * next_q
        )
        delta = target - self.q[idx, s, a]
        before = self.q_optimal(idx, s)
        self.q[idx, s, a] += alpha * delta
        changed = np.any(before != self.q_optimal(idx, s), axis=1)
        self.stable[idx, s] = np.where(changed, 0, self.stable[idx, s] + 1)
        self.tries[idx, s, a] += 1
        return np.asarray(delta, dtype=np.float64)

    def update_advice(
        self,
        idx: IntArray,
        s: IntArray,
        a_pi: IntArray,
        a_h: IntArray,
        a: IntArray,
        f_h: IntArray,
        executed: BoolArray,
    ) -> None:
        """Alg. 4: rejection ``A[s, a_pi] -= 1``; suggestion ``A[s, a_h] += 1``; then
        ``A[s, a] += f_h`` for the executed action (nothing after a rejection)."""
        self._check_advice(s, a_h)
        rej = a_h == REJECT
        self.advice[idx[rej], s[rej], a_pi[rej]] -= 1.0
        sug = a_h >= 0
        self.advice[idx[sug], s[sug], a_h[sug]] += 1.0
        ex = np.asarray(executed, dtype=bool)
        self.advice[idx[ex], s[ex], a[ex]] += np.asarray(f_h, dtype=np.float64)[ex]

    def _check_advice(self, s: IntArray, a_h: IntArray) -> None:
        sug = a_h >= 0
        if np.any(a_h < NO_INPUT) or np.any(a_h >= self.available.shape[1]):
            raise ValueError(f"advice outside -2..{self.available.shape[1] - 1}")
        if not np.all(self.available[s[sug], a_h[sug]]):
            raise ValueError("suggested action is not available in its state")

    # --- persistence -------------------------------------------------------------------
    def to_arrays(self) -> dict[str, npt.NDArray[np.generic]]:
        """Copies of every table (for :func:`np.savez`)."""
        return {
            "q": self.q.copy(),
            "advice": self.advice.copy(),
            "visits": self.visits.copy(),
            "beta": self.beta.copy(),
            "stable": self.stable.copy(),
            "tries": self.tries.copy(),
            "episodes": self.episodes.copy(),
            "available": np.array(self.available),
        }

    @classmethod
    def from_arrays(
        cls, arrays: dict[str, npt.NDArray[np.generic]], config: MintConfig
    ) -> MintBatch:
        """Inverse of :meth:`to_arrays`; ValueError if a table is missing or mis-shaped."""
        try:
            available = np.asarray(arrays["available"], dtype=bool)
            batch = cls(int(np.asarray(arrays["q"]).shape[0]), available, config)
            for name in ("q", "advice", "visits", "beta", "stable", "tries", "episodes"):
                value = np.asarray(arrays[name])
                target = getattr(batch, name)
                if value.shape != target.shape:
                    raise ValueError(f"table {name} has shape {value.shape}, not {target.shape}")
                target[...] = value
        except KeyError as exc:
            raise ValueError(f"learner state is missing table {exc.args[0]!r}") from exc
        return batch
