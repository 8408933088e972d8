"""The cocktail kitchen task (thesis section 4.3.1, fig. 4.2 a).

State ``s = <arm, object positions, bowl>``: the arm is AT-BOWL, AT-HOME or AT-SHELF;
each of the N = 3 objects (sugar, lemon juice, chocolate) is AT-SHELF, CLOSE-TO-BOWL or
IN-ARM; the bowl holds a subset of them, ``<b_0, b_1, b_2>``. That is 3 * 3^3 * 2^3 = 648
states. Index: ``s = (arm * 27 + sum_i pos_i 3^i) * 8 + sum_i b_i 2^i``.

Actions (4 + N = 7): GO-TO-BOWL, GO-TO-SHELF, GRASP-SUGAR, GRASP-LEMON-JUICE,
GRASP-CHOCOLATE, POUR, PUT-DOWN. Success (+100): the bowl holds sugar and lemon juice.
Failure (-100): pouring away from the bowl (onto the floor) or pouring chocolate. An
episode starts with the arm AT-HOME, an empty bowl, and every object on the shelf or close
to the bowl with at least one at each place (6 placements). Open choices: see
:mod:`kobo.services.learner.choices`.
"""

from __future__ import annotations

import itertools

import numpy as np

from kobo.services.learner.choices import KITCHEN
from kobo.services.learner.tasks.base import FAILURE, NONE, ONGOING, SUCCESS, TabularTask

__all__ = [
    "ACTIONS",
    "ARM_PLACES",
    "OBJECTS",
    "OBJECT_PLACES",
    "decode",
    "encode",
    "make_kitchen",
]

ARM_PLACES = ("AT-BOWL", "AT-HOME", "AT-SHELF")
OBJECT_PLACES = ("AT-SHELF", "CLOSE-TO-BOWL", "IN-ARM")
OBJECTS = ("SUGAR", "LEMON-JUICE", "CHOCOLATE")
ACTIONS = (
    "GO-TO-BOWL",
    "GO-TO-SHELF",
    "GRASP-SUGAR",
    "GRASP-LEMON-JUICE",
    "GRASP-CHOCOLATE",
    "POUR",
    "PUT-DOWN",
)
BOWL, HOME, SHELF = 0, 1, 2  # arm places
ON_SHELF, NEAR_BOWL, IN_ARM = 0, 1, 2  # object places
GO_BOWL, GO_SHELF, GRASP0, POUR, PUT_DOWN = 0, 1, 2, 5, 6
DESIRED = (1, 1, 0)  # sugar and lemon juice, no chocolate
N_OBJ = len(OBJECTS)
STATE_COUNT = len(ARM_PLACES) * 3**N_OBJ * 2**N_OBJ


def encode(arm: int, positions: tuple[int, ...], bowl: tuple[int, ...]) -> int:
    """State index of ``<arm, positions (N,), bowl (N,)>``."""
    pos = sum(int(p) * 3**i for i, p in enumerate(positions))
    b = sum(int(x) * 2**i for i, x in enumerate(bowl))
    return int((arm * 3**N_OBJ + pos) * 2**N_OBJ + b)


def decode(state: int) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
    """``(arm, positions (N,), bowl (N,))`` of a state index."""
    if not 0 <= state < STATE_COUNT:
        raise ValueError(f"kitchen state {state} is outside 0..{STATE_COUNT - 1}")
    rest, b = divmod(state, 2**N_OBJ)
    arm, pos = divmod(rest, 3**N_OBJ)
    positions = tuple((pos // 3**i) % 3 for i in range(N_OBJ))
    bowl = tuple((b >> i) & 1 for i in range(N_OBJ))
    return arm, positions, bowl


def _holding(positions: tuple[int, ...]) -> int:
    """Index of the object in the arm, -1 if none."""
    for i, p in enumerate(positions):
        if p == IN_ARM:
            return i
    return -1


def _place_of_arm(arm: int) -> int:
    """Object place reachable from the arm place (-1 at home)."""
    return {SHELF: ON_SHELF, BOWL: NEAR_BOWL}.get(arm, -1)


def _available(arm: int, positions: tuple[int, ...]) -> list[bool]:
    held = _holding(positions)
    ok = [False] * len(ACTIONS)
    ok[GO_BOWL] = arm != BOWL
    ok[GO_SHELF] = arm != SHELF
    if held < 0:
        for i in range(N_OBJ):
            ok[GRASP0 + i] = positions[i] == _place_of_arm(arm)
    else:
        ok[POUR] = True
        ok[PUT_DOWN] = arm != HOME
    return ok


def _step(
    arm: int, positions: tuple[int, ...], bowl: tuple[int, ...], action: int
) -> tuple[int, int]:
    """``(next state, outcome)`` of an available action."""
    pos = list(positions)
    new_bowl = list(bowl)
    new_arm = arm
    held = _holding(positions)
    outcome = ONGOING
    if action == GO_BOWL:
        new_arm = BOWL
    elif action == GO_SHELF:
        new_arm = SHELF
    elif GRASP0 <= action < GRASP0 + N_OBJ:
        pos[action - GRASP0] = IN_ARM
    elif action == POUR:
        if arm != BOWL or DESIRED[held] == 0:
            outcome = FAILURE  # onto the floor, or a wrong ingredient into the bowl
        else:
            new_bowl[held] = 1
            if all(new_bowl[i] >= DESIRED[i] for i in range(N_OBJ)):
                outcome = SUCCESS
    elif action == PUT_DOWN:
        pos[held] = _place_of_arm(arm)
    return encode(new_arm, tuple(pos), tuple(new_bowl)), outcome


def describe(state: int) -> dict[str, str]:
    """Human-readable state variables (for the teacher console)."""
    arm, positions, bowl = decode(state)
    out = {"arm": ARM_PLACES[arm]}
    for name, p in zip(OBJECTS, positions, strict=True):
        out[name.lower()] = OBJECT_PLACES[p]
    out["bowl"] = ", ".join(n for n, b in zip(OBJECTS, bowl, strict=True) if b) or "empty"
    return out


def make_kitchen(gamma: float = KITCHEN.gamma) -> TabularTask:
    """The kitchen task with its tables, subgoals (sugar or lemon juice added) and Q*."""
    S, A = STATE_COUNT, len(ACTIONS)
    available = np.zeros((S, A), dtype=bool)
    next_state = np.tile(np.arange(S, dtype=np.int64)[:, None], (1, A))
    outcome = np.zeros((S, A), dtype=np.int8)
    subgoal = np.zeros(S, dtype=bool)
    for s in range(S):
        arm, positions, bowl = decode(s)
        available[s] = _available(arm, positions)
        # eq. 4.3: the bowl holds part of the desired ingredients (one of them, nothing else)
        subgoal[s] = bowl in ((1, 0, 0), (0, 1, 0))
        for a in np.flatnonzero(available[s]):
            next_state[s, a], outcome[s, a] = _step(arm, positions, bowl, int(a))
    reward = np.where(outcome == SUCCESS, 100.0, np.where(outcome == FAILURE, -100.0, 0.0))
    initial = [
        encode(HOME, placement, (0, 0, 0))
        for placement in itertools.product((ON_SHELF, NEAR_BOWL), repeat=N_OBJ)
        if len(set(placement)) == 2  # at least one object at each place
    ]
    return TabularTask(
        name="kitchen",
        action_names=ACTIONS,
        available=available,
        next_state=next_state[None],
        reward=reward[None],
        outcome=outcome[None],
        context_probs=np.ones(1),
        initial_states=np.asarray(initial, dtype=np.int64),
        max_reward=100.0,
        subgoal_states=subgoal,
        structure_advice=np.full(S, NONE, dtype=np.int64),
        hypothesis_advice=np.zeros((0, S), dtype=np.int64),
        describe=describe,
        gamma=gamma,
    )
