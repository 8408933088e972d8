"""State counts, availability, transitions and rewards of the two tasks of section 4.3."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.learner.tasks import FAILURE, ONGOING, SUCCESS, make_task
from kobo.services.learner.tasks import kitchen as k
from kobo.services.learner.tasks import sorting as so


def test_state_and_action_counts() -> None:
    kitchen, sorting = make_task("kitchen"), make_task("sorting")
    assert (kitchen.state_count, kitchen.action_count) == (648, 7)
    assert (sorting.state_count, sorting.action_count) == (12, 6)
    with pytest.raises(ValueError, match="unknown task 'cooking'"):
        make_task("cooking")


def test_kitchen_encoding_round_trips() -> None:
    for s in range(648):
        arm, positions, bowl = k.decode(s)
        assert k.encode(arm, positions, bowl) == s


def test_kitchen_initial_placements() -> None:
    task = make_task("kitchen")
    placements = set()
    for s in task.initial_states:
        arm, positions, bowl = k.decode(int(s))
        assert arm == k.HOME and bowl == (0, 0, 0)
        assert k.ON_SHELF in positions and k.NEAR_BOWL in positions
        placements.add(positions)
    assert len(placements) == 6


def test_kitchen_availability() -> None:
    task = make_task("kitchen")
    names = task.action_names
    home = k.encode(k.HOME, (k.ON_SHELF, k.NEAR_BOWL, k.ON_SHELF), (0, 0, 0))
    assert [names[a] for a in task.available_actions(home)] == ["GO-TO-BOWL", "GO-TO-SHELF"]
    shelf = k.encode(k.SHELF, (k.ON_SHELF, k.NEAR_BOWL, k.ON_SHELF), (0, 0, 0))
    assert [names[a] for a in task.available_actions(shelf)] == [
        "GO-TO-BOWL",
        "GRASP-SUGAR",
        "GRASP-CHOCOLATE",
    ]
    holding = k.encode(k.SHELF, (k.IN_ARM, k.NEAR_BOWL, k.ON_SHELF), (0, 0, 0))
    assert [names[a] for a in task.available_actions(holding)] == [
        "GO-TO-BOWL",
        "POUR",
        "PUT-DOWN",
    ]


def test_kitchen_optimal_sequence_of_fig_4_4_succeeds_with_reward_100() -> None:
    task = make_task("kitchen")
    s = k.encode(k.HOME, (k.ON_SHELF, k.ON_SHELF, k.NEAR_BOWL), (0, 0, 0))
    sequence = ["GO-TO-SHELF", "GRASP-SUGAR", "GO-TO-BOWL", "POUR", "GO-TO-SHELF", "PUT-DOWN"]
    sequence += ["GRASP-LEMON-JUICE", "GO-TO-BOWL", "POUR"]
    total = 0.0
    for step, name in enumerate(sequence):
        a = task.action_names.index(name)
        assert task.available[s, a], name
        total += task.reward[0, s, a]
        outcome = task.outcome[0, s, a]
        s = int(task.next_state[0, s, a])
        assert outcome == (SUCCESS if step == len(sequence) - 1 else ONGOING)
        if name == "POUR" and step == 3:
            assert task.subgoal_states[s]
    assert total == 100.0


def test_kitchen_failures() -> None:
    task = make_task("kitchen")
    pour = task.action_names.index("POUR")
    floor = k.encode(k.SHELF, (k.IN_ARM, k.ON_SHELF, k.NEAR_BOWL), (0, 0, 0))
    assert task.outcome[0, floor, pour] == FAILURE and task.reward[0, floor, pour] == -100
    chocolate = k.encode(k.BOWL, (k.ON_SHELF, k.ON_SHELF, k.IN_ARM), (0, 0, 0))
    assert task.outcome[0, chocolate, pour] == FAILURE
    assert task.disaster[floor, pour] and task.disaster[chocolate, pour]
    # nothing else is a disaster: only POUR ends an episode badly
    assert set(np.flatnonzero(task.disaster.any(axis=0))) == {pour}


def test_sorting_transitions_and_rewards() -> None:
    task = make_task("sorting")
    names = task.action_names
    home = so.state(so.EMPTY, so.HOME)
    assert [names[a] for a in task.available_actions(home)] == [
        "GO-TO-OBJECT",
        "GO-TO-BOX1",
        "GO-TO-BOX2",
    ]
    at_object = so.state(so.EMPTY, so.OBJECT)
    assert task.available[at_object, so.PICK_UP]
    # the hidden weight decides what PICK-UP reveals
    picked = {int(task.next_state[c, at_object, so.PICK_UP]) for c in range(2)}
    assert picked == {so.state(so.LOW, so.OBJECT), so.state(so.HIGH, so.OBJECT)}
    low_box1 = so.state(so.LOW, so.BOX1)
    assert task.reward[:, low_box1, so.DROP].tolist() == [10.0, 10.0]
    assert task.reward[:, so.state(so.HIGH, so.BOX1), so.DROP].tolist() == [-10.0, -10.0]
    assert task.outcome[0, so.state(so.LOW, so.HOME), so.DROP] == FAILURE
    assert not task.available[home, so.DROP] and not task.available[home, so.PICK_UP]


def test_sorting_optimal_policy_and_human_knowledge() -> None:
    task = make_task("sorting")
    best = {s: set(np.flatnonzero(task.optimal[s])) for s in range(12)}
    assert best[so.state(so.EMPTY, so.HOME)] == {so.GO_OBJECT}
    assert best[so.state(so.EMPTY, so.OBJECT)] == {so.PICK_UP}
    assert best[so.state(so.LOW, so.OBJECT)] == {so.GO_BOX1}
    assert best[so.state(so.HIGH, so.BOX2)] == {so.DROP}
    # structure advice never names a box; hypotheses are the two colour rules
    assert set(task.structure_advice[task.structure_advice >= 0]) == {so.GO_OBJECT, so.PICK_UP}
    low_obj = so.state(so.LOW, so.OBJECT)
    assert task.hypothesis_advice[:, low_obj].tolist() == [so.GO_BOX1, so.GO_BOX2]
    assert task.hypothesis_advice[:, so.state(so.HIGH, so.BOX2)].tolist() == [so.GO_BOX1, so.DROP]
    # the person sees neither the weight nor anything correlated with it
    assert so.describe(so.state(so.LOW, so.BOX1)) == so.describe(so.state(so.HIGH, so.BOX1))


def test_tables_are_read_only() -> None:
    task = make_task("sorting")
    with pytest.raises(ValueError):
        task.reward[0, 0, 0] = 5.0
