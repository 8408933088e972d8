"""The weight-sorting task (thesis section 4.3.2, fig. 4.2 b and 4.9).

State ``s = <weight in arm, arm position>``: EMPTY, HIGH or LOW times AT-HOME, AT-OBJECT,
AT-BOX1 or AT-BOX2 -- 12 states, index ``s = weight * 4 + position``. Actions (6):
GO-TO-HOME, GO-TO-OBJECT, GO-TO-BOX1, GO-TO-BOX2, PICK-UP, DROP. The object's weight is a
hidden context (C = 2: LOW, HIGH, equally likely) that the robot measures on PICK-UP; its
colour (orange or blue) is drawn independently, so colour says nothing about the box.
Success (+10): a LOW object dropped in box 1 or a HIGH one in box 2. Failure (-10): dropped
in the other box or away from a box. Open choices: see :mod:`kobo.services.learner.choices`.

A person sees only the colour. Their rule ``r`` is "orange goes to box r+1, blue to the
other", so for an object of colour ``c`` (0 orange, 1 blue) they believe in box
``h = r xor c`` (+1); :attr:`TabularTask.hypothesis_advice` ``[h, s]`` is what they suggest.
"""

from __future__ import annotations

import numpy as np

from kobo.services.learner.choices import SORTING
from kobo.services.learner.tasks.base import FAILURE, NONE, SUCCESS, TabularTask

__all__ = ["ACTIONS", "COLOURS", "POSITIONS", "WEIGHTS", "make_sorting"]

WEIGHTS = ("EMPTY", "HIGH", "LOW")
POSITIONS = ("AT-HOME", "AT-OBJECT", "AT-BOX1", "AT-BOX2")
ACTIONS = ("GO-TO-HOME", "GO-TO-OBJECT", "GO-TO-BOX1", "GO-TO-BOX2", "PICK-UP", "DROP")
COLOURS = ("orange", "blue")
EMPTY, HIGH, LOW = 0, 1, 2
HOME, OBJECT, BOX1, BOX2 = 0, 1, 2, 3
GO_HOME, GO_OBJECT, GO_BOX1, GO_BOX2, PICK_UP, DROP = range(6)
CONTEXT_WEIGHTS = (LOW, HIGH)  # context c -> weight of the object
STATE_COUNT = len(WEIGHTS) * len(POSITIONS)


def state(weight: int, position: int) -> int:
    return weight * len(POSITIONS) + position


def describe(s: int) -> dict[str, str]:
    """Human-readable state variables; the weight is hidden from the person."""
    if not 0 <= s < STATE_COUNT:
        raise ValueError(f"sorting state {s} is outside 0..{STATE_COUNT - 1}")
    weight, position = divmod(s, len(POSITIONS))
    return {"arm": POSITIONS[position], "holding": "no" if weight == EMPTY else "yes"}


def make_sorting(gamma: float = SORTING.gamma) -> TabularTask:
    """The sorting task with its tables, structure advice and colour hypotheses."""
    S, A, C = STATE_COUNT, len(ACTIONS), len(CONTEXT_WEIGHTS)
    available = np.zeros((S, A), dtype=bool)
    next_state = np.tile(np.arange(S, dtype=np.int64)[None, :, None], (C, 1, A))
    outcome = np.zeros((C, S, A), dtype=np.int8)
    structure = np.full(S, NONE, dtype=np.int64)
    hypothesis = np.full((2, S), NONE, dtype=np.int64)
    for s in range(S):
        weight, position = divmod(s, len(POSITIONS))
        goto = {HOME: GO_HOME, OBJECT: GO_OBJECT, BOX1: GO_BOX1, BOX2: GO_BOX2}
        for place, a in goto.items():
            available[s, a] = position != place
            next_state[:, s, a] = state(weight, place)
        available[s, PICK_UP] = weight == EMPTY and position == OBJECT
        available[s, DROP] = weight != EMPTY
        for c, w in enumerate(CONTEXT_WEIGHTS):
            next_state[c, s, PICK_UP] = state(w, OBJECT)
            next_state[c, s, DROP] = state(EMPTY, position)
            right_box = BOX1 if weight == LOW else BOX2
            outcome[c, s, DROP] = SUCCESS if position == right_box else FAILURE
        if weight == EMPTY:
            structure[s] = GO_OBJECT if position != OBJECT else PICK_UP
        else:
            for h, box in enumerate((BOX1, BOX2)):
                hypothesis[h, s] = DROP if position == box else (GO_BOX1, GO_BOX2)[h]
    reward = np.where(outcome == SUCCESS, 10.0, np.where(outcome == FAILURE, -10.0, 0.0))
    return TabularTask(
        name="sorting",
        action_names=ACTIONS,
        available=available,
        next_state=next_state,
        reward=reward,
        outcome=outcome,
        context_probs=np.full(C, 1.0 / C),
        initial_states=np.asarray([state(EMPTY, HOME)], dtype=np.int64),
        max_reward=10.0,
        # a subgoal a person can define without knowing the weights: holding the object
        subgoal_states=np.asarray([s >= len(POSITIONS) for s in range(S)]),
        structure_advice=structure,
        hypothesis_advice=hypothesis,
        describe=describe,
        gamma=gamma,
        colours=COLOURS,
        hypothesis_names=tuple(f"orange->box{h + 1}, blue->box{2 - h}" for h in range(2)),
    )
