"""The per-motion adapter: modes, fallbacks, predicted distance."""

from __future__ import annotations

from collections.abc import Callable

import msgspec
import numpy as np
import pytest

from kobo.common.messages import AdaptationMode
from kobo.common.promp.task import TaskProMP
from kobo.scenarios.refill import refill_demonstrations
from kobo.services.adaptation import adapter as adapter_module
from kobo.services.adaptation.adapter import (
    AdaptedPlan,
    Adapter,
    Prediction,
    merge_predictions,
    supported_particles,
    timed_distances,
)
from kobo.services.adaptation.config import AdapterConfig

START = np.array([0.30, -0.50, 0.10])
GOAL = np.array([0.60, 0.00, 0.10])
HUMAN = np.array([0.95, 0.00, 0.10])
# The solver's wall-time budget makes a replan's outcome depend on how busy the machine is;
# these behaviour tests give it none (the budget is a benchmark's concern).
# The thesis' point geometry (TCP against wrist particles) with its point-to-point margins; the
# body geometry has its own tests below.
POINTS = AdapterConfig(eps_o_m=0.20, stop_distance_m=0.22, link_geometry=False)
UNTIMED = msgspec.structs.replace(POINTS, max_solve_ms=1e6)


@pytest.fixture(scope="module")
def promp() -> TaskProMP:
    return TaskProMP.fit(
        "F->E", refill_demonstrations(START, GOAL, HUMAN, np.random.default_rng(2))
    )


def _cloud(centre: np.ndarray, now_s: float, seed: int = 0) -> Prediction:
    rng = np.random.default_rng(seed)
    times = now_s + 0.1 * np.arange(1, 21, dtype=np.float64)
    particles = np.asarray(centre + 0.02 * rng.normal(size=(50, 20, 3)), dtype=np.float64)
    return Prediction(times, particles)


def _drive(
    adapter: Adapter, centre_at: Callable[[float], np.ndarray], seconds: float
) -> tuple[float, float, list[AdaptedPlan]]:
    t, closest, plans = 0.0, np.inf, []
    while t < seconds and not adapter.done:
        t += 0.05
        centre = centre_at(t)
        plan = adapter.replan(t, [_cloud(centre, t, seed=int(t * 100))])
        plans.append(plan)
        closest = min(closest, float(np.linalg.norm(adapter.current_position() - centre)))
    return t, closest, plans


@pytest.mark.parametrize("mode", ["spatial", "temporal", "combined"])
def test_adaptive_modes_keep_away_from_a_person_on_the_path(
    promp: TaskProMP, mode: AdaptationMode
) -> None:
    mid = promp.positions([0.5])[0]

    def centre_at(t: float) -> np.ndarray:
        return mid if 0.3 < t < 3.0 else np.array([1.2, 0.5, 0.1])

    _, unadapted, _ = _drive(Adapter(promp, POINTS, "none", 0.0), centre_at, 10.0)
    t, closest, plans = _drive(Adapter(promp, UNTIMED, mode, 0.0), centre_at, 10.0)
    assert unadapted < 0.1
    assert closest > 0.15
    assert plans[-1].done
    if mode == "temporal":
        assert min(p.phase_velocity for p in plans) == 0.0
        assert t > promp.duration_s + 1.0


def test_spatial_falls_back_to_stop_and_combined_to_temporal(promp: TaskProMP) -> None:
    """A person on the goal: no bounded deformation exists."""

    def on_goal(_: float) -> np.ndarray:
        return GOAL

    _, closest, spatial = _drive(Adapter(promp, UNTIMED, "spatial", 0.0), on_goal, 6.0)
    stops = [p for p in spatial if p.fallback == "stop"]
    assert stops and all(not p.feasible for p in stops)
    assert all(p.reason for p in stops)  # each says why (the operator sees it in Rerun)
    assert not any(p.reason for p in spatial if p.feasible)
    assert spatial[-1].fallback == "stop" and spatial[-1].phase_velocity == 0.0
    assert not spatial[-1].done and closest > POINTS.eps_o_m
    held = spatial[-1].positions_m
    np.testing.assert_allclose(held, np.repeat(held[:1], held.shape[0], axis=0))  # bounded
    _, closest, combined = _drive(Adapter(promp, UNTIMED, "combined", 0.0), on_goal, 6.0)
    assert any(p.fallback == "temporal" for p in combined)
    assert closest > POINTS.stop_distance_m - 0.05
    assert not combined[-1].done


def test_none_follows_the_mean_at_nominal_speed(promp: TaskProMP) -> None:
    adapter = Adapter(promp, POINTS, "none", 0.0)
    plan = adapter.replan(1.0, [_cloud(promp.positions([0.5])[0], 1.0)])
    assert plan.phase == pytest.approx(1.0 / promp.duration_s)
    assert plan.min_predicted_distance_m < 0.1
    np.testing.assert_allclose(plan.positions_m[0], promp.positions([plan.phase])[0])
    assert plan.times_s[0] == 0.0 and np.all(np.diff(plan.times_s) > 0)


def test_mode_can_change_at_run_time_and_bad_modes_are_rejected(promp: TaskProMP) -> None:
    adapter = Adapter(promp, POINTS, "none", 0.0)
    adapter.set_mode("temporal")
    assert adapter.mode == "temporal"
    with pytest.raises(ValueError, match="unknown adaptation mode"):
        adapter.set_mode("sideways")  # type: ignore[arg-type]


def test_merge_predictions_aligns_people_on_one_grid() -> None:
    a = Prediction(np.array([1.0, 1.1, 1.2]), np.zeros((4, 3, 3)))
    b = Prediction(np.array([1.05, 1.25]), np.ones((2, 2, 3)))
    merged = merge_predictions([a, b], now_s=1.02)
    assert merged is not None
    tau, obstacles = merged
    np.testing.assert_allclose(tau, [0.08, 0.18])
    assert obstacles.shape == (2, 6, 3)
    assert merge_predictions([a], now_s=5.0) is None
    with pytest.raises(ValueError, match="shapes"):
        Prediction(np.zeros(3), np.zeros((4, 2, 3)))


def test_unsupported_particles_are_ignored_and_shapes_kept() -> None:
    rng = np.random.default_rng(4)
    cluster = np.array([0.5, 0.0, 0.1]) + 0.01 * rng.normal(size=(2, 45, 3))
    strays = np.array([0.5, 0.8, 0.1]) + 0.01 * rng.normal(size=(2, 3, 3))  # 3 of 48
    obstacles = np.concatenate([cluster, strays], axis=1)
    kept = supported_particles(obstacles, radius_m=0.1, min_fraction=0.1)
    assert kept.shape == obstacles.shape
    assert np.all(np.linalg.norm(kept - np.array([0.5, 0.0, 0.1]), axis=2) < 0.1)
    np.testing.assert_array_equal(obstacles[:, :45], kept[:, :45])  # input untouched
    assert np.all(np.linalg.norm(obstacles[:, 45:] - [0.5, 0.8, 0.1], axis=2) < 0.1)
    # Every particle kept when the filter is off; a scattered step is parked far away.
    np.testing.assert_array_equal(supported_particles(obstacles, 0.1, 0.0), obstacles)
    scattered = rng.uniform(-5.0, 5.0, size=(1, 20, 3))
    assert np.all(supported_particles(scattered, 0.01, 0.5) > 100.0)


def test_timed_distances_only_compare_nearby_steps() -> None:
    path = np.zeros((6, 3))  # the robot waits at the origin for 5 steps
    obstacles = np.full((5, 1, 3), 10.0)
    obstacles[4, 0] = [0.05, 0.0, 0.0]  # the person arrives at the last step only
    d = timed_distances(path, obstacles, window_steps=1)
    np.testing.assert_allclose(d[4:], 0.05)  # points 4 and 5 see step 5
    assert np.all(d[:4] > 9.0)  # earlier points are long gone when the person arrives


def test_a_person_coming_after_the_robot_left_the_goal_does_not_block_it(
    promp: TaskProMP,
) -> None:
    """The person will reach the goal in 1.5 s; the robot is 0.3 s from it."""
    adapter = Adapter(promp, msgspec.structs.replace(UNTIMED, goal_hold_s=0.5), "temporal", 0.0)
    adapter.scaler.state = type(adapter.scaler.state)(z=0.9)
    times = 0.1 * np.arange(1, 21, dtype=np.float64)
    far = np.array([1.0, -0.4, 0.1])
    arriving = np.where(times[:, None] < 1.5, far, GOAL)  # (S, 3)
    particles = np.broadcast_to(arriving, (50, 20, 3)).copy()
    plan = adapter.replan(0.0, [Prediction(times, particles)])
    assert plan.phase_velocity == 1.0 and adapter.scaler.state.regime == "cruise"


def _supported_by_loops(obstacles: np.ndarray, radius_m: float, min_fraction: float) -> np.ndarray:
    """The density filter written plainly (the reference of the vectorised one)."""
    S, P, _ = obstacles.shape
    out = np.array(obstacles, dtype=np.float64)
    need = max(int(np.ceil(min_fraction * P)), 1)
    for step in range(S):
        pts = obstacles[step]
        close = ((pts[:, None, :] - pts[None, :, :]) ** 2).sum(axis=2) <= radius_m**2
        keep = close.sum(axis=1) >= need
        kept = np.flatnonzero(keep)
        if kept.size == 0:
            out[step] = 1e3
        elif kept.size < P:
            out[step, ~keep] = obstacles[step, kept[0]]
    return out


def test_the_density_filter_matches_its_plain_reference() -> None:
    rng = np.random.default_rng(4)
    for _ in range(50):
        S, P = int(rng.integers(1, 12)), int(rng.integers(1, 40))
        obstacles = rng.normal(0.0, float(rng.uniform(0.01, 0.3)), (S, P, 3))
        radius, fraction = float(rng.uniform(0.01, 0.2)), float(rng.uniform(0.01, 0.6))
        np.testing.assert_array_equal(
            supported_particles(obstacles, radius, fraction),
            _supported_by_loops(obstacles, radius, fraction),
        )


def test_the_density_filter_gives_the_same_in_chunks_of_steps(monkeypatch) -> None:  # type: ignore[no-untyped-def]
    """The filter works a few steps at a time (small temporaries): the chunking changes
    nothing, bit for bit, however the steps are split."""
    rng = np.random.default_rng(5)
    obstacles = rng.normal(0.0, 0.1, (23, 50, 3))
    whole = supported_particles(obstacles, 0.1, 0.05)
    assert not np.array_equal(whole, obstacles)  # some particles were replaced
    for elements in (1, 2_500, 7_500, 16_000, 10**9):  # 1, 1, 3, 6 and all 23 steps
        monkeypatch.setattr(adapter_module, "_PLANE_ELEMENTS", elements)
        np.testing.assert_array_equal(supported_particles(obstacles, 0.1, 0.05), whole)
    np.testing.assert_array_equal(whole, _supported_by_loops(obstacles, 0.1, 0.05))
