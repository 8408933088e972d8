"""A finite task as tables: the form every MINT-RL component reads.

Notation (thesis section 4.2): ``S`` states, ``A`` actions, ``C`` hidden contexts (what the
environment knows but the state does not show -- the object's weight in the sorting task;
``C = 1`` for the kitchen), ``H`` human hypotheses (what a person wrongly believes decides
the task -- the sorting colour rule; ``H = 0`` for the kitchen).

A transition from state ``s`` with action ``a`` in context ``c`` goes to
``next_state[c, s, a]`` with environmental reward ``reward[c, s, a]`` (r_mdp of eq. 4.6)
and outcome ``outcome[c, s, a]`` (:data:`ONGOING`, :data:`SUCCESS`, :data:`FAILURE`).
Unavailable actions are never executed; their table entries are self-loops with reward 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

__all__ = ["FAILURE", "NONE", "ONGOING", "SUCCESS", "TabularTask", "optimal_q"]

ONGOING = 0
SUCCESS = 1
FAILURE = 2
NONE = -2  # "no input" (a_h = empty set in eq. 4.1); -1 is a rejection

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TabularTask:
    """A finite MDP with hidden contexts, and what a simulated person knows about it.

    Attributes (shapes):
        available: ``(S, A)`` which actions exist in each state.
        next_state, reward, outcome: ``(C, S, A)`` the transition tables.
        context_probs: ``(C,)`` distribution of the hidden context per episode.
        initial_states: ``(K,)`` start states, drawn uniformly per episode.
        subgoal_states: ``(S,)`` the subgoal of eq. 4.3 that a simulated human defines.
        structure_advice: ``(S,)`` advice on the task's structure only (:data:`NONE` where
            the person does not know), e.g. "first go to the object, then pick it up".
        hypothesis_advice: ``(H, S)`` what a person suggests who believes (wrongly, by a rule
            of their own) that the current object belongs to outcome ``h`` (sorting: box h+1).
        gamma: the discount used for the optimal Q* that defines correct advice.
    """

    name: str
    action_names: tuple[str, ...]
    available: BoolArray
    next_state: IntArray
    reward: FloatArray
    outcome: npt.NDArray[np.int8]
    context_probs: FloatArray
    initial_states: IntArray
    max_reward: float
    subgoal_states: BoolArray
    structure_advice: IntArray
    hypothesis_advice: IntArray
    describe: Callable[[int], dict[str, str]]
    gamma: float
    hypothesis_names: tuple[str, ...] = ()
    colours: tuple[str, ...] = ()  # what a person sees of the object, drawn per episode
    q_star: FloatArray = field(init=False)
    optimal: BoolArray = field(init=False)
    disaster: BoolArray = field(init=False)

    def __post_init__(self) -> None:
        S, A = self.available.shape
        C = self.context_probs.shape[0]
        for name in ("next_state", "reward", "outcome"):
            if getattr(self, name).shape != (C, S, A):
                raise ValueError(f"{name} has shape {getattr(self, name).shape}, not {(C, S, A)}")
        if not self.available.any(axis=1).all():
            raise ValueError("every state needs at least one available action")
        q = optimal_q(self)
        masked = np.where(self.available, q, -np.inf)
        best = masked.max(axis=1, keepdims=True)
        optimal = self.available & (masked >= best - 1e-9)
        disaster = self.available & (self.outcome == FAILURE).all(axis=0)
        for name, value in (("q_star", q), ("optimal", optimal), ("disaster", disaster)):
            value.setflags(write=False)
            object.__setattr__(self, name, value)
        for array in (self.available, self.next_state, self.reward, self.outcome):
            array.setflags(write=False)

    @property
    def state_count(self) -> int:
        return int(self.available.shape[0])

    @property
    def action_count(self) -> int:
        return int(self.available.shape[1])

    def available_actions(self, state: int) -> tuple[int, ...]:
        self.check_state(state)
        return tuple(int(a) for a in np.flatnonzero(self.available[state]))

    def check_state(self, state: int) -> None:
        if not 0 <= state < self.state_count:
            raise ValueError(f"state {state} is outside 0..{self.state_count - 1}")


def optimal_q(task: TabularTask, tol: float = 1e-10, max_iter: int = 10_000) -> FloatArray:
    """Q* of the task by value iteration, expectation over contexts; shape ``(S, A)``.

    Unavailable actions get -inf. ``Q*(s,a) = sum_c p_c [r + gamma (1 - end) max Q*(s', .)]``.
    """
    p = task.context_probs[:, None, None]
    cont = (task.outcome == ONGOING).astype(np.float64)
    q = np.zeros(task.available.shape)
    for _ in range(max_iter):
        v = np.where(task.available, q, -np.inf).max(axis=1)  # (S,)
        new = (p * (task.reward + task.gamma * cont * v[task.next_state])).sum(axis=0)
        if np.max(np.abs(new - q)) < tol:
            q = new
            break
        q = new
    return np.where(task.available, q, -np.inf)
