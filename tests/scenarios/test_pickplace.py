"""Pick-and-place scenario: task order, dwells at the true goals, noise, step API."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.scenarios.motion import Segment
from kobo.scenarios.pickplace import GOALS, LAYOUT, PickPlaceHuman, pickplace_stream


def test_reproducible_by_seed() -> None:
    a = pickplace_stream(3, 20.0)
    b = pickplace_stream(3, 20.0)
    c = pickplace_stream(4, 20.0)
    np.testing.assert_array_equal(a.sampled.stream.positions_m, b.sampled.stream.positions_m)
    assert [v.goal for v in a.visits] == [v.goal for v in b.visits]
    assert not np.array_equal(a.sampled.stream.positions_m, c.sampled.stream.positions_m)


def test_visits_follow_the_task_in_free_order() -> None:
    scenario = pickplace_stream(5, 200.0)
    sequence = [v.goal for v in scenario.visits]
    cycles = [sequence[i : i + 4] for i in range(0, len(sequence) - 3, 4)]
    assert len(cycles) >= 10
    for cycle in cycles:
        assert sorted(cycle[:2]) == ["D", "E"] and cycle[2:] == ["B", "C"]
    firsts = {c[0] for c in cycles}
    assert firsts == {"D", "E"}  # the order of the part boxes varies
    times = [(v.arrive_s, v.leave_s) for v in scenario.visits]
    assert all(a < b for a, b in times)
    assert all(times[i][1] < times[i + 1][0] for i in range(len(times) - 1))


def test_dwells_are_zero_velocity_at_the_true_goals() -> None:
    scenario = pickplace_stream(6, 120.0)
    t = scenario.sampled.stream.times_s
    x = scenario.sampled.stream.positions_m
    clean = scenario.sampled.clean_positions_m
    assert set(scenario.goals_m) == set(GOALS)
    rests: dict[str, list[np.ndarray]] = {g: [] for g in GOALS}
    for visit in scenario.visits:
        if visit.leave_s >= t[-1]:
            continue  # cut short by the end of the recording
        inside = (t >= visit.arrive_s) & (t < visit.leave_s)
        assert inside.sum() >= 0.4 * 150 * 0.9
        assert np.ptp(clean[inside], axis=0).max() < 1e-9  # at rest
        # one visit: part placement jitter (1.5 cm) plus slow marker error (1 cm)
        assert np.linalg.norm(x[inside].mean(axis=0) - scenario.goals_m[visit.goal]) < 0.08
        rests[visit.goal].append(x[inside])
    for goal, samples in rests.items():
        # all rests at a goal: their mean is well within the 5 cm of thesis table 3.1
        center = np.vstack(samples).mean(axis=0)
        assert np.linalg.norm(center - scenario.goals_m[goal]) < 0.02
    residual = x - clean
    np.testing.assert_allclose(residual.std(axis=0), 0.01, rtol=0.2)
    np.testing.assert_allclose(np.diff(t), 1 / 150.0, rtol=1e-9)


def test_step_by_step_generator_for_a_reactive_human() -> None:
    human = PickPlaceHuman(np.random.default_rng(0))
    goals = [human.next_goal() for _ in range(8)]
    assert sorted(goals[:2]) == ["D", "E"] and goals[2:4] == ["B", "C"]
    here = np.array([0.7, 0.1, 0.2])  # wherever the person was interrupted
    seg = human.reach(here, "E", 10.0)
    assert isinstance(seg, Segment) and seg.t_start_s == 10.0
    np.testing.assert_allclose(seg.position_at([10.0])[0], here)
    assert np.linalg.norm(seg.end_m - LAYOUT.position("E")) < 0.06
    assert seg.speed_at([seg.t_start_s, seg.t_end_s]) == pytest.approx([0.0, 0.0])
    pause = human.rest(here, 10.0, 0.5)
    assert pause.kind == "rest" and pause.t_end_s == 10.5
    fixed = human.reach(here, "B", 0.0, target_m=LAYOUT.position("B"))
    np.testing.assert_allclose(fixed.end_m, LAYOUT.B)


def test_layout_fits_a_panda_on_the_table() -> None:
    for name in ("E", "F"):
        assert np.linalg.norm(LAYOUT.position(name)) < 0.8  # Panda reach 0.855 m
    goals = np.array(list(LAYOUT.goals().values()))
    spread = np.linalg.norm(goals[:, None] - goals[None], axis=-1)
    assert spread[np.triu_indices(4, 1)].min() > 0.2  # goals are separable at 5 cm


def test_the_generator_gives_shoulder_and_elbow_markers_of_a_two_link_arm() -> None:
    from kobo.common.bodies import ArmModel

    arm = ArmModel()
    stream = pickplace_stream(4, 10.0).with_arm(arm)
    assert stream.elbows_m is not None and stream.shoulders_m is not None
    upper = np.linalg.norm(stream.elbows_m - stream.shoulders_m, axis=1)
    assert np.allclose(upper, arm.upper_arm_m, atol=1e-6)
