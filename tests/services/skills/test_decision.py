"""Batched Woodbury scoring and the fast posterior mean equal the closed forms."""

from __future__ import annotations

import numpy as np

from kobo.common.gaussian import Gaussian, condition_linear
from kobo.common.promp import ProMP, RBFBasis, stack_observation
from kobo.services.skills.decision import (
    ExpertCache,
    GateCache,
    condition_response,
    decide,
    posterior_mean,
    posterior_mean_woodbury,
    score_observation,
)


def _experts(rng: np.random.Generator, k: int, n: int, dims: int) -> list[Gaussian]:
    q = n * dims
    out = []
    for i in range(k):
        a = rng.standard_normal((q, q))
        out.append(Gaussian.from_cov(rng.normal(i, 1.0, q), a @ a.T / q + 0.1 * np.eye(q)))
    return out


def test_score_equals_condition_linear_evidence() -> None:
    rng = np.random.default_rng(0)
    basis, dh = RBFBasis(5), 2
    experts = _experts(rng, 3, 5, 4)
    p = dh * 5
    cache = GateCache.build(
        np.array([g.mean[:p] for g in experts]),
        np.array([g.chol[:p, :p] for g in experts]),
        np.log(np.full(3, 1 / 3)),
        (0, 1, 2),
    )
    u = np.linspace(0, 1, 12)
    y = rng.standard_normal((12, dh))
    grid = np.array([0.3, 0.7, 1.0])
    log_ml, d2 = score_observation(cache, basis, dh, u, y, 0.1, grid)
    per_k = np.stack([grid] * 3, axis=1)
    log_ml2, _ = score_observation(cache, basis, dh, u, y, 0.1, per_k)
    np.testing.assert_allclose(log_ml, log_ml2)
    for gi, z in enumerate(grid):
        for k, g in enumerate(experts):
            human = ProMP(basis, 4, g).marginal(np.arange(dh))
            H = human.observation_matrix(z * u, np.arange(dh))
            o = stack_observation(y)
            _, ref = condition_linear(human.weights, H, o, 0.1)
            assert log_ml[gi, k] == np.float64(ref) or abs(log_ml[gi, k] - ref) < 1e-8
            S = H @ human.weights.cov @ H.T + 0.1 * np.eye(H.shape[0])
            r = o - H @ human.weights.mean
            assert abs(d2[gi, k] - r @ np.linalg.solve(S, r)) < 1e-8


def test_posterior_mean_equals_eq_2_14() -> None:
    rng = np.random.default_rng(1)
    basis = RBFBasis(6)
    g = _experts(rng, 1, 6, 5)[0]
    expert = ProMP(basis, 5, g)
    z = np.linspace(0, 0.6, 9)
    y = rng.standard_normal((9, 2))
    fast = posterior_mean(expert, 2, z, y, 0.05)
    post, _ = expert.condition(z, y, [0, 1], 0.05)
    np.testing.assert_allclose(fast, post.weights.mean, atol=1e-9)
    precision = np.asarray(np.linalg.inv(g.cov[:12, :12]), dtype=np.float64)
    woodbury = posterior_mean_woodbury(expert, 2, precision, z, y, 0.05)
    np.testing.assert_allclose(woodbury, post.weights.mean, atol=1e-8)


def _experts_cache(experts: list[Gaussian], basis: RBFBasis, dh: int, ids: tuple[int, ...]):  # type: ignore[no-untyped-def]
    return ExpertCache.build(
        np.array([g.mean for g in experts]), np.array([g.chol for g in experts]), dh, basis, 30, ids
    )


def test_expert_cache_response_equals_eq_2_14() -> None:
    # The precomputed prior and gain reproduce the posterior mean trajectory of eq. 2.14.
    rng = np.random.default_rng(4)
    basis = RBFBasis(6)
    experts = _experts(rng, 2, 6, 5)
    cache = _experts_cache(experts, basis, 2, (7, 9))
    z = np.linspace(0, 0.7, 11)
    y = rng.standard_normal((11, 2))
    for k, g in enumerate(experts):
        post, _ = ProMP(basis, 5, g).condition(z, y, [0, 1], 0.05)
        truth = post.mean_trajectory(cache.phase)[:, 2:]
        fast = condition_response(cache, k, basis, 2, z, y, 0.05)
        np.testing.assert_allclose(fast, truth, atol=1e-8)
        np.testing.assert_allclose(
            cache.prior[k], ProMP(basis, 5, g).mean_trajectory(cache.phase)[:, 2:], atol=1e-12
        )


def test_decide_picks_generating_component_and_phase() -> None:
    rng = np.random.default_rng(2)
    basis = RBFBasis(6)
    experts = _experts(rng, 4, 6, 5)
    experts = [Gaussian(g.mean * 3.0, g.chol * 0.2) for g in experts]  # well separated
    p = 12
    ids = (10, 11, 12, 13)
    cache = GateCache.build(
        np.array([g.mean[:p] for g in experts]),
        np.array([g.chol[:p, :p] for g in experts]),
        np.log(np.full(4, 0.25)),
        ids,
    )
    truth = ProMP(basis, 5, experts[2])
    u = np.linspace(0, 1, 20)
    y = truth.mean_trajectory(0.55 * u)[:, :2]
    d = decide(
        cache, _experts_cache(experts, basis, 2, ids), basis, 2, u, y, 0.01,
        np.linspace(0.1, 1.0, 7), 1e-4,
    )  # fmt: skip
    assert d.state == "skill" and d.component_id == 12
    assert abs(d.phase_end - 0.55) <= 0.05
    assert d.robot_trajectory is not None and d.robot_trajectory.shape == (30, 3)
    assert abs(d.responsibilities.sum() - 1.0) < 1e-12
    known = decide(
        cache, _experts_cache(experts, basis, 2, ids), basis, 2, u, y, 0.01, np.array([0.55]),
        1e-4,
    )  # fmt: skip
    assert known.phase_end == 0.55 and known.component_id == 12


def test_ambiguous_observation_is_unknown_with_the_reject_option() -> None:
    # Two components with the same gate: the odds between them are 1, so with the reject
    # option the answer is "unknown" (not a coin toss); without it, one of the two.
    rng = np.random.default_rng(12)
    basis = RBFBasis(6)
    g = _experts(rng, 1, 6, 5)[0]
    experts = [g, Gaussian(g.mean.copy(), g.chol.copy())]
    p, ids = 12, (1, 2)
    cache = GateCache.build(
        np.array([e.mean[:p] for e in experts]),
        np.array([e.chol[:p, :p] for e in experts]),
        np.log(np.full(2, 0.5)),
        ids,
    )
    u = np.linspace(0, 1, 20)
    y = ProMP(basis, 5, g).mean_trajectory(0.5 * u)[:, :2]
    args = (cache, _experts_cache(experts, basis, 2, ids), basis, 2, u, y, 0.01, np.ones(1), 1e-4)
    assert decide(*args).state == "skill"
    rejected = decide(*args, ambiguity_log_odds=1.0)
    assert rejected.state == "unknown" and rejected.component_id == -1
    assert decide(*args, ambiguity_log_odds=1.0, force=True).state == "skill"


def test_student_t_evidence_is_the_multivariate_t_of_the_observation() -> None:
    # The gate's posterior predictive (mixture.py): same location and scale as the Gaussian,
    # the log density of a multivariate t with the component's dof; a huge dof is the
    # Gaussian again.
    from scipy import stats

    rng = np.random.default_rng(7)
    basis, dh = RBFBasis(5), 2
    experts = _experts(rng, 2, 5, 2)
    p = dh * 5
    args = (
        np.array([g.mean[:p] for g in experts]),
        np.array([g.chol[:p, :p] for g in experts]),
        np.log(np.full(2, 0.5)),
        (0, 1),
    )
    u = np.linspace(0, 1, 6)
    y = rng.standard_normal((6, dh))
    grid = np.array([0.5, 1.0])
    gauss, d2 = score_observation(GateCache.build(*args), basis, dh, u, y, 0.1, grid)
    dofs = np.array([4.0, 10.0])
    t_ml, t_d2 = score_observation(GateCache.build(*args, dofs), basis, dh, u, y, 0.1, grid)
    np.testing.assert_allclose(t_d2, d2)
    for gi, z in enumerate(grid):
        for k, g in enumerate(experts):
            human = ProMP(basis, dh, g.marginal(np.arange(p))).marginal(np.arange(dh))
            H = human.observation_matrix(z * u, np.arange(dh))
            S = H @ human.weights.cov @ H.T + 0.1 * np.eye(H.shape[0])
            ref = stats.multivariate_t(H @ human.weights.mean, S, df=dofs[k]).logpdf(
                stack_observation(y)
            )
            assert abs(t_ml[gi, k] - ref) < 1e-8
    near_gauss, _ = score_observation(
        GateCache.build(*args, np.full(2, 1e6)), basis, dh, u, y, 0.1, grid
    )
    np.testing.assert_allclose(near_gauss, gauss, atol=1e-3)


def test_gate_noise_scores_the_gate_and_sigma_o_conditions_the_response() -> None:
    # gate_noise_var enters the evidence (eq. 2.13) only; the response (eq. 2.14) keeps
    # noise_var: the decision equals score_observation at the gate's noise and
    # condition_response at Sigma_o.
    rng = np.random.default_rng(5)
    basis = RBFBasis(6)
    experts = _experts(rng, 3, 6, 5)
    p, ids = 12, (1, 2, 3)
    cache = GateCache.build(
        np.array([g.mean[:p] for g in experts]),
        np.array([g.chol[:p, :p] for g in experts]),
        np.log(np.full(3, 1 / 3)),
        ids,
    )
    ec = _experts_cache(experts, basis, 2, ids)
    u = np.linspace(0, 1, 15)
    y = ProMP(basis, 5, experts[1]).mean_trajectory(u)[:, :2] + rng.normal(0, 0.1, (15, 2))
    one = np.ones(1)
    d = decide(cache, ec, basis, 2, u, y, 0.3, one, 1e-4, gate_noise_var=0.02)
    ref, d2 = score_observation(cache, basis, 2, u, y, 0.02, one)
    np.testing.assert_allclose(d.log_evidence, ref[0])
    np.testing.assert_allclose(d.mahalanobis_sq, d2[0])
    k = ids.index(d.component_id)
    np.testing.assert_allclose(
        d.robot_trajectory, condition_response(ec, k, basis, 2, u, y, 0.3), atol=1e-12
    )
    same = decide(cache, ec, basis, 2, u, y, 0.3, one, 1e-4)
    assert not np.allclose(same.log_evidence, d.log_evidence)
    np.testing.assert_allclose(
        same.log_evidence, score_observation(cache, basis, 2, u, y, 0.3, one)[0][0]
    )
