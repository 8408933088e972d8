"""Integration over a real in-process router: wrist stream -> perception -> adapted plan."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.services.adaptation.config import AdaptationConfig, AdapterConfig
from kobo.services.adaptation.service import AdaptationService
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.service import PerceptionService

START = np.array([0.30, 0.55, 0.10])
GOAL = np.array([0.50, -0.25, 0.10])


def _straight_plan(plan_id: int) -> m.RobotTrajectory:
    times = np.linspace(0.0, 4.0, 81)
    s = times / times[-1]
    positions = START + np.outer(s, GOAL - START)
    return m.RobotTrajectory(
        source="test",
        space="task",
        times_s=m.NDArray.of(times),
        positions=m.NDArray.of(positions),
        plan_id=plan_id,
    )


def test_injected_stream_gives_predictions_and_an_adapted_plan(router: str, tmp_path: Path) -> None:
    perception = PerceptionService(PerceptionServiceConfig(state_dir=str(tmp_path)))
    adaptation = AdaptationService(
        AdaptationConfig(
            mode="spatial",
            replan_rate_hz=50.0,
            unnamed_plans="fit",
            # No wall-time budget, and the fail safe's staleness limits far above this loop's
            # pace: on a loaded machine an 8 ms solve may run out, or the injected stream fall
            # behind 150 Hz so that predictions arrive more than 0.3 s apart, and either
            # stops the robot -- the budget and the fail safe working, not what this checks.
            adapter=AdapterConfig(max_solve_ms=1e6),
            perception_timeout_s=10.0,
            prediction_max_age_s=10.0,
        )
    )
    # The person's wrist rests on the robot's straight path, 2 s into it (the robot's links
    # reach its arm inside the prediction horizon).
    wrist = START + 0.5 * (GOAL - START) + np.array([0.0, 0.0, 0.02])
    predicted = threading.Event()
    adapted: list[m.AdaptedTrajectory] = []
    commands: list[m.TaskTrajectory] = []
    got_adapted = threading.Event()

    def on_adapted(msg: m.AdaptedTrajectory, _key: str) -> None:
        adapted.append(msg)
        if np.isfinite(msg.min_predicted_distance_m) and msg.phase > 0.05:
            got_adapted.set()

    def on_command(msg: m.SimCommand, _key: str) -> None:
        if isinstance(msg, m.TaskTrajectory):
            commands.append(msg)

    with (
        running(perception, router),
        running(adaptation, router),
        client_bus(router) as bus,
    ):
        bus.subscribe(bus.keys.adapted_trajectory, on_adapted)
        bus.subscribe(bus.keys.sim_command, on_command)
        bus.subscribe(bus.keys.prediction_any, lambda *_: predicted.set())
        assert wait_for_subscriber(bus, bus.keys.wrist("alice"))
        assert wait_for_subscriber(bus, bus.keys.adaptation_plan)
        status = bus.query(bus.keys.adaptation_mode, m.AdaptationModeRequest())
        assert status.mode == "spatial" and status.active_plan_id == -1
        rng = np.random.default_rng(0)
        t0 = 1000.0
        for k in range(3000):  # up to 20 s of 150 Hz frames, until the plan is adapted
            x = wrist + 0.002 * rng.normal(size=3)
            pose = m.WristPose(
                subject="alice",
                stamp_s=t0 + k / 150.0,
                position_m=(float(x[0]), float(x[1]), float(x[2])),
                seq=k,
            )
            bus.publish(bus.keys.wrist("alice"), pose)
            if predicted.is_set() and status.plans_received == 0:
                bus.publish(bus.keys.adaptation_plan, _straight_plan(7))
                status = m.AdaptationStatus(mode="spatial", plans_received=1)
            if got_adapted.wait(1.0 / 150.0):
                break
        assert got_adapted.is_set(), "no adapted plan based on predictions"
        status = bus.query(bus.keys.adaptation_mode, m.AdaptationModeRequest(mode="temporal"))
        assert status.mode == "temporal" and status.plans_received == 1 and status.replans > 0

    final = [a for a in adapted if np.isfinite(a.min_predicted_distance_m)][-1]
    assert final.plan_id == 7 and final.mode in ("spatial", "temporal")
    # the replan's CPU time, beside its wall time (their difference: waiting for a core;
    # the two clocks are read one after the other, a GIL switch between them costs some us)
    assert all(0.0 < a.cpu_time_ms <= a.solve_time_ms + 1.0 for a in adapted)
    assert final.feasible or final.fallback == "stop"
    if final.feasible:  # surface to surface, robot spheres against the arm's capsules
        assert final.min_predicted_distance_m >= AdaptationConfig().adapter.eps_o_m - 1e-3
    # Within the prediction horizon (1 s) the straight plan comes within 0.1 m of the
    # person; the adapted one keeps its distance (beyond it, later replans take over).
    spatial = [a for a in adapted if a.mode == "spatial" and a.feasible and a.phase > 0.0]
    assert spatial
    horizon = spatial[-1].times_s.to_numpy() <= 1.0
    path = spatial[-1].positions_m.to_numpy()[horizon]
    assert np.min(np.linalg.norm(path - wrist, axis=1)) > 0.15
    # Every plan streamed to the sim carries the watchdog deadline.
    assert commands and all(c.stale_after_s == 0.3 for c in commands)
    assert all(c.positions_m.to_numpy().shape[1] == 3 for c in commands)
    # Each AdaptedTrajectory names the command that took its plan to the robot before it
    # (the last one's command may still be on its way when the test's session closes).
    sent = {c.command_id: c for c in commands}
    for a in adapted[:-1]:
        assert a.command_id in sent
        np.testing.assert_array_equal(
            sent[a.command_id].positions_m.to_numpy(), a.positions_m.to_numpy()
        )


def test_joint_space_plans_are_rejected(router: str) -> None:
    service = AdaptationService(AdaptationConfig(unnamed_plans="fit"))
    with running(service, router), client_bus(router) as bus:
        assert wait_for_subscriber(bus, bus.keys.adaptation_plan)
        joint = m.RobotTrajectory(
            source="test",
            space="joint",
            times_s=m.NDArray.of([0.0, 1.0]),
            positions=m.NDArray.of(np.zeros((2, 7))),
        )
        bus.publish(bus.keys.adaptation_plan, joint)
        task = _straight_plan(3)
        bus.publish(bus.keys.adaptation_plan, task)
        status = None
        for _ in range(200):
            status = bus.query(bus.keys.adaptation_mode, m.AdaptationModeRequest())
            if status.plans_received == 1 and service.plans_rejected == 1:
                break
        assert status is not None and status.plans_received == 1
        assert service.plans_rejected == 1


def test_a_replan_that_raises_stops_the_robot_and_the_service_lives_on(
    router: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    adaptation = AdaptationService(
        AdaptationConfig(mode="spatial", replan_rate_hz=50.0, unnamed_plans="fit")
    )

    def explode(_now_s: float) -> None:
        raise RuntimeError("solver blew up")

    with running(adaptation, router), client_bus(router) as bus:
        stops = bus.latest(bus.keys.sim_command)
        assert wait_for_subscriber(bus, bus.keys.adaptation_plan)
        monkeypatch.setattr(adaptation, "step", explode)
        bus.publish(bus.keys.adaptation_plan, _straight_plan(7))
        assert stops.wait(5.0) is not None
        assert wait_until(lambda: adaptation.replan_failures >= 2)
