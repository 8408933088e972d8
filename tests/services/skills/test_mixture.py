"""Algorithm 1: novelty, recursive updates, merging, aging out, responsibilities."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.mixture import (
    Absorbed,
    IncrementalMixture,
    pooled_length,
    pooled_statistics,
)


def _mixture(**kw: float) -> IncrementalMixture:
    return IncrementalMixture(LibraryConfig(**kw), n_gate=16, n_total=24)  # type: ignore[arg-type]


def test_far_demo_makes_new_component_near_updates() -> None:
    rng = np.random.default_rng(0)
    mix = _mixture()
    a = np.zeros(24)
    r0 = mix.learn(a + rng.normal(0, 0.1, 24), "a0")
    assert r0.kind == "new"
    r1 = mix.learn(a + rng.normal(0, 0.1, 24), "a1")
    assert r1.kind == "update" and r1.component_id == r0.component_id
    r2 = mix.learn(a + 5.0, "b0")
    assert r2.kind == "new" and len(mix.components) == 2
    assert mix.component(r0.component_id).demo_ids == ("a0", "a1")
    assert mix.component(r0.component_id).support == pytest.approx(2.0, abs=1e-6)


def test_update_keeps_the_weighted_sufficient_statistics() -> None:
    # Eq. (2.6)-(2.7) for the mean; the scatter is the exact weighted one, so with one
    # component (lambda = 1) the statistics are the sample mean and scatter, and the
    # covariance is the prior-weighted estimate (nu0 Sigma_init + M) / (nu0 + n - 1).
    rng = np.random.default_rng(3)
    mix = _mixture(prior_weight=2.0)
    w = rng.normal(0, 0.1, (6, 24))
    for x in w:
        mix.learn(x)
    comp = mix.components[0]
    mean, scatter = w.mean(axis=0), (w - w.mean(axis=0)).T @ (w - w.mean(axis=0))
    np.testing.assert_allclose(comp.mean, mean)
    np.testing.assert_allclose(comp.scatter, scatter, atol=1e-12)
    assert comp.age == 6 and comp.support == pytest.approx(6.0)
    init = np.diag(mix._init)
    expected = (2.0 * init + scatter) / (2.0 + 5.0) + np.diag(mix._floor)
    np.testing.assert_allclose(comp.expert.cov, expected, atol=1e-12)


def test_the_prior_share_falls_and_the_coupling_appears() -> None:
    # Human weight h and robot weight r = 2 h: the expert's cross-covariance must approach
    # the empirical one as demonstrations arrive (Sigma_init carries no coupling). The robot
    # part spreads 3x sigma_init_robot_rad here, so novelty is left to the gate (with the
    # expert's test every demonstration would start a component of its own).
    rng = np.random.default_rng(4)
    cfg = LibraryConfig(
        novelty_p=1e-9, floor_var_nu2=1e-4, floor_var_robot_rad2=1e-6, learn_on_expert=False
    )
    mix = IncrementalMixture(cfg, n_gate=8, n_total=16)
    h = rng.normal(0, 0.3, (40, 8))
    shares = []
    for x in np.hstack([h, 2.0 * h]):
        mix.learn(x)
        cov = mix.components[0].expert.cov
        gain = np.linalg.solve(cov[:8, :8], cov[:8, 8:])  # regression of r on h
        shares.append(float(np.mean(np.diag(gain))) / 2.0)
    assert len(mix.components) == 1
    assert shares[1] < shares[7] < shares[-1] and shares[-1] > 0.9


def test_merge_pools_the_statistics_exactly() -> None:
    rng = np.random.default_rng(5)
    mix = _mixture()
    a, b = rng.normal(0, 0.1, (3, 24)), rng.normal(0.3, 0.1, (4, 24))
    ca = mix.make_component(0, a.mean(0), (a - a.mean(0)).T @ (a - a.mean(0)), 3.0, 3)
    cb = mix.make_component(1, b.mean(0), (b - b.mean(0)).T @ (b - b.mean(0)), 4.0, 4)
    joined = mix._merge_pair(cb, ca)
    both = np.vstack([a, b])
    np.testing.assert_allclose(joined.mean, both.mean(0))
    np.testing.assert_allclose(
        joined.scatter, (both - both.mean(0)).T @ (both - both.mean(0)), atol=1e-12
    )
    assert joined.support == pytest.approx(7.0)


def test_responsibilities_sum_to_one_without_nan_at_80d() -> None:
    mix = IncrementalMixture(LibraryConfig(), n_gate=80, n_total=80)
    rng = np.random.default_rng(1)
    for k in range(4):
        mix.learn(np.full(80, 10.0 * k) + rng.normal(0, 0.1, 80))
    for w in (np.zeros(80), np.full(80, 1e3), np.full(80, 15.0)):
        lam = mix.responsibilities(w)
        assert np.all(np.isfinite(lam))
        assert lam.sum() == pytest.approx(1.0)


def test_novelty_is_dimension_aware() -> None:
    # Inliers drawn from a component's own distribution are not novel at 80-D.
    mix = IncrementalMixture(LibraryConfig(), n_gate=80, n_total=80)
    mix.learn(np.zeros(80))
    rng = np.random.default_rng(2)
    cfg = LibraryConfig()
    inliers = rng.normal(0, cfg.sigma_init_nu, (200, 80))
    novel = sum(mix.is_novel(w) for w in inliers)
    assert novel <= 2
    assert mix.is_novel(np.full(80, 3.0))


def test_merge_happens_for_overlapping_components() -> None:
    # Two components created close together (strict novelty), later overlapping enough.
    mix = _mixture(novelty_p=0.4, merge_p=0.1, merge_min_age=1, sigma_init_nu=0.3)
    mix.learn(np.zeros(24))
    r = mix.learn(np.full(24, 0.6))
    assert r.kind == "new" and len(mix.components) == 2
    rng = np.random.default_rng(3)
    merged: list[tuple[int, int]] = []
    for _ in range(10):
        res = mix.learn(np.full(24, 0.3) + rng.normal(0, 0.01, 24))
        merged.extend(res.merged)
    assert merged, "overlapping components should merge"
    assert len(mix.components) == 1
    assert mix.components[0].support == pytest.approx(12.0, abs=1e-6)


def test_merge_keeps_support_weighted_duration() -> None:
    # The arc-length mode times the robot response with the component's mean duration;
    # a merge must keep it (support-weighted), not reset it.
    mix = _mixture(novelty_p=0.4, merge_p=0.1, merge_min_age=1, sigma_init_nu=0.3)
    mix.learn(np.zeros(24), duration_s=2.0)
    mix.learn(np.full(24, 0.6), duration_s=2.0)
    rng = np.random.default_rng(3)
    merged = []
    for _ in range(10):
        merged.extend(mix.learn(np.full(24, 0.3) + rng.normal(0, 0.01, 24), duration_s=2.0).merged)
    assert merged and len(mix.components) == 1
    assert mix.components[0].duration_s == pytest.approx(2.0, rel=1e-9)


def test_path_lengths_pool_like_the_weights_and_unknown_ones_take_no_part() -> None:
    # The window of a partial observation's phase is centred by the component's path
    # length: updates and merges must keep the responsibility-weighted mean of what the
    # component absorbed, and a demonstration whose length is not known (0) must not pull
    # it towards 0.
    assert pooled_length((3.0, 10.0), (1.0, 14.0)) == pytest.approx(11.0)
    assert pooled_length((3.0, 10.0), (1.0, 0.0)) == pytest.approx(10.0)
    assert pooled_length((3.0, 0.0), (0.0, 5.0)) == 0.0
    mix = _mixture(novelty_p=0.4, merge_p=0.1, merge_min_age=1, sigma_init_nu=0.3)
    mix.learn(np.zeros(24), path_length_nu=10.0)
    mix.learn(np.full(24, 0.6), path_length_nu=14.0)
    assert len(mix.components) == 2
    rng = np.random.default_rng(3)
    merged = []
    for _ in range(10):
        demo = np.full(24, 0.3) + rng.normal(0, 0.01, 24)
        merged.extend(mix.learn(demo, path_length_nu=13.0).merged)
    assert merged and len(mix.components) == 1
    expected = (10.0 + 14.0 + 10 * 13.0) / 12
    assert mix.components[0].path_length_nu == pytest.approx(expected, rel=1e-3)
    mix.learn(np.full(24, 0.3), path_length_nu=0.0)
    assert mix.components[0].path_length_nu == pytest.approx(expected, rel=1e-3)
    with pytest.raises(ValueError, match="path length"):
        mix.learn(np.full(24, 0.3), path_length_nu=float("nan"))


def test_a_demonstration_whose_component_merges_away_follows_it() -> None:
    # The demonstration updates its nearest component, which then merges into another in
    # the same step: its remembered record (and the answer) must name the component that
    # holds it, not the one that is gone, or consolidation loses it for good (the lift
    # generator, skills_coupled.py seed 106: a member of no component).
    mix = _mixture(novelty_p=0.4, merge_p=0.1, merge_min_age=1, sigma_init_nu=0.3)
    rng = np.random.default_rng(0)
    for j in range(4):
        mix.learn(rng.normal(0, 0.01, 24), demo_id=f"a{j}")
    mix.learn(np.full(24, 0.6), demo_id="b")
    merged_on_update = False
    for i in range(6):
        result = mix.learn(np.full(24, 0.3) + rng.normal(0, 0.01, 24), demo_id=f"d{i}")
        merged_on_update |= result.kind == "update" and bool(result.merged)
        live = {c.id for c in mix.components}
        assert result.component_id in live
        assert {a.component_id for a in mix.memory} <= live
        assert len(mix.memory) == mix.demonstrations
    assert merged_on_update  # the case above happened


def test_consolidated_components_do_not_merge() -> None:
    mix = _mixture(merge_p=0.1, merge_beta=1.0, merge_min_age=1)
    rng = np.random.default_rng(4)
    for _ in range(10):
        mix.learn(np.zeros(24) + rng.normal(0, 0.1, 24))
        mix.learn(np.full(24, 5.0) + rng.normal(0, 0.1, 24))
    assert len(mix.components) == 2


def test_outlier_ages_out() -> None:
    mix = _mixture(prune_min_age=5, prune_min_support=1.5)
    rng = np.random.default_rng(5)
    mix.learn(np.zeros(24))
    out = mix.learn(np.full(24, 50.0))  # outlier component
    assert out.kind == "new"
    removed: list[int] = []
    for _ in range(8):
        removed.extend(mix.learn(rng.normal(0, 0.1, 24)).removed)
    assert removed == [out.component_id]
    assert [c.id for c in mix.components] == [0]


def test_bad_weights_rejected_and_input_kept() -> None:
    mix = _mixture()
    w = np.zeros(24)
    mix.learn(w)
    w2 = np.full(24, 0.1)
    copy = w2.copy()
    mix.learn(w2)
    np.testing.assert_array_equal(w2, copy)
    with pytest.raises(ValueError):
        mix.learn(np.full(24, np.nan))
    with pytest.raises(ValueError):
        mix.learn(np.zeros(10))


def test_learning_responsibilities_use_the_robot_part() -> None:
    # Two skills whose human motions are close but whose robot responses differ: a
    # demonstration half-way between them in the gate goes to the expert whose robot part
    # it shows (the gate alone would split it about evenly).
    cfg = LibraryConfig(novelty_p=1e-9, merge_min_age=100)
    mix = IncrementalMixture(cfg, n_gate=8, n_total=16)
    rng = np.random.default_rng(6)
    a = np.concatenate([np.zeros(8), np.zeros(8)])
    b = np.concatenate([np.full(8, 0.3), np.full(8, 1.0)])
    for c in (a, b):
        mix.components.append(mix.make_component(mix.next_id, c, np.eye(16) * 0.01, 4.0, 4))
        mix.next_id += 1
    gate_only = mix.responsibilities(np.full(8, 0.15))
    assert abs(gate_only[0] - gate_only[1]) < 0.05
    w = np.concatenate([np.full(8, 0.15), np.full(8, 1.0)]) + rng.normal(0, 0.01, 16)
    result = mix.learn(w, "x")
    assert result.kind == "update" and result.component_id == 1
    assert result.responsibilities[1] > 0.99


def test_stray_singleton_merges_under_the_pooled_within_skill_covariance() -> None:
    # Two skills that spread along the same 4 of 16 gate dimensions (std 1, Sigma_init's
    # std is 0.5), and a stray demonstration of the first at 1.5 std along them: too far
    # for the former test (chi-square on the first skill's own covariance against
    # merge_p * s_i, the absorbing support), a plausible sample of that skill under the
    # covariance the library's skills share (against merge_p * s_j, the stray's).
    from scipy import special

    rng = np.random.default_rng(11)
    mix = _mixture()
    spread = np.r_[np.ones(4), np.full(12, 0.05)]

    def skill(centre: float, k: int) -> None:
        w = centre + rng.standard_normal((8, 16)) * spread
        w = np.hstack([w, rng.normal(0.0, 0.01, (8, 8))])
        m, c = w.mean(0), (w - w.mean(0)).T @ (w - w.mean(0))
        mix.components.append(mix.make_component(k, m, c, 8.0, 10))

    skill(0.0, 0)
    skill(6.0, 1)
    stray = np.r_[np.full(4, 1.5), np.zeros(20)]
    mix.components.append(mix.make_component(2, stray, np.zeros((24, 24)), 1.0, 5))
    mix.next_id = 3
    own = float(mix.components[0].gating.mahalanobis_sq(stray[:16]))
    assert special.chdtrc(16, own) < mix.config.merge_p * 8.0  # the former test kept it
    merged = mix._merge_all()
    assert merged == ((0, 2),)
    assert [c.id for c in mix.components] == [0, 1]
    assert mix.component(0).support == pytest.approx(9.0)


def test_gate_predictive_is_wider_with_fewer_demonstrations() -> None:
    # Student-t dof nu_0 + s + 1; the scale factor (s + 1)(nu_0 + s - 1) / (s (nu_0 + s + 1))
    # times Sigma^g_k tends to 1 as s grows.
    mix = _mixture()
    rng = np.random.default_rng(12)
    for x in rng.normal(0, 0.1, (8, 24)):
        mix.learn(x)
    comp = mix.components[0]
    chol, dof = mix.gate_predictive(comp)
    assert dof == pytest.approx(mix.config.prior_weight + 8.0 + 1.0)
    scale = chol @ chol.T - np.diag(mix._gate_floor)
    cov = mix.covariance(comp.gate_scatter, comp.support, gate=True)
    np.testing.assert_allclose(scale, cov * (9.0 * 8.0) / (8.0 * 10.0), atol=1e-10)


def test_close_human_motions_with_different_robot_responses_stay_apart() -> None:
    # Two skills whose human weights differ by about one within-skill std (the gate alone
    # takes them for one) but whose robot responses are far apart: novelty and merging on
    # the whole demonstration (learn_on_expert) keep two components, and so does the
    # default's consolidation on the expert weights (split_on_expert); on the gate alone
    # they become one.
    rng = np.random.default_rng(6)
    a = np.concatenate([np.zeros(8), np.full(8, -0.6)])
    b = np.concatenate([np.full(8, 0.15), np.full(8, 0.6)])
    demos = [c + rng.normal(0.0, 0.1, 16) for _ in range(8) for c in (a, b)]
    out = {}
    configs = {
        "learn_on_expert": LibraryConfig(learn_on_expert=True, split_on_expert=False),
        "default": LibraryConfig(),
        "gate alone": LibraryConfig(split_on_expert=False),
    }
    for name, config in configs.items():
        mix = IncrementalMixture(config, n_gate=8, n_total=16)
        for i, x in enumerate(demos):
            mix.learn(x, f"{'ab'[i % 2]}{i}")
        out[name] = sorted(sorted({d[0] for d in c.demo_ids}) for c in mix.components)
    assert out["learn_on_expert"] == out["default"] == [["a"], ["b"]]
    assert ["a", "b"] in out["gate alone"]


def _two_close_skills(rng: np.random.Generator, n: int) -> list[tuple[str, np.ndarray]]:
    """Two skills 3 nu apart along one gate dimension: inside each other's novelty region
    under Sigma_init (d^2 = 9 / 0.3 < chi^2_16 quantile), so Algorithm 1 alone absorbs
    the second into the first; within-skill spread 0.1."""
    out = []
    for i in range(n):
        for label, shift in (("a", 0.0), ("b", 3.0)):
            w = rng.normal(0, 0.1, 24)
            w[0] += shift
            out.append((f"{label}{i}", w))
    return out


def test_consolidation_splits_a_component_that_holds_two_skills() -> None:
    rng = np.random.default_rng(11)
    data = _two_close_skills(rng, 10)
    plain = _mixture(consolidate=False)
    mix = _mixture()
    splits = []
    for demo_id, w in data:
        plain.learn(w, demo_id)
        splits += list(mix.learn(w, demo_id).split)
    assert len(plain.components) == 1  # the incremental algorithm alone: one component
    assert len(mix.components) == 2 and splits
    for c in mix.components:
        labels = {d[0] for d in c.demo_ids}
        assert len(labels) == 1 and len(c.demo_ids) == 10
        # Rebuilt statistics: exactly the members' sample mean and scatter.
        w = np.array([w for demo_id, w in data if demo_id in c.demo_ids])
        np.testing.assert_allclose(c.mean, w.mean(axis=0), atol=1e-12)
        e = w - w.mean(axis=0)
        np.testing.assert_allclose(c.scatter, e.T @ e, atol=1e-10)
        assert c.support == pytest.approx(10.0)
    # The memory follows the components: every demonstration is held by its own.
    held = {a.demo_id: a.component_id for a in mix.memory}
    for c in mix.components:
        assert all(held[d] == c.id for d in c.demo_ids)


def test_split_on_expert_separates_skills_that_differ_in_the_robot_only() -> None:
    # Two skills with the same human motion (gate weights w[:16]) and robot parts (w[16:])
    # 3 apart: the gate's test cannot see them, the expert's can (split_on_expert); and
    # the merge, which then needs both tests to agree, does not undo the split.
    rng = np.random.default_rng(15)
    data = []
    for i in range(10):
        for label, shift in (("a", 0.0), ("b", 3.0)):
            w = rng.normal(0, 0.1, 24)
            w[16:] += shift
            data.append((f"{label}{i}", w))
    gate_only, both = _mixture(split_on_expert=False), _mixture()
    for demo_id, w in data:
        gate_only.learn(w, demo_id)
        both.learn(w, demo_id)
    assert len(gate_only.components) == 1
    assert len(both.components) == 2
    for c in both.components:
        assert len({d[0] for d in c.demo_ids}) == 1 and len(c.demo_ids) == 10
    splits, merges, moved = both.consolidate()  # a fixed point: nothing left to change
    assert not splits and not merges and moved == 0


def test_a_skill_whose_robot_follows_a_spread_hand_is_not_split_on_the_expert() -> None:
    # Skill "a": the hand's end point spreads (one latent t per demonstration) and the robot
    # part follows it with a large gain, so along one line the expert weights spread far
    # more than the other skill's ("b", which sets the pooled covariance). Without the gap
    # the expert's two-means statistic cuts "a" in two; with it, "a" stays one component.
    rng = np.random.default_rng(0)
    data = []
    for i in range(10):
        for label, shift in (("a", 0.0), ("b", 6.0)):
            w = rng.normal(0, 0.1, 24) + shift
            if label == "a":
                t = rng.normal()
                w[:16] += 0.1 * t
                w[16:] += 2.0 * t
            data.append((f"{label}{i}", w))
    gapped, ungapped = _mixture(), _mixture(consolidation_expert_min_separation=0.0)
    for demo_id, w in data:
        gapped.learn(w, demo_id)
        ungapped.learn(w, demo_id)
    labels = sorted(sorted({d[0] for d in c.demo_ids}) for c in gapped.components)
    assert labels == [["a"], ["b"]]
    assert len(ungapped.components) == 3


def test_the_gap_of_one_gaussian_cut_at_its_median_is_seven_and_two_clusters_have_more() -> None:
    # The yardstick of both gaps (split 48, merge 7): the halves of one Gaussian, cut at
    # the median across its long axis, are (4 phi(0))^2 / (1 - 2/pi) ~ 7.0 apart.
    rng = np.random.default_rng(16)
    z = rng.normal(0.0, 1.0, (20_000, 8)) * np.array([10.0, 1, 1, 1, 1, 1, 1, 1])
    half = z[:, 0] > np.median(z[:, 0])
    assert IncrementalMixture._gapped(z[half], z[~half], 6.8)
    assert not IncrementalMixture._gapped(z[half], z[~half], 7.2)
    # Two clusters 8 sd apart: a gap of 64 along the line through their means.
    a, b = rng.normal(0.0, 1.0, (500, 8)), rng.normal(0.0, 1.0, (500, 8))
    b[:, 3] += 8.0
    assert IncrementalMixture._gapped(a, b, 55.0)
    assert not IncrementalMixture._gapped(a, b, 75.0)
    assert not IncrementalMixture._gapped(a, a.copy(), 0.1)  # no line, no gap


def test_a_split_that_re_assignment_would_undo_is_not_made() -> None:
    # Skill "a" spreads along one line of the gate space far more than "b" (which sets the
    # pooled covariance), and with 40 demonstrations its two-means statistic passes the
    # split threshold. Split, its halves' members are re-assigned to the larger half and the
    # merge joins the rest: without the settled split, the same split and merge came back
    # at the next update (30 times over these six seeds), each learn paying for four rounds.
    for seed in range(6):
        rng = np.random.default_rng(seed)
        mix = _mixture()
        for i in range(40):
            for label, shift in (("a", 0.0), ("b", 6.0)):
                w = rng.normal(0, 0.1, 24) + shift
                if label == "a":
                    w[:16] += rng.normal() / 4
                result = mix.learn(w, f"{label}{i}")
                made = {frozenset(pair) for pair in result.split}
                assert not any(frozenset(pair) in made for pair in result.merged), (seed, i)
        assert mix.consolidate() == ((), (), 0)  # settled


def test_consolidation_merges_a_split_skill_and_leaves_separated_skills_alone() -> None:
    # One skill held by two components of 6 (a stray split, as a loaded library might
    # have it): consolidation merges them into the statistics of all 12.
    rng = np.random.default_rng(12)
    mix = _mixture()
    w = rng.normal(0, 0.1, (12, 24))
    for k, part in enumerate((w[:6], w[6:])):
        mean, scatter, n = pooled_statistics(part)
        mix.components.append(mix.make_component(k, mean, scatter, n, 6))
        mix.memory += [
            Absorbed(f"a{6 * k + i}", x, x[:16], np.zeros(0), 0.0, k) for i, x in enumerate(part)
        ]
    splits, merges, _ = mix.consolidate()
    assert merges == ((0, 1),) and not splits and len(mix.components) == 1
    np.testing.assert_allclose(mix.components[0].mean, w.mean(axis=0), atol=1e-12)
    e = w - w.mean(axis=0)
    np.testing.assert_allclose(mix.components[0].scatter, e.T @ e, atol=1e-10)
    assert {a.component_id for a in mix.memory} == {0}
    # Two well separated skills: consolidation changes nothing the incremental update did.
    rng = np.random.default_rng(13)
    sep, ref = _mixture(), _mixture(consolidate=False)
    for i in range(8):
        for shift in (0.0, 6.0):
            w = rng.normal(0, 0.1, 24) + shift
            r = sep.learn(w, f"{shift}/{i}")
            ref.learn(w, f"{shift}/{i}")
            assert not r.split and r.moved == 0
    assert len(sep.components) == 2
    for a, b in zip(sep.components, ref.components, strict=True):
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.scatter, b.scatter)


def test_age_out_forgets_the_remembered_demonstrations() -> None:
    rng = np.random.default_rng(14)
    mix = _mixture(prune_min_age=5, prune_min_support=1.5)
    mix.learn(np.full(24, 8.0), "outlier")
    for i in range(8):
        mix.learn(rng.normal(0, 0.1, 24), f"a{i}")
    assert len(mix.components) == 1
    assert {a.demo_id for a in mix.memory} == {f"a{i}" for i in range(8)}


def test_leave_one_out_density_is_the_component_rebuilt_without_the_member() -> None:
    mix = IncrementalMixture(LibraryConfig(), n_gate=16, n_total=40)
    w = np.random.default_rng(20).normal(0, 0.1, (9, 40))
    mean, scatter, n = pooled_statistics(w)
    comp = mix.make_component(0, mean, scatter, n, 9)
    got = mix._leave_one_out(comp, w)
    for j in range(9):
        rest = np.delete(w, j, axis=0)
        m, s, k = pooled_statistics(rest)
        without = mix.make_component(1, m, s, k, 8)
        assert got[j] == pytest.approx(np.log(8.0) + without.expert.logpdf(w[j]), rel=1e-9)


@pytest.mark.parametrize("leave_one_out", [False, True])
def test_reassignment_moves_a_member_its_component_explains_only_with_it(
    leave_one_out: bool,
) -> None:
    # A demonstration of skill B held by A's component widens A's covariance along the
    # very direction it lies in, so A explains it best only while it is a member: scored
    # without it (leave-one-out), it goes to B, and nothing else moves.
    mix = IncrementalMixture(
        LibraryConfig(reassign_leave_one_out=leave_one_out), n_gate=16, n_total=40
    )
    rng = np.random.default_rng(21)
    a = rng.normal(0, 0.1, (8, 40))
    b = rng.normal(0, 0.1, (9, 40))
    b[:, :3] += 2.0
    for k, part in enumerate((np.vstack([a, b[8]]), b[:8])):
        mean, scatter, n = pooled_statistics(part)
        mix.components.append(mix.make_component(k, mean, scatter, n, len(part)))
        mix.memory += [
            Absorbed(f"{k}-{i}", x, x[:16], np.zeros(0), 0.0, k) for i, x in enumerate(part)
        ]
    moved = mix._reassign()
    held = {m.demo_id: m.component_id for m in mix.memory}
    if leave_one_out:
        assert moved == 1 and held["0-8"] == 1
        mean, scatter, _ = pooled_statistics(b)
        np.testing.assert_allclose(mix.component(1).mean, mean, atol=1e-12)
        np.testing.assert_allclose(mix.component(1).scatter, scatter, atol=1e-10)
    else:
        assert moved == 0 and held["0-8"] == 0


def test_shared_gate_is_the_within_skill_scatter_pooled_over_components() -> None:
    mix = _mixture()
    rng = np.random.default_rng(22)
    parts = (rng.normal(0, 0.1, (8, 24)), rng.normal(3, 0.3, (5, 24)))
    for k, part in enumerate(parts):
        mean, scatter, n = pooled_statistics(part)
        mix.components.append(mix.make_component(k, mean, scatter, n, len(part)))
    shared, count = mix.shared_gate_covariance()
    scatter = sum(pooled_statistics(p[:, :16])[1] for p in parts)
    nu0, init = mix.config.prior_weight, mix.config.sigma_init_nu**2
    assert count == pytest.approx(nu0 + 7 + 4)
    np.testing.assert_allclose(shared, (nu0 * init * np.eye(16) + scatter) / count, atol=1e-12)
    for c, n in zip(mix.components, (8, 5), strict=True):
        chol, dof = mix.gate_predictive_shared(c, shared, count)
        floor = mix.config.floor_var_nu2 * np.eye(16)
        np.testing.assert_allclose(chol @ chol.T, shared * (1 + 1 / n) + floor, atol=1e-12)
        assert dof == pytest.approx(count + 1)
    # A component's own spread does not enter its gate: the wide one (std 0.3) and the
    # tight one (0.1) share one covariance, scaled only by their means' uncertainty.
    own = [mix.gate_predictive(c, mix.pooled_gate_covariance())[0] for c in mix.components]
    assert not np.allclose(own[0] @ own[0].T / (1 + 1 / 8), own[1] @ own[1].T / (1 + 1 / 5))


def test_the_shared_gate_tells_apart_skills_that_differ_where_people_vary_little() -> None:
    # People spread along a few directions (goal, start); skills also differ a little in
    # shape, where the spread is only the noise's. With 8 demonstrations per skill, the
    # covariance pooled over every skill sees those quiet directions; a component's own,
    # with its prior, blurs them (so the run-time gate shares it: mixture module doc).
    rng = np.random.default_rng(0)
    p = 16
    wrong = {"own": 0, "shared": 0}
    for _ in range(20):
        mix = _mixture()
        loud = np.linalg.qr(rng.normal(size=(p, 3)))[0]
        factor = np.linalg.cholesky(loud @ np.diag([1.0, 0.6, 0.3]) @ loud.T + 0.02 * np.eye(p))
        means = [loud @ rng.normal(0, 1.5, 3) + rng.normal(0, 0.2, p) for _ in range(4)]
        for k, m in enumerate(means):
            gate = m + rng.normal(size=(8, p)) @ factor.T
            part = np.concatenate([gate, rng.normal(0, 0.1, (8, 8))], axis=1)
            mean, scatter, n = pooled_statistics(part)
            mix.components.append(mix.make_component(k, mean, scatter, n, 8))
        pool = mix.pooled_gate_covariance()
        shared, count = mix.shared_gate_covariance()
        gates = {
            "own": [mix.gate_predictive(c, pool) for c in mix.components],
            "shared": [mix.gate_predictive_shared(c, shared, count) for c in mix.components],
        }
        for k, m in enumerate(means):
            x = m + rng.normal(size=(30, p)) @ factor.T
            for name, preds in gates.items():
                lp = [
                    stats.multivariate_t(c.gate_mean, chol @ chol.T, df=dof).logpdf(x)
                    for c, (chol, dof) in zip(mix.components, preds, strict=True)
                ]
                wrong[name] += int((np.argmax(lp, axis=0) != k).sum())
    # 2400 tests: 87 wrong with their own covariances, 20 with the shared one.
    assert wrong["shared"] < 0.4 * wrong["own"]
    assert wrong["own"] > 40  # the case is hard enough to tell the two apart
