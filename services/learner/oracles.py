"""Simulated humans for ``N`` learners at once (thesis sections 4.3.1 and 4.3.2).

An oracle is a list of :class:`OracleSpec` parsed from ``kind[:p]`` strings:

=================  ===========================================================================
``none``           no input
``advice:P``       with probability P suggest a correct action (a_pi itself if it is optimal,
                   else a random optimal action of Q*)
``reject``         reject a proposed disaster action (one that fails whatever is hidden)
``feedback:P``     with probability P give correct feedback: +1 for an optimal action, else -1
``subgoals``       define the task's subgoal rewards before learning (eq. 4.3-4.4)
``structure``      advice on the task structure only (sorting: go to the object, pick it up)
``structure-feedback``  feedback on the task structure only (+1 / -1, 0 on the box choice)
``wrong-advice:P`` with probability P suggest the box of the person's colour hypothesis
                   (random with respect to the hidden weight)
``wrong-feedback:P`` feedback by the colour hypothesis with probability P
``refuse:P``       refuse the robot's counter-suggestion with probability P (default: accept)
``modify:P``       state modification (eq. 4.5): with probability P undo an action the person
                   knows to be wrong, so the robot faces the same state again (kitchen: a
                   non-optimal action; sorting: one against the task structure). A step that
                   ended the episode cannot be undone.
=================  ===========================================================================

``advice:P`` and ``feedback:P`` are built on the optimal Q*. In sorting the state holds the
weight the robot measured on PICK-UP, so Q* knows the right box, which no person can (the
criterion is hidden from them, thesis 4.3.2): they are refused there; ``structure`` /
``structure-feedback`` (what a person does know) and ``wrong-advice:P`` /
``wrong-feedback:P`` (their colour hypothesis) are the honest oracles of that task.

Advice of one step comes from the first spec (in the order given, ``reject`` first) that
has something to say. Arrays are ``(m,)`` over the acting learners; ``hypothesis: (m,)`` is
the believed box of each learner's person for the current object (0: box 1, 1: box 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from kobo.services.learner.mintrl import NO_INPUT, REJECT, random_true
from kobo.services.learner.tasks.base import NONE, TabularTask

__all__ = ["KINDS", "Oracle", "OracleSpec", "parse_oracle"]

IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]

ADVICE_KINDS = ("advice", "reject", "structure", "wrong-advice")
FEEDBACK_KINDS = ("feedback", "structure-feedback", "wrong-feedback")
KINDS = ("none", *ADVICE_KINDS, *FEEDBACK_KINDS, "subgoals", "refuse", "modify")
WITH_P = ("advice", "feedback", "wrong-advice", "wrong-feedback", "refuse", "modify")
OMNISCIENT_KINDS = ("advice", "feedback")  # built on Q*: they know what the task hides
HYPOTHESIS_KINDS = ("wrong-advice", "wrong-feedback")

assert NONE == NO_INPUT  # the task tables' "no advice" is eq. 4.1's empty set


@dataclass(frozen=True, slots=True)
class OracleSpec:
    kind: str
    p: float = 1.0

    def __str__(self) -> str:
        return f"{self.kind}:{self.p:g}" if self.kind in WITH_P else self.kind


def parse_oracle(text: str) -> OracleSpec:
    """``"advice:0.2"`` -> ``OracleSpec("advice", 0.2)``; ValueError naming what is wrong."""
    kind, sep, value = text.strip().partition(":")
    if kind not in KINDS:
        raise ValueError(f"unknown oracle {kind!r} (expected one of {', '.join(KINDS)})")
    if kind not in WITH_P:
        if sep:
            raise ValueError(f"oracle {kind!r} takes no probability")
        return OracleSpec(kind)
    if not sep:
        return OracleSpec(kind, 1.0)
    try:
        p = float(value)
    except ValueError as exc:
        raise ValueError(f"oracle {kind!r}: probability {value!r} is not a number") from exc
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"oracle {kind!r}: probability {p} is outside [0, 1]")
    return OracleSpec(kind, p)


class Oracle:
    """The simulated person of every learner; stateless apart from the specs."""

    def __init__(self, specs: list[OracleSpec], task: TabularTask) -> None:
        self.specs = [s for s in specs if s.kind != "none"]
        hidden = task.hypothesis_advice.shape[0] > 0  # a criterion no person can see
        for spec in self.specs:
            if spec.kind in HYPOTHESIS_KINDS and not hidden:
                raise ValueError(f"oracle {spec.kind!r} needs a task with hypotheses (sorting)")
            if spec.kind in OMNISCIENT_KINDS and hidden:
                honest = "structure" if spec.kind == "advice" else "structure-feedback"
                wrong = "wrong-advice:P" if spec.kind == "advice" else "wrong-feedback:P"
                raise ValueError(
                    f"oracle {spec} knows the hidden box in {task.name} (built on the optimal "
                    f"Q, which sees the measured weight; no person can, thesis 4.3.2): use "
                    f"{honest!r} or {wrong!r}"
                )
        # rejection of disasters comes first: it is what a person sees coming
        self.specs.sort(key=lambda spec: spec.kind != "reject")
        self.task = task
        self.subgoals = any(s.kind == "subgoals" for s in self.specs)
        self.refuse_p = max((s.p for s in self.specs if s.kind == "refuse"), default=0.0)
        self.modify_p = max((s.p for s in self.specs if s.kind == "modify"), default=0.0)
        # What a person knows to be wrong: everything non-optimal where nothing is hidden,
        # else only steps against the task's structure.
        if hidden:
            known = task.structure_advice
            rows = np.arange(task.state_count)
            against = np.zeros(task.available.shape, dtype=bool)
            against[known != NONE] = True
            against[rows[known != NONE], known[known != NONE]] = False
            self.known_wrong: BoolArray = against & task.available
        else:
            self.known_wrong = np.asarray(task.available & ~task.optimal)

    def advice(
        self, s: IntArray, a_pi: IntArray, hypothesis: IntArray, rng: np.random.Generator
    ) -> IntArray:
        """``a_h: (m,)`` -- :data:`NO_INPUT`, :data:`REJECT` or a suggested action."""
        task = self.task
        a_h = np.full(len(s), NO_INPUT, dtype=np.int64)
        rows = np.arange(len(s))
        for spec in self.specs:
            free = a_h == NO_INPUT
            if spec.kind == "reject":
                a_h = np.where(free & task.disaster[s, a_pi], REJECT, a_h)
            elif spec.kind == "advice":
                optimal = task.optimal[s]
                good = np.where(optimal[rows, a_pi], a_pi, random_true(optimal, rng))
                a_h = np.where(free & (rng.random(len(s)) < spec.p), good, a_h)
            elif spec.kind == "structure":
                a_h = np.where(free, task.structure_advice[s], a_h)
            elif spec.kind == "wrong-advice":
                said = task.hypothesis_advice[hypothesis, s]
                a_h = np.where(free & (rng.random(len(s)) < spec.p), said, a_h)
        return a_h

    def feedback(
        self, s: IntArray, a: IntArray, hypothesis: IntArray, rng: np.random.Generator
    ) -> IntArray:
        """``f_h: (m,)`` in {+1, 0, -1} for action ``a`` executed in ``s`` (eq. 4.2)."""
        task = self.task
        f = np.zeros(len(s), dtype=np.int64)
        given = np.zeros(len(s), dtype=bool)
        for spec in self.specs:
            if spec.kind == "feedback":
                now = ~given & (rng.random(len(s)) < spec.p)
                f = np.where(now, np.where(task.optimal[s, a], 1, -1), f)
            elif spec.kind == "structure-feedback":
                known = task.structure_advice[s]
                now = ~given & (known != NONE)
                f = np.where(now, np.where(known == a, 1, -1), f)
            elif spec.kind == "wrong-feedback":
                said = task.hypothesis_advice[hypothesis, s]
                now = ~given & (said != NONE) & (rng.random(len(s)) < spec.p)
                f = np.where(now, np.where(said == a, 1, -1), f)
            else:
                continue
            given |= now
        return f

    def modify(
        self,
        s: IntArray,
        a: IntArray,
        s_next: IntArray,
        executed: BoolArray,
        end: BoolArray,
        rng: np.random.Generator,
    ) -> IntArray:
        """The state after the person's modification (eq. 4.5): ``s_h`` where they undo a
        known-wrong executed step that did not end the episode, else ``s_next``; ``(m,)``."""
        if self.modify_p <= 0.0:
            return s_next
        undo = executed & ~end & self.known_wrong[s, np.maximum(a, 0)]
        undo &= rng.random(len(s)) < self.modify_p
        return np.where(undo, s, s_next)

    def accepts(self, m: int, rng: np.random.Generator) -> BoolArray:
        """Whether each person accepts the robot's counter-suggestion (Alg. 2 line 16)."""
        return np.asarray(rng.random(m) >= self.refuse_p)
