"""Salad scenario: reproducible, 150 Hz, marker noise, robot within limits and coupled."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS
from kobo.scenarios import salad


def test_reproducible_by_seed() -> None:
    a = salad.salad_demonstrations(salad.salad_subjects(2, 7)[1], 2, 11)
    b = salad.salad_demonstrations(salad.salad_subjects(2, 7)[1], 2, 11)
    c = salad.salad_demonstrations(salad.salad_subjects(2, 7)[1], 2, 12)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.demo.human, y.demo.human)
        assert x.demo.robot is not None and y.demo.robot is not None
        np.testing.assert_array_equal(x.demo.robot, y.demo.robot)
    assert not np.array_equal(a[0].demo.human, c[0].demo.human)
    assert salad.salad_subjects(3, 1) == salad.salad_subjects(3, 1)
    assert salad.salad_subjects(3, 1) != salad.salad_subjects(3, 2)


def test_demonstrations_layout_rate_and_columns() -> None:
    profile = salad.salad_subjects(1, 0)[0]
    demos = salad.salad_demonstrations(profile, 3, 1)
    assert [d.label for d in demos] == [s for s in salad.SKILLS for _ in range(3)]
    for d in demos:
        np.testing.assert_allclose(np.diff(d.demo.times_s), 1 / 150.0, rtol=1e-9)
        assert d.demo.human.shape[1] == 3 and d.demo.robot_columns == salad.ROBOT_COLUMNS
        # the wrist ends within a few cm of the true goal (marker noise, 1 cm)
        assert np.linalg.norm(d.demo.human[-1] - d.goal_m) < 0.05


def test_robot_within_panda_limits_smooth_and_from_home() -> None:
    lo = np.asarray(PANDA_LIMITS.position_min_rad)
    hi = np.asarray(PANDA_LIMITS.position_max_rad)
    v_max = np.array([2.175] * 4 + [2.61] * 3)
    for profile in salad.salad_subjects(8, 3):
        for d in salad.salad_demonstrations(profile, 4, profile.name.__hash__() % 100):
            q = d.demo.robot
            assert q is not None
            assert np.all(q > lo) and np.all(q < hi)
            np.testing.assert_allclose(q[0], HOME_RAD, atol=0.03)
            velocity = np.diff(q, axis=0) / np.diff(d.demo.times_s)[:, None]
            assert np.all(np.abs(velocity) < 0.5 * v_max)
            acceleration = np.diff(velocity, axis=0) * 150.0
            assert np.abs(acceleration).max() < 10.0  # smooth: no steps


def test_handover_depends_continuously_on_the_human_goal() -> None:
    """Across demonstrations of one skill, the final q1 follows the goal's y (what
    Interaction ProMPs learn); a small goal change gives a small configuration change."""
    demos = [
        d
        for p in salad.salad_subjects(6, 5)
        for d in salad.salad_demonstrations(p, 5, 9, skills=("tomato",))
    ]
    goal_y = np.array([d.goal_m[1] for d in demos])
    q1_end = np.array([d.demo.robot[-1, 0] for d in demos if d.demo.robot is not None])
    assert np.corrcoef(goal_y, q1_end)[0, 1] > 0.9
    g = salad._reference_goal_m("bowl")
    dq = salad.handover_configuration("bowl", g + 0.01) - salad.handover_configuration("bowl", g)
    assert np.abs(dq).max() < 0.05


def test_skills_are_distinct_goals() -> None:
    profile = salad.SubjectProfile(name="ref")
    goals = np.array([profile.nominal_goal_m(s) for s in salad.SKILLS])
    distances = np.linalg.norm(goals[:, None] - goals[None], axis=-1)
    assert distances[np.triu_indices(len(goals), 1)].min() > 0.25


def test_marker_noise_level_in_the_continuous_stream() -> None:
    profile = salad.salad_subjects(1, 2)[0]
    sampled = salad.salad_stream(profile, 4, 300.0)
    residual = sampled.stream.positions_m - sampled.clean_positions_m
    np.testing.assert_allclose(residual.std(axis=0), 0.01, rtol=0.15)
    np.testing.assert_allclose(np.diff(sampled.stream.times_s), 1 / 150.0, rtol=1e-9)
    labels = {s.label for s in sampled.segments if s.kind == "reach"}
    assert set(salad.SKILLS) <= labels and "return" in labels
    assert any(s.kind == "rest" for s in sampled.segments)


def test_calibration_spans_the_workspace_with_z_overshoot() -> None:
    profile = salad.salad_subjects(1, 8)[0]
    cal = salad.calibration_stream(profile, 1, noise_std_m=0.0)
    lo, hi = profile.workspace_m()
    x = cal.positions_m
    np.testing.assert_allclose(x[:, :2].min(axis=0), lo[:2], atol=0.01)
    np.testing.assert_allclose(x[:, :2].max(axis=0), hi[:2], atol=0.01)
    z_lo, z_hi = x[:, 2].min(), x[:, 2].max()
    assert z_lo == pytest.approx(lo[2], abs=0.01)
    assert z_lo + 0.9 * (z_hi - z_lo) == pytest.approx(hi[2], abs=0.01)  # 90 % of z range
    np.testing.assert_allclose(np.diff(cal.times_s), 1 / 150.0, rtol=1e-9)


def test_bad_inputs() -> None:
    with pytest.raises(ValueError, match="unknown salad skill"):
        salad.salad_demonstration(salad.SubjectProfile(name="a"), "soup", 0)
    with pytest.raises(ValueError):
        salad.salad_subjects(0, 0)
    with pytest.raises(ValueError):
        salad.SubjectProfile(name="a", speed=0.0)
