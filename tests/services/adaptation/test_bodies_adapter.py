"""The adaptation against body geometry: link capsules, arm capsules, SSM, retreat."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import msgspec
import numpy as np
import pytest

from kobo.common.bodies import ArmModel, Capsules, PandaBodies, clearance, segment_distances
from kobo.common.promp.task import TaskProMP
from kobo.scenarios.pickplace import LAYOUT
from kobo.scenarios.refill import learn_refill_promps
from kobo.services.adaptation.adapter import (
    Adapter,
    Prediction,
    bounded_clearances,
    cluster_particles,
)
from kobo.services.adaptation.config import AdapterConfig
from kobo.services.adaptation.geometry import TranslatedPairs
from kobo.services.adaptation.links import LinkModel, link_model
from kobo.services.adaptation.spatial import (
    _BALL_INRADIUS,
    _BALL_NORMALS,
    DeformationProblem,
    _elastic_qp,
    _is_feasible,
    _objective,
    _solve_convex,
    choose_warm_start,
    deform,
    obstacle_constraint,
)

# Behaviour tests: no wall-time budget (see test_adapter.py).
UNTIMED = AdapterConfig(max_solve_ms=1e6)


@pytest.fixture(scope="module")
def refill() -> tuple[TaskProMP, LinkModel]:
    promp = learn_refill_promps(LAYOUT, np.random.default_rng(7))["F->E"]
    return promp, link_model(promp)


def _cloud(centre: np.ndarray, now_s: float, seed: int = 0) -> Prediction:
    rng = np.random.default_rng(seed)
    times = now_s + 0.1 * np.arange(1, 21, dtype=np.float64)
    return Prediction(times, np.asarray(centre + 0.01 * rng.normal(size=(50, 20, 3))))


def test_link_model_matches_forward_kinematics_at_its_grid(refill) -> None:  # type: ignore[no-untyped-def]
    promp, links = refill
    assert links.q_rad is not None and links.indices is not None
    bodies = PandaBodies()
    for g in (0, 10, 39):
        caps = bodies.capsules(links.q_rad[g])
        tcp = bodies.tcp()
        assert np.allclose(caps.starts[links.indices], tcp + links.starts_m[g], atol=1e-9)
        # the TCP of the IK solution is on the ProMP's mean path
        assert np.allclose(tcp, promp.positions([links.phases[g]])[0], atol=1e-3)
    assert set(links.names) >= {"hand_geom", "link7_geom", "link5_geom"}


def test_clusters_are_conservative() -> None:
    rng = np.random.default_rng(1)
    particles = rng.normal(size=(5, 50, 3)) * 0.05
    centres, grow = cluster_particles(particles, 0.02)
    assert centres.shape[0] == 5 and centres.shape[1] <= 50
    gap = np.linalg.norm(particles[:, :, None, :] - centres[:, None, :, :], axis=3).min(axis=2)
    assert np.all(gap <= grow + 1e-12)


def test_cluster_padding_is_parked_far_and_never_repeats_a_centre() -> None:
    rng = np.random.default_rng(3)
    scale = np.array([0.01, 0.02, 0.05, 0.1, 0.2, 0.3])[:, None, None]
    particles = rng.normal(size=(6, 40, 3)) * scale
    centres, _ = cluster_particles(particles, 0.02)
    for step in centres:
        real = step[step[:, 0] < 100.0]
        assert len(np.unique(real, axis=0)) == len(real)  # no row twice for the solver
        assert np.all(step[step[:, 0] >= 100.0] == 1e3)


def test_shared_per_replan_quantities_equal_their_recomputation(refill) -> None:  # type: ignore[no-untyped-def]
    """The memos of a replan (basis at the phase, the current clearance) change no number."""
    from kobo.services.adaptation.spatial import current_clearance, with_eps_o

    promp, _ = refill
    problem = _rigid_problem(refill)
    eps = np.full(problem.Phi_path.shape[0] - 1, 0.04)
    assert current_clearance(problem) == current_clearance(replace(problem, eps_o_m=eps))
    shared = with_eps_o(problem, eps)
    assert shared.__dict__["_current_m"] == current_clearance(problem)
    adapter = Adapter(promp, UNTIMED, "spatial", 0.0, links=refill[1])
    for t in (0.1, 0.2, 0.3):
        adapter.replan(t, [_cloud(promp.positions([0.8])[0], t)])
        want = promp.positions([adapter.phase], adapter.w)[0]
        assert np.array_equal(adapter.current_position(), want)


def test_bounded_clearances_are_exact_below_the_threshold_and_bounds_above() -> None:
    rng = np.random.default_rng(2)
    r0, r1, h0, h1 = (rng.normal(size=(200, 3)) * 0.3 for _ in range(4))
    rr, hr = np.full(200, 0.03), np.full(200, 0.05)
    got = bounded_clearances(r0, r1, rr, h0, h1, hr, 0.1)
    for i in range(200):
        exact = clearance(
            Capsules(r0[i : i + 1], r1[i : i + 1], rr[i : i + 1]),
            Capsules(h0[i : i + 1], h1[i : i + 1], hr[i : i + 1]),
        ).distance_m
        if exact <= 0.1:
            assert got[i] == pytest.approx(exact)
        else:
            assert got[i] <= exact + 1e-12 and (got[i] > 0.1 or got[i] == pytest.approx(exact))
    # Only the minimum wanted: it is exact, and nothing is reported below it.
    grid = (r0[:20, None], r1[:20, None], rr[:20, None], h0[None], h1[None], hr[None])
    exact_all = bounded_clearances(*grid, np.inf)
    lowest = bounded_clearances(*grid, np.inf, exact_min=True)
    assert float(lowest.min()) == pytest.approx(float(exact_all.min()), abs=1e-12)
    assert np.all(lowest <= exact_all + 1e-12)


@pytest.mark.parametrize("spread", [0.02, 0.3, 3.0])
def test_an_exact_minimum_equals_the_minimum_of_all_exact_pairs(spread: float) -> None:
    """The exact minimum from the pairs of smallest bounds is the same number as the minimum
    over every pair evaluated exactly: with long capsules many bounds lie below it (the
    candidates do not suffice, every pair within is evaluated), with spread ones few do;
    above ``exact_below_m`` it is a bound, as before (issue 12)."""
    rng = np.random.default_rng(7)
    r0 = rng.normal(size=(8, 1, 3)) * spread
    r1 = r0 + rng.normal(size=(8, 1, 3)) * 0.2
    h0 = rng.normal(size=(1, 80, 3)) * spread
    h1 = h0 + rng.normal(size=(1, 80, 3)) * 0.2
    rr, hr = np.full((8, 1), 0.03), np.full((1, 80), 0.05)
    exact_all = bounded_clearances(r0, r1, rr, h0, h1, hr, np.inf)
    assert float(bounded_clearances(r0, r1, rr, h0, h1, hr, np.inf, exact_min=True).min()) == (
        float(exact_all.min())
    )
    for below in (float(exact_all.min()) - 0.05, float(exact_all.min()) + 0.05):
        got = bounded_clearances(r0, r1, rr, h0, h1, hr, below, exact_min=True)
        if below >= float(exact_all.min()):
            assert float(got.min()) == float(exact_all.min())
        else:  # the minimum is above the threshold: a lower bound above it
            assert below < float(got.min()) <= float(exact_all.min())


def test_rigid_pair_jacobian_matches_finite_differences(refill) -> None:  # type: ignore[no-untyped-def]
    promp, links = refill
    problems = []
    adapter = Adapter(promp, UNTIMED, "spatial", 0.0, problem_sink=problems.append, links=links)
    centre = promp.positions([0.8])[0] + np.array([0.08, -0.10, -0.02])
    adapter.replan(0.05, [_cloud(centre, 0.05)])
    assert problems and problems[0].rigid_pairs
    problem = problems[0]
    w = problem.mean_w + 0.01 * np.random.default_rng(3).normal(size=problem.mean_w.shape)
    _, jac = obstacle_constraint(problem, w, hard=False)
    h = 1e-6
    for i in range(0, w.size, 3):
        e = np.zeros_like(w)
        e[i] = h
        fd = (obstacle_constraint(problem, w + e)[0] - obstacle_constraint(problem, w - e)[0]) / (
            2 * h
        )
        assert np.allclose(jac[:, i], fd, atol=1e-5)


def _random_axes(rng: np.random.Generator, S: int, J: int) -> tuple[np.ndarray, ...]:
    """Robot axis offsets and human axes (S, J, 3) each: ``oa, ob, ha, hb``."""
    oa = 0.1 * rng.normal(size=(S, J, 3))
    ob = oa + 0.1 * rng.normal(size=(S, J, 3))
    ha = 0.3 * rng.normal(size=(S, J, 3))
    hb = ha + 0.1 * rng.normal(size=(S, J, 3))
    return oa, ob, ha, hb


@pytest.mark.parametrize("batch", [(), (4,)])
def test_translated_pairs_match_the_generic_segment_distances(batch) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(4)
    S, J = 6, 9
    oa, ob, ha, hb = _random_axes(rng, S, J)
    ob[0, :2] = oa[0, :2]  # robot axis a point
    hb[1, :2] = ha[1, :2]  # human axis a point
    ob[2, 0], hb[2, 0] = oa[2, 0], ha[2, 0]  # both
    hb[3, :3] = ha[3, :3] + 2.0 * (ob[3, :3] - oa[3, :3])  # parallel axes
    y = 0.2 * rng.normal(size=(*batch, S, 3))
    d, s, diff = TranslatedPairs(oa, ob, ha, hb).closest(y)
    want_d, want_s, _, want_diff = segment_distances(
        y[..., None, :] + oa, y[..., None, :] + ob, ha, hb
    )
    assert d.shape == (*batch, S, J)
    assert np.allclose(d, want_d, atol=1e-12)
    assert np.allclose(s, want_s, atol=1e-12)
    assert np.allclose(np.moveaxis(diff, 0, -1), want_diff, atol=1e-12)


def _rigid_problem(refill) -> DeformationProblem:  # type: ignore[no-untyped-def]
    promp, links = refill
    problems: list[DeformationProblem] = []
    adapter = Adapter(promp, UNTIMED, "spatial", 0.0, problem_sink=problems.append, links=links)
    centre = promp.positions([0.8])[0] + np.array([0.08, -0.10, -0.02])
    adapter.replan(0.05, [_cloud(centre, 0.05)])
    assert problems and problems[0].rigid_pairs
    return problems[0]


@pytest.mark.parametrize("hard", [False, True])
def test_fast_constraints_equal_the_reference_formulation(refill, hard) -> None:  # type: ignore[no-untyped-def]
    problem = _rigid_problem(refill)
    rng = np.random.default_rng(5)
    for _ in range(3):
        w = problem.mean_w + 0.01 * rng.normal(size=problem.mean_w.shape)
        value, jac = obstacle_constraint(problem, w, hard=hard)
        want_value, want_jac = obstacle_constraint(problem, w, hard=hard, reference=True)
        assert np.allclose(value, want_value, atol=1e-12)
        assert np.allclose(jac, want_jac, atol=1e-10)


@pytest.mark.parametrize("solver", ["slsqp", "convex"])
def test_fast_solver_solves_as_the_reference_does(refill, solver) -> None:  # type: ignore[no-untyped-def]
    problem = _rigid_problem(refill)
    fast = deform(problem, prefilter=48, solver=solver)
    reference = deform(problem, prefilter=48, reference=True)
    assert fast.feasible and reference.feasible and fast.iterations > 0
    assert fast.min_distance_m >= float(np.max(problem.eps_o)) - 1e-3
    # the same problem: the same optimum, up to SLSQP's relative tolerance (the convex
    # solver's hard constraints are a little less conservative than the soft minimum)
    assert fast.mahalanobis == pytest.approx(reference.mahalanobis, rel=0.05)


def test_pair_clearance_linearisation_is_a_lower_bound() -> None:
    """The convex solver's premise: a translated capsule's clearance is convex in ``y``."""
    rng = np.random.default_rng(11)
    S, J = 5, 12
    oa, ob, ha, hb = _random_axes(rng, S, J)
    pairs = TranslatedPairs(oa, ob, ha, hb)
    for _ in range(20):
        y, y_new = 0.3 * rng.normal(size=(2, S, 3))
        d, _, diff = pairs.closest(y)
        d_new = pairs.closest(y_new)[0]
        normal = diff / d  # (3, S, J)
        linear = d + np.einsum("ksj,sk->sj", normal, y_new - y)
        assert np.all(d_new >= linear - 1e-12)


def test_convex_iterates_stay_feasible_and_never_move_away_from_the_mean(refill) -> None:  # type: ignore[no-untyped-def]
    problem = _rigid_problem(refill)
    x0 = choose_warm_start(problem)
    objectives, feasible = [], []
    for k in range(1, 7):
        w = _solve_convex(problem, x0, k, 0.0, math.inf)[0]
        feasible.append(_is_feasible(problem, w)[0])
        objectives.append(_objective(problem, w)[0])
    assert feasible[-1] and objectives[-1] < _objective(problem, x0)[0]
    first = feasible.index(True)
    # once an iterate is feasible every later one is, and |u|^2 does not grow
    assert all(feasible[first:])
    later = objectives[first:]
    assert all(b <= a * (1 + 1e-9) for a, b in itertools.pairwise(later))


def test_the_ball_polytope_lies_inside_the_ball_and_keeps_most_of_it() -> None:
    """The convex solver's jump and goal bounds: {e_i . d <= h} inside |d| <= 1, by sampling."""
    rng = np.random.default_rng(3)
    assert np.allclose(np.linalg.norm(_BALL_NORMALS, axis=1), 1.0)
    directions = rng.normal(size=(20000, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    # the polytope's radius along each direction: h over the largest e_i . direction
    reach = _BALL_INRADIUS / np.max(directions @ _BALL_NORMALS.T, axis=1)
    assert reach.max() <= 1.0 + 1e-12  # inside the ball: the bounds are never exceeded
    assert reach.min() >= 0.93  # and it keeps at least 93 % of the radius


def test_convex_solution_keeps_the_jump_and_goal_balls(refill) -> None:  # type: ignore[no-untyped-def]
    problem = _rigid_problem(refill)
    w = _solve_convex(problem, choose_warm_start(problem), 40, 0.0, math.inf)[0]
    jump = (w - problem.w_curr).reshape(3, -1) @ problem.phi_now
    assert float(jump @ jump) <= problem.eps_w_m2 * (1.0 + 1e-9)
    if problem.phi_goal is not None:
        end = (w - problem.mean_w).reshape(3, -1) @ problem.phi_goal
        assert float(np.linalg.norm(end)) <= problem.goal_tolerance_m * (1.0 + 1e-9)


def test_elastic_qp_least_violation_when_inconsistent_and_the_plain_qp_otherwise() -> None:
    """From an infeasible start the convex solver's QP may be inconsistent (issue 10: the
    SLSQP run after it cost 25-200 ms); its elastic form always has a solution."""
    # u0 >= 1 and -u0 >= 0 (u0 <= 0): no solution; the least largest violation is 0.5 each
    rows = np.array([[1.0, 0.0], [-1.0, 0.0]])
    u, slack = _elastic_qp(rows, np.array([1.0, 0.0]))
    assert slack == pytest.approx(0.5, abs=1e-6) and u[0] == pytest.approx(0.5, abs=1e-6)
    # consistent rows: the minimum-norm point of the plain QP, up to the penalty's 1e-8 m
    u, slack = _elastic_qp(np.array([[1.0, 1.0]]), np.array([2.0]))
    assert slack < 1e-7
    assert np.allclose(u, [1.0, 1.0], atol=1e-6)


def _robot_clearance(adapter: Adapter, links: LinkModel, wrist: np.ndarray) -> float:
    tcp = adapter.current_position()
    a, b = links.capsules([adapter.phase])
    robot = Capsules(tcp + a[0], tcp + b[0], links.radii_m)
    return clearance(robot, ArmModel().capsules(wrist, LAYOUT.shoulder)).distance_m


@pytest.mark.parametrize("mode", ["spatial", "temporal", "combined"])
def test_adaptive_modes_keep_the_links_off_a_resting_arm(refill, mode) -> None:  # type: ignore[no-untyped-def]
    promp, links = refill
    wrist = promp.positions([0.8])[0] + np.array([0.08, -0.10, -0.02])
    plain = Adapter(promp, UNTIMED, "none", 0.0, links=links)
    adapter = Adapter(promp, UNTIMED, mode, 0.0, links=links)
    closest_none, closest = np.inf, np.inf
    t = 0.0
    while t < 4.0:  # the arm is reached after ~2.4 s
        t += 0.1
        cloud = [_cloud(wrist, t, seed=int(t * 100))]
        plain.replan(t, cloud)
        adapter.replan(t, cloud)
        closest_none = min(closest_none, _robot_clearance(plain, links, wrist))
        closest = min(closest, _robot_clearance(adapter, links, wrist))
    assert closest_none < 0.0  # the mean path runs through the arm
    assert closest > 0.03  # eps_o 0.06 on the predicted (noisy) arm, 3 cm slack


def test_a_person_coming_closer_makes_the_robot_back_away(refill) -> None:  # type: ignore[no-untyped-def]
    promp, links = refill
    config = msgspec.structs.replace(UNTIMED, eps_o_m=0.06)
    adapter = Adapter(promp, config, "temporal", 0.0, links=links)
    t = 0.0
    while adapter.phase < 0.5:
        t += 0.05
        adapter.replan(t)
    here = adapter.current_position()
    start_phase = adapter.phase
    # an arm whose hand comes straight at the gripper, 0.2 m/s
    plans = []
    for k in range(30):
        t += 0.05
        wrist = here + np.array([0.25 - 0.01 * k, 0.0, 0.0])
        times = t + 0.1 * np.arange(1, 21)
        future = wrist[None, :] - np.outer(0.02 * np.arange(1, 21), [1.0, 0.0, 0.0])
        particles = np.repeat(future[None], 20, axis=0)
        plans.append(adapter.replan(t, [Prediction(times, particles)]))
    assert any(p.fallback == "retreat" for p in plans)
    assert adapter.phase == pytest.approx(start_phase, abs=0.02)  # stands still on the phase
    # and backs away from the hand (which comes along -x)
    assert adapter.current_position()[0] < here[0] - 0.02


def test_observed_joints_correct_the_link_model(refill) -> None:  # type: ignore[no-untyped-def]
    """A robot whose posture drifted (same TCP path, other elbow) is protected as it is."""
    promp, links = refill
    adapter = Adapter(promp, UNTIMED, "temporal", 0.0, links=links)
    q = np.array(links.q_rad[0]) + np.array([0.3, 0.0, -0.3, 0.0, 0.0, 0.0, 0.0])
    real_a, real_b = links.observed_offsets(q)
    model_a, _ = adapter.link_offsets([adapter.phase])
    assert float(np.max(np.linalg.norm(model_a[0] - real_a, axis=1))) > 0.01  # the drift
    adapter.replan(0.05, observed_tcp_m=promp.positions([0.0])[0], observed_q_rad=q)
    a, b = adapter.link_offsets([adapter.phase])
    np.testing.assert_allclose(a[0], real_a, atol=1e-6)
    np.testing.assert_allclose(b[0], real_b, atol=1e-6)
    # the memo the observation leaves for the clearance now is the offsets as computed anew
    model_a, model_b = links.capsules([adapter.phase])
    np.testing.assert_array_equal(a, model_a + (real_a - model_a[0]))
    np.testing.assert_array_equal(b, model_b + (real_b - model_b[0]))


def test_retreat_threshold_is_the_protective_distance_at_rest(refill) -> None:  # type: ignore[no-untyped-def]
    promp, links = refill
    adapter = Adapter(promp, UNTIMED, "temporal", 0.0, links=links)
    ssm = UNTIMED.ssm
    at_rest = ssm.human_speed_m_s * ssm.reaction_time_s + ssm.uncertainty_m
    assert adapter.retreat_threshold_m() >= max(at_rest, UNTIMED.retreat_below_m)
    assert adapter.retreat_threshold_m() < at_rest + 0.02  # t_j of the Panda is small


@pytest.mark.parametrize("mode", ["spatial", "temporal", "combined"])
def test_a_motion_retreated_near_its_end_is_done_only_back_at_its_goal(refill, mode) -> None:  # type: ignore[no-untyped-def]
    """A retreat near the end shifts the goal with the path; its phase running out is no arrival.

    Issue 10, combined seed 11: an F->E motion retreated from the person at E, then ran out its
    phase along the shifted path (temporal fallback) 0.5 m from E and counted as delivered;
    the E->F plan then started at E, and the robot crossed the table at 2.4 m/s to it, into
    the person (0.036 m).
    """
    promp, links = refill
    adapter = Adapter(promp, UNTIMED, mode, 0.0, links=links)
    goal = promp.positions([1.0])[0]
    t = 0.0
    while adapter.phase < 0.9:
        t += 0.05
        adapter.replan(t)
    here = adapter.current_position()
    # a hand coming straight at the gripper at 0.4 m/s from the person's side (+x)
    plans = []
    for k in range(20):
        t += 0.05
        wrist = here + np.array([0.25 - 0.02 * k, 0.0, 0.0])
        times = t + 0.1 * np.arange(1, 21)
        future = wrist[None, :] - np.outer(0.04 * np.arange(1, 21), [1.0, 0.0, 0.0])
        plans.append(adapter.replan(t, [Prediction(times, np.repeat(future[None], 20, axis=0))]))
    assert any(p.fallback == "retreat" for p in plans)
    assert float(np.linalg.norm(promp.positions([1.0], adapter.w)[0] - goal)) > 0.05
    # the phase runs out on the shifted path (as the temporal fallback let it), the person gone
    adapter.scaler.state = replace(adapter.scaler.state, z=1.0)
    here = adapter.current_position()
    replans = 0
    while not adapter.done and replans < 100:
        t += 0.05
        plan = adapter.replan(t)
        replans += 1
        # back to the goal within the jump bound per replan, not in one jump
        assert float(np.linalg.norm(plan.positions_m[0] - here)) <= UNTIMED.eps_w_m + 1e-9
        here = plan.positions_m[0]
    assert adapter.done and replans > 1
    assert float(np.linalg.norm(here - goal)) <= UNTIMED.goal_tolerance_m + 1e-3


def test_a_retreat_keeps_pace_with_a_fast_reach_up_to_the_ssm_speed(refill) -> None:  # type: ignore[no-untyped-def]
    """A hand reaching at 2 m/s: the robot backs away faster than eps_w per replan, up to v_h.

    Issue 10, temporal seed 14: backing away at most eps_w (3 cm) per replan, 0.56 m/s, the
    robot was caught up by a person reaching at 1-1.2 m/s for the box it stood in (0.057 m).
    """
    promp, links = refill
    adapter = Adapter(promp, UNTIMED, "temporal", 0.0, links=links)
    t = 0.0
    while adapter.phase < 0.5:
        t += 0.05
        adapter.replan(t)
    here = adapter.current_position()
    steps = []
    for k in range(6):
        t += 0.05
        wrist = here + np.array([0.6 - 0.1 * k, 0.0, 0.0])
        times = t + 0.1 * np.arange(1, 21)
        future = wrist[None, :] - np.outer(0.2 * np.arange(1, 21), [1.0, 0.0, 0.0])
        before = adapter.current_position()
        plan = adapter.replan(t, [Prediction(times, np.repeat(future[None], 20, axis=0))])
        if plan.fallback == "retreat":
            steps.append(float(np.linalg.norm(adapter.current_position() - before)))
    assert steps
    assert max(steps) > UNTIMED.eps_w_m  # keeps pace with the hand
    assert max(steps) <= UNTIMED.ssm.human_speed_m_s * 0.05 + 1e-9  # but no faster than v_h


def test_spatial_stopped_on_a_retreated_path_relaxes_it_towards_the_mean(refill) -> None:  # type: ignore[no-untyped-def]
    """Stopped because no deformation is feasible, on a path a retreat shifted: back to the mean.

    Issue 10, spatial seeds 2 and 4: after three retreats no deformation was feasible (the
    jump bound ties the plan to the shifted path, the Mahalanobis bound to the mean), and
    the robot stood still for the remaining 1,115 replans of the run: 0 pieces.
    """
    promp, links = refill
    adapter = Adapter(promp, UNTIMED, "spatial", 0.0, links=links)
    t = 0.0
    while adapter.phase < 0.3:
        t += 0.05
        adapter.replan(t)
    # a retreat's shift: 0.25 m sideways around the current phase, not checked by a solve
    phi = promp.basis(np.array([adapter.phase]))[0]
    adapter.w = adapter.w + np.outer([0.0, 0.25, 0.0], phi / float(phi @ phi)).reshape(-1)
    adapter._w_verified = False
    goal = promp.positions([1.0])[0]

    def off_mean() -> float:
        z = np.array([adapter.phase])
        return float(np.linalg.norm(promp.positions(z, adapter.w)[0] - promp.positions(z)[0]))

    # a person resting their hand on the goal: the motion must end there, so nothing is
    # feasible, yet the hand is far from where the robot stands (no retreat)
    times = t + 0.1 * np.arange(1, 21)
    resting = [Prediction(times, np.repeat(np.repeat(goal[None, None], 20, 1), 20, 0))]
    before = off_mean()
    fallbacks = []
    for _ in range(5):
        t += 0.05
        resting = [Prediction(t + 0.1 * np.arange(1, 21), resting[0].particles_m)]
        fallbacks.append(adapter.replan(t, resting).fallback)
    assert "stop" in fallbacks and "retreat" not in fallbacks
    assert off_mean() < before - UNTIMED.eps_w_m  # on its way back, a jump bound per replan


@pytest.mark.parametrize("seed", [0, 2])
def test_a_person_resting_beside_the_path_does_not_freeze_spatial_mode(seed: int) -> None:
    """The deformed path may come close to a pair the solver did not see: re-solved, not stopped.

    The solver sees each segment's pairs nearest the path at ``w_curr``; its result is
    verified against all. Before the active-set round, every failed verification was a hard
    stop (then clear_hold_s of waiting): with the wrist 2 cm above a straight path's middle
    the robot got 0.03-0.05 of the way in 3 s (0.17-0.26 now), as the service test saw on
    loaded machines.
    """
    start, goal = np.array([0.30, 0.55, 0.10]), np.array([0.50, -0.25, 0.10])
    times = np.linspace(0.0, 4.0, 81)
    promp = TaskProMP.from_plan("straight", times, start + np.outer(times / 4.0, goal - start))
    adapter = Adapter(promp, UNTIMED, "spatial", 0.0, links=link_model(promp))
    wrist = start + 0.5 * (goal - start) + np.array([0.0, 0.0, 0.02])
    rng = np.random.default_rng(seed)
    t, prediction = 0.0, None
    while t < 3.0:
        t += 0.05
        if prediction is None or int(t / 0.1) != int((t - 0.05) / 0.1):  # 10 Hz predictions
            horizon = t + 0.1 * np.arange(1, 11)
            prediction = Prediction(horizon, wrist + 0.01 * rng.normal(size=(50, 10, 3)))
        plan = adapter.replan(t, [prediction])
        if plan.feasible:
            assert plan.min_predicted_distance_m >= UNTIMED.eps_o_m - 1e-3
    assert adapter.phase > 0.15  # on its way round the arm


@pytest.mark.parametrize("mode", ["spatial", "combined"])
def test_the_predicted_distance_left_for_after_the_command_is_the_same_number(mode: str) -> None:
    """``replan(diagnostics=False)`` + ``predicted_distance_m()`` (the service: command
    first) gives what ``replan`` computes itself, replan after replan."""
    start, goal = np.array([0.30, 0.55, 0.10]), np.array([0.50, -0.25, 0.10])
    times = np.linspace(0.0, 4.0, 81)
    promp = TaskProMP.from_plan("straight", times, start + np.outer(times / 4.0, goal - start))
    links = link_model(promp)
    whole = Adapter(promp, UNTIMED, mode, 0.0, links=links)  # type: ignore[arg-type]
    split = Adapter(promp, UNTIMED, mode, 0.0, links=links)  # type: ignore[arg-type]
    assert math.isinf(split.predicted_distance_m())  # no replan yet
    wrist = start + 0.5 * (goal - start) + np.array([0.0, 0.05, 0.05])
    rng = np.random.default_rng(1)
    distances = []
    for step in range(1, 31):
        t = 0.05 * step
        prediction = Prediction(
            t + 0.1 * np.arange(1, 11), wrist + 0.01 * rng.normal(size=(50, 10, 3))
        )
        expected = whole.replan(t, [prediction])
        plan = split.replan(t, [prediction], diagnostics=False)
        assert math.isnan(plan.min_predicted_distance_m)
        assert split.predicted_distance_m() == expected.min_predicted_distance_m
        np.testing.assert_array_equal(plan.positions_m, expected.positions_m)
        distances.append(expected.min_predicted_distance_m)
    assert min(distances) < 0.3  # the person was near enough for the figure to matter
