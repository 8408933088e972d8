"""One live MINT-RL learner stepping through Alg. 2 with a person in the loop (pure).

The service drives it phase by phase, because a person answers in between::

    propose()            -> Proposal     Alg. 2 lines 5-7 (visit, Alg. 5, present a_pi)
    advise(kind, action) -> Question?    line 8 (a_h), lines 12-15 (maybe question a_h)
    answer(accept, ...)                  lines 16-19 (the person's reply to the question)
    execute()            -> Decision     eq. 4.1, line 24 (s' and r_mdp)
    learn(f_h, s_h)      -> Ended?       lines 25-32 (r of eq. 4.6, Alg. 3, Alg. 4, eq. 4.5)

Input that does not fit the current phase, or names an unknown or unavailable action, raises
:class:`BadInputError` *before* any table changes. Episodes end on success, failure or
``max_steps`` (Alg. 6 then updates beta).
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from kobo.common.errors import KoboError
from kobo.common.messages import DecisionSource, EpisodeOutcome
from kobo.services.learner.choices import TaskParams
from kobo.services.learner.mintrl import NO_INPUT, REJECT, MintBatch, MintConfig, Why
from kobo.services.learner.mintrl.core import WHY_TEXT, combined_reward
from kobo.services.learner.tasks import FAILURE, ONGOING, SUCCESS, TabularTask

__all__ = ["BadInputError", "Decision", "Ended", "LiveLearner", "Phase", "Proposal", "Question"]


class BadInputError(KoboError, ValueError):
    """Teacher input that cannot be taken; the message says why (Q and A unchanged)."""


class Phase(StrEnum):
    IDLE = "idle"  # between steps: propose() next
    ADVICE = "advice"  # a_pi presented, waiting for a_h
    QUESTION = "question"  # the robot questioned a_h, waiting for the reply
    DECIDED = "decided"  # a is known: execute() next
    FEEDBACK = "feedback"  # executed, waiting for f_h: learn() next


@dataclass(frozen=True, slots=True)
class Proposal:
    episode: int
    step: int
    state: int
    available: tuple[int, ...]
    action: int  # a_pi
    why: Why
    q_values: tuple[float, ...]  # Q(s, .) over all A actions
    advice_values: tuple[float, ...]  # A(s, .)
    confidence: float  # beta (in s, for the state-dependent mode)
    reason: str


@dataclass(frozen=True, slots=True)
class Question:
    suggested: int  # a_h the robot doubts
    robot_actions: tuple[int, ...]  # argmax_a Q(s, a): what it offers instead
    message: str


@dataclass(frozen=True, slots=True)
class Decision:
    episode: int
    step: int
    state: int
    action: int  # -1 when the proposal was rejected (nothing executed)
    source: DecisionSource
    reason: str
    robot_message: str
    next_state: int
    reward: float  # r of eq. 4.6 (MDP reward plus eta times subgoal reward)
    reward_mdp: float
    outcome: int  # ONGOING, SUCCESS or FAILURE


@dataclass(frozen=True, slots=True)
class Ended:
    episode: int
    total_reward: float
    steps: int
    outcome: EpisodeOutcome
    confidence: float


class LiveLearner:
    """A ``MintBatch`` of one learner on one task, with its episode state."""

    def __init__(
        self,
        task: TabularTask,
        params: TaskParams,
        config: MintConfig,
        *,
        subgoals: bool = False,
        seed: int = 0,
        subgoal_masks: npt.NDArray[np.bool_] | None = None,
        eta: float | None = None,
        learner: MintBatch | None = None,
    ) -> None:
        self.task = task
        self.params = params
        # the person's own subgoals (eq. 4.3-4.4) when given, else the task's when switched on
        self.subgoals = subgoals or subgoal_masks is not None
        self.subgoal_masks = subgoal_masks if subgoal_masks is not None else task.subgoal_states
        self.eta = params.eta if eta is None else eta
        self.rng = np.random.default_rng(seed)
        self.learner = learner if learner is not None else MintBatch(1, task.available, config)
        if self.learner.n != 1 or self.learner.available.shape != task.available.shape:
            raise ValueError("a live learner needs one learner with the task's table shape")
        self._idx = np.zeros(1, dtype=np.int64)
        self.phase = Phase.IDLE
        self.state = 0
        self.context = 0
        self.step = 0
        self.total_reward = 0.0
        self.episode = int(self.learner.episodes[0])
        self.start_episode()

    # --- episode -----------------------------------------------------------------------
    def start_episode(self, initial_state: int | None = None) -> None:
        """Draw a start state and the hidden context (or start from ``initial_state``)."""
        task = self.task
        if initial_state is None:
            initial_state = int(self.rng.choice(task.initial_states))
        task.check_state(initial_state)
        self.state = initial_state
        self.context = int(self.rng.choice(len(task.context_probs), p=task.context_probs))
        # drawn independently of the context: colour says nothing about the weight
        self.colour = str(self.rng.choice(task.colours)) if task.colours else ""
        self.step = 0
        self.total_reward = 0.0
        self.episode = int(self.learner.episodes[0])
        self.phase = Phase.IDLE

    def describe(self) -> dict[str, str]:
        """What the person can see of the current state (the hidden context excluded)."""
        out = self.task.describe(self.state)
        if self.colour:
            out["colour"] = self.colour
        return out

    def _s(self) -> np.ndarray:
        return np.asarray([self.state], dtype=np.int64)

    def confidence(self) -> float:
        return float(self.learner.confidence(self._idx, self._s())[0])

    # --- Alg. 2 lines 5-7 ----------------------------------------------------------------
    def propose(self) -> Proposal:
        self._expect(Phase.IDLE, "a proposal")
        s = self._s()
        self.learner.visit(self._idx, s)
        a_pi, why = self.learner.select(self._idx, s, self.rng)
        self._a_pi = int(a_pi[0])
        self._why = Why(int(why[0]))
        self._a_h = NO_INPUT
        self._question: Question | None = None
        self._accepted = False
        self._choice = -1
        self.phase = Phase.ADVICE
        q = self.learner.q[0, self.state]
        adv = self.learner.advice[0, self.state]
        beta = self.confidence()
        epsilon = 1.0 / np.sqrt(self.learner.visits[0, self.state])
        reason = f"{WHY_TEXT[self._why]} (epsilon={epsilon:.2f}, beta={beta:.2f})"
        self._proposal = Proposal(
            episode=self.episode,
            step=self.step,
            state=self.state,
            available=self.task.available_actions(self.state),
            action=self._a_pi,
            why=self._why,
            q_values=tuple(float(x) for x in q),
            advice_values=tuple(float(x) for x in adv),
            confidence=beta,
            reason=reason,
        )
        return self._proposal

    # --- Alg. 2 lines 8-19 ---------------------------------------------------------------
    def advise(self, kind: str, action: int = -1) -> Question | None:
        """Take ``a_h``: ``suggest`` (with ``action``), ``reject``, ``dont_know`` or ``none``.

        Returns the robot's :class:`Question` if it doubts a suggestion (Alg. 2 line 15).
        """
        self._expect(Phase.ADVICE, f"advice {kind!r}")
        if kind == "suggest":
            self.check_action(action)
            a_h = action
        elif kind == "reject":
            a_h = REJECT
        elif kind in ("dont_know", "none"):
            a_h = NO_INPUT
        else:
            raise BadInputError(f"{kind!r} is not advice (suggest, reject, dont_know)")
        self._a_h = a_h
        s = self._s()
        question, robot_action = self.learner.questions(
            self._idx, s, np.asarray([self._a_pi]), np.asarray([a_h]), self.rng
        )
        if not question[0]:
            self.phase = Phase.DECIDED
            return None
        optimal = np.flatnonzero(self.learner.q_optimal(self._idx, s)[0])
        names = self.task.action_names
        q = self.learner.q[0, self.state]
        offered = " or ".join(names[a] for a in optimal)
        values = ", ".join(f"Q({names[a]})={q[a]:.2f}" for a in (a_h, *optimal))
        self._question = Question(
            suggested=a_h,
            robot_actions=tuple(int(a) for a in optimal),
            message=(
                f"I am not sure if it is a good idea to do {names[a_h]}. "
                f"I think it is better to do {offered}. Is that okay? ({values})"
            ),
        )
        self._robot_action = int(robot_action[0])
        self.phase = Phase.QUESTION
        return self._question

    def answer(self, accept: bool, choice: int = -1) -> None:
        """The person's reply to the robot's question; ``choice`` picks one offered action."""
        self._expect(Phase.QUESTION, "an answer to the robot's question")
        assert self._question is not None
        if accept and choice >= 0:
            if choice not in self._question.robot_actions:
                names = [self.task.action_names[a] for a in self._question.robot_actions]
                raise BadInputError(f"action {choice} is not one the robot offered ({names})")
            self._robot_action = choice
        self._accepted = accept
        self.phase = Phase.DECIDED

    # --- eq. 4.1 and Alg. 2 line 24 ------------------------------------------------------
    def execute(self) -> Decision:
        self._expect(Phase.DECIDED, "execution")
        names = self.task.action_names
        a_h, a_pi = self._a_h, self._a_pi
        message = self._question.message if self._question else ""
        source: DecisionSource
        if a_h == REJECT:
            a, source, reason = -1, "human", f"{names[a_pi]} rejected: nothing executed"
        elif a_h >= 0 and self._question is not None and self._accepted:
            a, source = self._robot_action, "robot_questioned"
            reason = f"the teacher accepted {names[a]} instead of {names[a_h]}"
        elif a_h >= 0:
            a, source = a_h, "human"
            reason = f"suggested by the teacher{' (robot overruled)' if message else ''}"
        else:
            a = a_pi
            source = "random" if self._why in (Why.EXPLORE, Why.ADVICE_EXPLORE) else "robot"
            reason = self._proposal.reason
        self._a = a
        s = self.state
        if a < 0:
            s2, r_mdp, outcome, r = s, 0.0, ONGOING, 0.0
        else:
            task = self.task
            s2 = int(task.next_state[self.context, s, a])
            r_mdp = float(task.reward[self.context, s, a])
            outcome = int(task.outcome[self.context, s, a])
            eta = self.eta if self.subgoals else 0.0
            r = float(
                combined_reward(
                    np.asarray([r_mdp]),
                    self.subgoal_masks,
                    np.asarray([s]),
                    np.asarray([s2]),
                    eta,
                )[0]
            )
        self._decision = Decision(
            episode=self.episode,
            step=self.step,
            state=s,
            action=a,
            source=source,
            reason=reason,
            robot_message=message,
            next_state=s2,
            reward=r,
            reward_mdp=r_mdp,
            outcome=outcome,
        )
        self.phase = Phase.FEEDBACK
        return self._decision

    # --- Alg. 2 lines 25-33 --------------------------------------------------------------
    def learn(self, feedback: int = 0, state_override: int = -1) -> Ended | None:
        """Feedback ``f_h`` (eq. 4.2), Alg. 3 and 4, eq. 4.5; returns how an episode ended."""
        self._expect(Phase.FEEDBACK, "feedback")
        if feedback not in (-1, 0, 1):
            raise BadInputError(f"feedback {feedback} must be +1, 0 or -1")
        if state_override >= self.task.state_count:
            raise BadInputError(f"state {state_override} is outside 0..{self.task.state_count - 1}")
        d = self._decision
        executed = d.action >= 0
        idx, s = self._idx, self._s()
        a = np.asarray([max(d.action, 0)])
        if executed:
            self.learner.update_q(
                idx,
                s,
                a,
                np.asarray([d.reward]),
                np.asarray([d.next_state]),
                np.asarray([d.outcome != ONGOING]),
            )
        self.learner.update_advice(
            idx,
            s,
            np.asarray([self._a_pi]),
            np.asarray([self._a_h]),
            a,
            np.asarray([feedback if executed else 0]),
            np.asarray([executed]),
        )
        self.total_reward += d.reward_mdp
        self.step += 1
        self.state = state_override if state_override >= 0 else d.next_state
        self.phase = Phase.IDLE
        if d.outcome == ONGOING and self.step < self.params.max_steps:
            return None
        outcomes: dict[int, EpisodeOutcome] = {SUCCESS: "success", FAILURE: "failure"}
        outcome = outcomes.get(d.outcome, "max_steps")
        ended = Ended(
            episode=self.episode,
            total_reward=self.total_reward,
            steps=self.step,
            outcome=outcome,
            confidence=self.confidence(),
        )
        self.learner.end_episode(idx)
        self.start_episode()
        return ended

    # --- validation ----------------------------------------------------------------------
    def check_action(self, action: int) -> None:
        names = self.task.action_names
        if not 0 <= action < len(names):
            raise BadInputError(f"unknown action id {action} (expected 0..{len(names) - 1})")
        if not self.task.available[self.state, action]:
            available = [names[a] for a in self.task.available_actions(self.state)]
            raise BadInputError(f"{names[action]} is not available here (available: {available})")

    def _expect(self, phase: Phase, what: str) -> None:
        if self.phase is not phase:
            raise BadInputError(
                f"{what} is not expected now (the learner is in phase {self.phase})"
            )
