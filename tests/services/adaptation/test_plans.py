"""Plans by skill name, PlanResult, the closed phase loop and the perception fail safe."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.promp.task import TaskProMP, save_promps
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.scenarios.pickplace import LAYOUT
from kobo.scenarios.refill import learn_refill_promps
from kobo.services.adaptation.config import AdaptationConfig
from kobo.services.adaptation.service import (
    AdaptationService,
    TaskLibraryError,
    load_task_library,
)
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.service import PerceptionService
from kobo.services.sim.config import SimConfig
from kobo.services.sim.service import SimService


def _named(skill: str, plan_id: int) -> m.RobotTrajectory:
    return m.RobotTrajectory(
        source="test", space="task", times_s=m.NDArray.of(np.zeros(1)),
        positions=m.NDArray.of(np.zeros((1, 3))), plan_id=plan_id, skill=skill,
    )  # fmt: skip


def _results(bus: Bus) -> tuple[list[m.PlanResult], threading.Event]:
    got: list[m.PlanResult] = []
    event = threading.Event()

    def on_result(msg: m.PlanResult, _key: str) -> None:
        got.append(msg)
        event.set()

    bus.subscribe(bus.keys.plan_result, on_result)
    return got, event


def _demos() -> list[tuple[np.ndarray, np.ndarray]]:
    from kobo.scenarios.refill import refill_demonstrations

    return refill_demonstrations(
        LAYOUT.position("E"), LAYOUT.position("F"), LAYOUT.position("A"),
        np.random.default_rng(1),
    )  # fmt: skip


def test_the_library_is_read_from_disk_and_bad_files_are_one_line_errors(tmp_path: Path) -> None:
    promps = learn_refill_promps(LAYOUT, np.random.default_rng(5))
    path = tmp_path / "task.json"
    other = TaskProMP.fit("sorting/pick", [(t, x + 0.1) for t, x in _demos()])
    save_promps(path, [promps["F->E"], other])
    library = load_task_library(str(path))
    assert set(library) == {"F->E", "E->F", "sorting/pick"}
    assert np.allclose(library["F->E"].mean_w, promps["F->E"].mean_w)
    assert set(load_task_library("")) == {"F->E", "E->F"}
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(TaskLibraryError, match=r"bad\.json"):
        load_task_library(str(tmp_path / "bad.json"))


def test_unknown_skills_and_unnamed_plans_fail_with_a_reason(router: str) -> None:
    service = AdaptationService()
    with running(service, router), client_bus(router) as bus:
        got, _ = _results(bus)
        assert wait_for_subscriber(bus, bus.keys.adaptation_plan)
        bus.publish(bus.keys.adaptation_plan, _named("pick", 1))
        assert wait_until(lambda: len(got) >= 1)
        unnamed = m.RobotTrajectory(
            source="test", space="task", times_s=m.NDArray.of([0.0, 1.0]),
            positions=m.NDArray.of(np.zeros((2, 3))), plan_id=2,
        )  # fmt: skip
        bus.publish(bus.keys.adaptation_plan, unnamed)
        assert wait_until(lambda: len(got) >= 2)
    by_id = {r.plan_id: r for r in got}
    assert by_id[1].outcome == "failed" and "unknown skill 'pick'" in by_id[1].reason
    assert by_id[2].outcome == "failed" and "no skill" in by_id[2].reason


def test_a_named_skill_runs_on_the_sim_to_done_and_a_newer_plan_supersedes(router: str) -> None:
    sim = SimService(SimConfig())
    service = AdaptationService(AdaptationConfig(mode="combined"))
    with running(sim, router), running(service, router), client_bus(router) as bus:
        got, _ = _results(bus)
        adapted = bus.queue(bus.keys.adapted_trajectory, maxsize=10_000)
        assert wait_for_subscriber(bus, bus.keys.adaptation_plan)
        # Move to F first (the start of F->E), then replace that plan at once.
        bus.publish(bus.keys.adaptation_plan, _named("E->F", 10))
        assert wait_until(lambda: service.status().active_plan_id == 10, 10.0)
        bus.publish(bus.keys.adaptation_plan, _named("F->E", 11))
        assert wait_until(lambda: any(r.plan_id == 11 for r in got), 30.0)
    by_id = {r.plan_id: r for r in got}
    assert by_id[10].outcome == "superseded" and "plan 11" in by_id[10].reason
    assert by_id[11].outcome == "done" and by_id[11].skill == "F->E"
    assert by_id[11].duration_s > 0.0
    plans = []
    while (item := adapted.get(0.0)) is not None:
        plans.append(item[0])
    assert any(p.plan_id == 11 and p.phase > 0.9 for p in plans)


@contextmanager
def _streaming(bus: Bus, subject: str, wrist: np.ndarray) -> Iterator[None]:
    """A person resting their wrist at ``wrist``, 150 Hz, until the block ends."""
    stop = threading.Event()

    def body() -> None:
        rng = np.random.default_rng(0)
        k = 0
        while not stop.is_set():
            x = wrist + 0.002 * rng.normal(size=3)
            bus.publish(
                bus.keys.wrist(subject),
                m.WristPose(subject=subject, stamp_s=time.time(),
                            position_m=(float(x[0]), float(x[1]), float(x[2])), seq=k),
            )  # fmt: skip
            k += 1
            stop.wait(1.0 / 150.0)  # the stream's own rate, not a synchronisation

    thread = threading.Thread(target=body, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join(timeout=2.0)


def test_the_robot_rests_while_perception_is_gone_and_moves_on_when_it_is_back(
    router: str, tmp_path: Path
) -> None:
    service = AdaptationService(AdaptationConfig(mode="combined", replan_rate_hz=50.0))
    person = np.array([1.0, -0.3, 0.1])  # far from the refill motions
    with running(service, router), client_bus(router) as bus:
        adapted = bus.queue(bus.keys.adapted_trajectory, maxsize=100_000)
        assert wait_for_subscriber(bus, bus.keys.adaptation_plan)

        def drain() -> list[m.AdaptedTrajectory]:
            out = []
            while (item := adapted.get(0.0)) is not None:
                out.append(item[0])
            return out

        def wait_for(predicate) -> m.AdaptedTrajectory:  # type: ignore[no-untyped-def]
            seen: list[m.AdaptedTrajectory] = []

            def check() -> bool:
                seen.extend(drain())
                return bool(seen) and predicate(seen[-1])

            assert wait_until(check, 20.0), seen[-1] if seen else "no adapted plan"
            return seen[-1]

        with _streaming(bus, "alice", person):
            perception = PerceptionService(PerceptionServiceConfig(state_dir=str(tmp_path)))
            with running(perception, router):
                bus.publish(bus.keys.adaptation_plan, _named("F->E", 1))
                moving = wait_for(lambda a: a.safety == "" and a.phase_velocity > 0.5)
            # perception gone while alice streams: slowed to rest, with the reason
            rest = wait_for(lambda a: a.safety != "" and a.phase_velocity == 0.0)
            assert "perception lost" in rest.safety and rest.phase >= moving.phase
            held = wait_for(lambda a: a.safety != "")
            assert held.phase == pytest.approx(rest.phase)
            perception = PerceptionService(PerceptionServiceConfig(state_dir=str(tmp_path)))
            with running(perception, router):
                again = wait_for(lambda a: a.safety == "" and a.phase > rest.phase)
        assert again.plan_id == 1
