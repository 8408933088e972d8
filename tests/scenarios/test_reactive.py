"""The reactive simulated person of the fig. 3.5 task."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from kobo.scenarios.pickplace import LAYOUT
from kobo.scenarios.reactive import ReactiveHuman, point_segment_distance

FAR = np.array([0.0, -0.8, 0.5])  # a robot far from everything


def _run(
    human: ReactiveHuman, robot_at: Callable[[float], np.ndarray], seconds: float
) -> list[np.ndarray]:
    out = []
    for k in range(int(seconds * 150)):
        t = k / 150.0
        out.append(human.position_at(t, robot_at(t)))
    return out


def test_unblocked_person_does_the_task_without_waiting() -> None:
    human = ReactiveHuman(0)
    path = _run(human, lambda _: FAR, 30.0)
    assert human.stats.idle_s == 0.0 and human.stats.waits == 0
    assert human.stats.assemblies >= 2  # D/E, B, C cycles take ~8 s
    visited = np.array(path)
    for goal in ("D", "E", "B", "C"):
        assert np.min(np.linalg.norm(visited - LAYOUT.position(goal), axis=1)) < 0.05


def test_person_waits_while_the_robot_blocks_the_next_reach() -> None:
    human = ReactiveHuman(1, block_radius_m=0.15)
    box_e = LAYOUT.position("E")
    # The robot sits on box E for the first 20 s, then leaves.
    _run(human, lambda t: box_e if t < 20.0 else FAR, 40.0)
    assert human.stats.waits >= 1
    assert human.stats.idle_s > 1.0
    assert human.stats.assemblies >= 1  # the task resumes once the robot is gone


def test_point_segment_distance() -> None:
    a, b = np.zeros(3), np.array([1.0, 0.0, 0.0])
    assert point_segment_distance(np.array([0.5, 0.2, 0.0]), a, b) == pytest.approx(0.2)
    assert point_segment_distance(np.array([2.0, 0.0, 0.0]), a, b) == pytest.approx(1.0)
    assert point_segment_distance(np.array([0.0, 0.0, 3.0]), a, a) == pytest.approx(3.0)


def test_bad_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="block_radius_m"):
        ReactiveHuman(0, block_radius_m=-1.0)
