"""Spatial deformation (eq. 3.1-3.3): obstacle clearance, mean where free, fallback, gradients."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.common.promp.basis import RBFBasis
from kobo.common.promp.task import TaskProMP
from kobo.scenarios.refill import refill_demonstrations
from kobo.services.adaptation.geometry import segment_distances
from kobo.services.adaptation.spatial import (
    DeformationProblem,
    constraint_values,
    deform,
    obstacle_constraint,
)

START = np.array([0.30, -0.50, 0.10])
GOAL = np.array([0.60, 0.00, 0.10])
HUMAN = np.array([0.95, 0.00, 0.10])


@pytest.fixture(scope="module")
def promp() -> TaskProMP:
    demos = refill_demonstrations(START, GOAL, HUMAN, np.random.default_rng(3))
    return TaskProMP.fit("F->E", demos)


def _problem(
    promp: TaskProMP, obstacles: np.ndarray, eps_o: float = 0.15, eps_w: float = 0.05
) -> DeformationProblem:
    basis: RBFBasis = promp.basis
    S = obstacles.shape[0]
    return DeformationProblem(
        Phi_path=basis(np.linspace(0.0, 1.0, S + 1)),
        obstacles_m=obstacles,
        mean_w=promp.mean_w,
        var_w=promp.var_w,
        w_curr=promp.mean_w,
        phi_now=basis(np.array([0.0]))[0],
        eps_o_m=eps_o,
        eps_w_m2=eps_w**2,
        demo_weights=promp.demo_weights,
        Phi_grid=basis(np.linspace(0.0, 1.0, 30)),
        min_height_m=0.02,
        phi_goal=basis(np.array([1.0]))[0],
    )


def _fixed_obstacle(promp: TaskProMP, S: int = 20, P: int = 50) -> np.ndarray:
    """A cloud of particles around the mean path's midpoint, the same at every step."""
    centre = promp.positions([0.5])[0] + np.array([0.03, 0.0, -0.02])
    cloud = centre + 0.01 * np.random.default_rng(5).normal(size=(P, 3))
    return np.broadcast_to(cloud, (S, P, 3)).copy()


def test_every_segment_keeps_eps_o_from_a_fixed_obstacle(promp: TaskProMP) -> None:
    obstacles = _fixed_obstacle(promp)
    problem = _problem(promp, obstacles)
    mean_clearance = float(np.min(obstacle_constraint(problem, promp.mean_w, hard=True)[0]))
    assert mean_clearance < -0.1  # the mean passes right through the obstacle
    result = deform(problem)
    assert result.feasible, result.reason
    # Check on a dense resampling of the deformed path, not only the solver's segments.
    y = promp.positions(np.linspace(0.0, 1.0, 400), result.w)
    dense = np.linalg.norm(y[:, None, :] - obstacles[0][None, :, :], axis=2).min()
    assert dense >= 0.15 - 1e-3
    d, _, _ = segment_distances(
        promp.positions(np.linspace(0, 1, 21), result.w)[:-1],
        promp.positions(np.linspace(0, 1, 21), result.w)[1:],
        obstacles,
    )
    assert d.min() >= 0.15 - 1e-3
    # Bounded: the end points stay where the demonstrations put them.
    np.testing.assert_allclose(y[0], START, atol=0.03)
    np.testing.assert_allclose(y[-1], GOAL, atol=0.03)


def test_stays_at_the_mean_where_no_obstacle_is(promp: TaskProMP) -> None:
    far = np.full((20, 50, 3), 0.0) + np.array([-1.0, 1.0, 0.5])
    result = deform(_problem(promp, far))
    assert result.feasible and result.iterations == 0
    np.testing.assert_array_equal(result.w, promp.mean_w)


def test_deformation_is_local_to_the_obstacle(promp: TaskProMP) -> None:
    """Diagonal Mahalanobis (thesis fig. 3.2 a): far from the obstacle the path stays put."""
    obstacles = _fixed_obstacle(promp)
    result = deform(_problem(promp, obstacles))
    z = np.linspace(0.0, 1.0, 101)
    shift = np.linalg.norm(promp.positions(z, result.w) - promp.positions(z), axis=1)
    assert shift[50] > 0.1
    assert shift[0] < 0.02 and shift[-1] < 0.02


def test_infeasible_deformation_keeps_the_current_weights(promp: TaskProMP) -> None:
    # The obstacle sits on the goal, which every demonstration ends at and the variance
    # pins: no bounded deformation clears it.
    on_goal = np.broadcast_to(GOAL, (20, 50, 3)).copy()
    problem = _problem(promp, on_goal, eps_w=0.01)
    result = deform(problem)
    assert not result.feasible
    assert result.reason
    np.testing.assert_array_equal(result.w, problem.w_curr)
    assert result.min_distance_m < 0.15


def test_jump_bound_holds(promp: TaskProMP) -> None:
    obstacles = _fixed_obstacle(promp)
    basis = promp.basis
    S = obstacles.shape[0]
    problem = DeformationProblem(
        Phi_path=basis(np.linspace(0.3, 0.8, S + 1)),
        obstacles_m=obstacles,
        mean_w=promp.mean_w,
        var_w=promp.var_w,
        w_curr=promp.mean_w,
        phi_now=basis(np.array([0.3]))[0],
        eps_o_m=0.15,
        eps_w_m2=0.02**2,
        demo_weights=promp.demo_weights,
    )
    result = deform(problem)
    jump = promp.positions([0.3], result.w)[0] - promp.positions([0.3])[0]
    if result.feasible:
        assert float(jump @ jump) <= 0.02**2 * 1.001
    assert np.all(constraint_values(problem, result.w)[S:] >= -1e-6) or not result.feasible


def test_goal_bound_holds_after_deformation(promp: TaskProMP) -> None:
    result = deform(_problem(promp, _fixed_obstacle(promp)))
    end = promp.positions([1.0], result.w)[0]
    assert np.linalg.norm(end - promp.positions([1.0])[0]) <= 0.02 + 1e-4


@pytest.mark.parametrize("hard", [False, True])
def test_analytic_jacobian_matches_finite_differences(promp: TaskProMP, hard: bool) -> None:
    problem = _problem(promp, _fixed_obstacle(promp))
    w = promp.demo_weights[-1] + 1e-3 * np.random.default_rng(7).normal(size=promp.mean_w.size)
    _, jac = obstacle_constraint(problem, w, hard=hard)
    h = 1e-7
    fd = np.empty_like(jac)
    for i in range(w.size):
        e = np.zeros_like(w)
        e[i] = h
        fd[:, i] = (
            obstacle_constraint(problem, w + e, hard=hard)[0]
            - obstacle_constraint(problem, w - e, hard=hard)[0]
        ) / (2 * h)
    np.testing.assert_allclose(jac, fd, atol=1e-5)


def test_analytic_and_finite_difference_solvers_agree(promp: TaskProMP) -> None:
    problem = _problem(promp, _fixed_obstacle(promp))
    analytic = deform(problem, analytic=True)
    numeric = deform(problem, analytic=False)
    assert analytic.feasible and numeric.feasible
    assert analytic.mahalanobis == pytest.approx(numeric.mahalanobis, rel=0.05)


def test_bad_shapes_are_rejected(promp: TaskProMP) -> None:
    with pytest.raises(ValueError, match="obstacles_m"):
        _problem(promp, np.zeros((20, 5, 2)))
