"""Body geometry: capsule clearance against brute-force sampling, the arm model, the Panda."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.common.bodies import (
    ArmModel,
    Capsules,
    PandaBodies,
    clearance,
    pairwise_clearance,
    segment_distances,
)
from kobo.common.panda.limits import HOME_RAD


def _brute_segment_distance(a0, a1, b0, b1, n: int = 401) -> float:
    s = np.linspace(0.0, 1.0, n)
    pa = a0 + s[:, None] * (a1 - a0)
    pb = b0 + s[:, None] * (b1 - b0)
    return float(np.min(np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)))


def test_segment_distance_matches_brute_force_sampling() -> None:
    rng = np.random.default_rng(0)
    cases = [rng.normal(size=(4, 3)) * 0.3 for _ in range(60)]
    # degenerate and parallel cases
    p = np.array([0.1, 0.2, 0.3])
    cases.append(np.stack([p, p, p + 0.5, p + 0.5]))  # A is a point
    cases.append(np.stack([p, p + 0.5, p + 1.0, p + 1.0]))  # B is a point
    cases.append(np.stack([p, p, p, p]))  # both points
    d = np.array([1.0, 0.0, 0.0])
    cases.append(
        np.stack([p, p + d, p + np.array([0.5, 0.1, 0.0]), p + np.array([1.5, 0.1, 0.0])])
    )  # parallel
    cases.append(
        np.stack([p, p + d, p + np.array([2.0, 0.1, 0.0]), p + np.array([3.0, 0.1, 0.0])])
    )  # collinear apart
    for a0, a1, b0, b1 in cases:
        got, s, t, diff = segment_distances(a0, a1, b0, b1)
        want = _brute_segment_distance(a0, a1, b0, b1)
        # the sampled minimum is an upper bound within the sampling step
        step = (np.linalg.norm(a1 - a0) + np.linalg.norm(b1 - b0)) / 400
        assert float(got) <= want + 1e-9
        assert float(got) >= want - step - 1e-9
        closest = (a0 + s * (a1 - a0)) - (b0 + t * (b1 - b0))
        assert np.allclose(closest, diff)
        assert np.isclose(np.linalg.norm(diff), got)


def test_capsule_clearance_matches_sampled_surfaces() -> None:
    rng = np.random.default_rng(1)
    a = Capsules(rng.normal(size=(3, 3)) * 0.3, rng.normal(size=(3, 3)) * 0.3,
                 rng.uniform(0.01, 0.08, 3))  # fmt: skip
    b = Capsules(rng.normal(size=(4, 3)) * 0.3 + 0.5, rng.normal(size=(4, 3)) * 0.3 + 0.5,
                 rng.uniform(0.01, 0.08, 4))  # fmt: skip
    got = pairwise_clearance(a, b)
    for i in range(len(a)):
        for j in range(len(b)):
            want = _brute_segment_distance(a.starts[i], a.ends[i], b.starts[j], b.ends[j])
            assert abs(got[i, j] - (want - a.radii[i] - b.radii[j])) < 2e-3
    best = clearance(a, b)
    assert best.distance_m == pytest.approx(float(got.min()))
    # the reported points are on the axes and their distance is the axis distance
    i, j = best.index_a, best.index_b
    assert np.linalg.norm(best.point_a_m - best.point_b_m) - a.radii[i] - b.radii[j] == (
        pytest.approx(best.distance_m)
    )


def test_clearance_gradient_matches_finite_differences() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        a0, a1, b0, b1 = rng.normal(size=(4, 3)) * 0.3
        d, s, _, diff = segment_distances(a0, a1, b0, b1)
        n = diff / d
        grad_a0, grad_a1 = (1 - s) * n, s * n
        h = 1e-6
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            fd0 = (
                segment_distances(a0 + e, a1, b0, b1)[0] - segment_distances(a0 - e, a1, b0, b1)[0]
            ) / (2 * h)
            fd1 = (
                segment_distances(a0, a1 + e, b0, b1)[0] - segment_distances(a0, a1 - e, b0, b1)[0]
            ) / (2 * h)
            assert fd0 == pytest.approx(grad_a0[k], abs=1e-5)
            assert fd1 == pytest.approx(grad_a1[k], abs=1e-5)


def test_two_link_arm_keeps_link_lengths_and_leans_in_out_of_reach() -> None:
    arm = ArmModel()
    shoulder = np.array([1.10, 0.05, 0.32])
    rng = np.random.default_rng(3)
    wrists = shoulder + rng.normal(size=(200, 3)) * 0.25
    shoulders, elbows, ws, tips = arm.segments(wrists, shoulder)
    reach = np.linalg.norm(wrists - shoulder, axis=1)
    inside = (reach < arm.upper_arm_m + arm.forearm_m) & (reach > 0.1)
    assert np.allclose(np.linalg.norm(elbows - shoulders, axis=1)[inside], arm.upper_arm_m)
    assert np.allclose(np.linalg.norm(ws - elbows, axis=1), arm.forearm_m)
    assert np.allclose(np.linalg.norm(tips - ws, axis=1), arm.hand_m)
    # out of reach the shoulder moved towards the wrist and the arm is straight
    out = reach > arm.upper_arm_m + arm.forearm_m
    assert out.any()
    assert np.allclose(np.linalg.norm(ws - shoulders, axis=1)[out], arm.upper_arm_m + arm.forearm_m)
    # elbows hang below the shoulder-wrist line for a forward reach
    w = shoulder + np.array([-0.45, 0.0, -0.2])
    e = arm.elbow(shoulder, w)
    assert e[2] < (shoulder[2] + w[2]) / 2


def test_markers_of_a_stream_are_used_as_given() -> None:
    arm = ArmModel()
    caps = arm.capsules([0.7, 0.0, 0.1], shoulder_m=[1.1, 0.0, 0.4], elbow_m=[1.0, 0.1, 0.1])
    assert np.allclose(caps.ends[0], [1.0, 0.1, 0.1])
    assert np.allclose(caps.starts[0], [1.1, 0.0, 0.4])
    assert caps.names == ("upper_arm", "forearm", "hand")


def test_panda_capsules_follow_the_mujoco_model() -> None:
    import mujoco

    from kobo.common.panda.model import load_model

    bodies = PandaBodies()
    caps = bodies.capsules(np.asarray(HOME_RAD))
    assert len(caps) >= 15 and "hand_geom" in caps.names and "table" not in caps.names
    # capsules posed from the MuJoCo geoms agree with the clearance to a probe point
    model = load_model()
    data = mujoco.MjData(model)
    data.qpos[:] = HOME_RAD
    mujoco.mj_kinematics(model, data)
    probe = Capsules(np.array([[0.5, 0.2, 0.3]]), np.array([[0.5, 0.2, 0.3]]), np.array([0.0]))
    ours = pairwise_clearance(caps, probe)[:, 0]
    for k, name in enumerate(caps.names):
        g = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)
        axis = data.geom_xmat[g].reshape(3, 3)[:, 2]
        half = model.geom_size[g][1]
        want = _brute_segment_distance(
            data.geom_xpos[g] - half * axis, data.geom_xpos[g] + half * axis,
            probe.starts[0], probe.ends[0], n=1001,
        ) - model.geom_size[g][0]  # fmt: skip
        assert ours[k] == pytest.approx(want, abs=1e-3)
    # the sampled spheres cover the last links' capsules
    points = bodies.points(np.asarray(HOME_RAD))
    last = [
        k
        for k, n in enumerate(caps.names)
        if n.startswith(("link5", "link6", "link7", "hand", "finger"))
    ]
    rng = np.random.default_rng(4)
    for k in last:
        f = rng.uniform(size=50)
        on_axis = caps.starts[k] + f[:, None] * (caps.ends[k] - caps.starts[k])
        gap = (
            np.linalg.norm(on_axis[:, None, :] - points.positions_m[None], axis=2) - points.radii_m
        )
        assert np.all(gap.min(axis=1) <= -caps.radii[k] + 1e-9)


def _segment_distances_plainly(a0, a1, b0, b1):  # type: ignore[no-untyped-def]
    """Ericson 5.1.9 step by step, every case on every pair (the reference of the fast one)."""
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a, e = np.einsum("...k,...k->...", d1, d1), np.einsum("...k,...k->...", d2, d2)
    f, c = np.einsum("...k,...k->...", d2, r), np.einsum("...k,...k->...", d1, r)
    b = np.einsum("...k,...k->...", d1, d2)
    a_pt, e_pt = a <= 1e-18, e <= 1e-18
    safe_a, safe_e = np.where(a_pt, 1.0, a), np.where(e_pt, 1.0, e)
    denom = a * e - b * b
    parallel = denom <= 1e-12 * np.maximum(a * e, 1e-18)
    s = np.where(parallel, 0.0, np.clip((b * f - c * e) / np.where(parallel, 1.0, denom), 0, 1))
    t = (b * s + f) / safe_e
    s = np.where(t < 0.0, np.clip(-c / safe_a, 0.0, 1.0), s)
    s = np.where(t > 1.0, np.clip((b - c) / safe_a, 0.0, 1.0), s)
    t = np.clip(t, 0.0, 1.0)
    s = np.where(e_pt, np.clip(-c / safe_a, 0.0, 1.0), s)
    t = np.where(e_pt, 0.0, t)
    t = np.where(a_pt, np.clip(f / safe_e, 0.0, 1.0), t)
    s = np.where(a_pt, 0.0, s)
    s = np.where(a_pt & e_pt, 0.0, s)
    t = np.where(a_pt & e_pt, 0.0, t)
    diff = (a0 + s[..., None] * d1) - (b0 + t[..., None] * d2)
    return np.sqrt(np.einsum("...k,...k->...", diff, diff)), s, t, diff


@pytest.mark.parametrize("case", ["general", "points_a", "points_b", "both", "parallel"])
def test_segment_distances_equal_the_plain_steps_bit_for_bit(case: str) -> None:
    """The case analysis skipped where no pair needs it (issue 12) changes no number."""
    rng = np.random.default_rng(11)
    a0, b0 = rng.normal(size=(60, 3)), rng.normal(size=(60, 3))
    a1, b1 = a0 + 0.3 * rng.normal(size=(60, 3)), b0 + 0.3 * rng.normal(size=(60, 3))
    if case in ("points_a", "both"):
        a1[::3] = a0[::3]
    if case in ("points_b", "both"):
        b1[::2] = b0[::2]
    if case == "parallel":
        b1 = b0 + (a1 - a0) * rng.normal(size=(60, 1))
    for args in ((a0, a1, b0, b1), (a0[:, None], a1[:, None], b0[None, :9], b1[None, :9])):
        got, want = segment_distances(*args), _segment_distances_plainly(*args)
        for g, w in zip(got, want, strict=True):
            np.testing.assert_array_equal(g, w)


def test_hand_capsules_are_the_arm_segments_bit_for_bit() -> None:
    """The fused forearm/hand capsules of many particles equal :meth:`ArmModel.segments`."""
    arm = ArmModel()
    shoulder = np.array([0.9, 0.1, 0.3])
    rng = np.random.default_rng(12)
    clouds = [shoulder + rng.normal(scale=s, size=(20, 39, 3)) for s in (0.1, 0.3, 0.8)]
    # at the shoulder, folded, out of reach (leaning in), along the elbow hint
    clouds.append(shoulder + np.array([[0, 0, 0], [0, 0, -0.01], [0, 2.0, -1.0], [0, 0.4, -0.2]]))
    for wrists in clouds:
        starts, ends, radii = arm.hand_capsules(wrists, shoulder)
        _, elbow, wrist, tip = arm.segments(wrists, shoulder)
        np.testing.assert_array_equal(starts, np.stack([elbow, wrist], axis=-2))
        np.testing.assert_array_equal(ends, np.stack([wrist, tip], axis=-2))
        np.testing.assert_array_equal(radii, [arm.forearm_radius_m, arm.hand_radius_m])
