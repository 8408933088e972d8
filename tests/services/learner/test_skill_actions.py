"""The learner's actions as learned task-space skills, planned through the adaptation service."""

from __future__ import annotations

import queue
from pathlib import Path

import msgspec
import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.promp.task import save_promps
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.scenarios.robot_tasks import learn_task_skills, skill_names
from kobo.services.learner.config import LearnerConfig
from kobo.services.learner.service import LearnerService

TIMEOUT_S = 10.0


def _library(path: Path, drop: tuple[str, ...] = ()) -> Path:
    names = [n for n in skill_names("sorting") if n not in drop]
    save_promps(path, learn_task_skills("sorting", np.random.default_rng(3), 4, names))
    return path


def _config(library: Path, **overrides: object) -> LearnerConfig:
    base = LearnerConfig(
        task="sorting",
        motion="skills",
        skill_library_path=str(library),
        advice_window_s=0.05,
        question_window_s=0.05,
        feedback_window_s=0.0,
        state_path="",
        plan_timeout_s=20.0,
    )
    return msgspec.structs.replace(base, **overrides)


def test_each_action_is_a_named_skill_and_the_learner_waits_for_its_end(
    router: str, tmp_path: Path
) -> None:
    # No skill leaves home: the first action (a GO-TO from home) cannot be executed.
    library = _library(tmp_path / "skills.json", drop=("home->object", "home->box1", "home->box2"))
    service = LearnerService(_config(library))
    with client_bus(router, service="adaptation") as peer:
        plans: queue.Queue[m.RobotTrajectory] = queue.Queue()
        errors: list[m.InputError] = []
        peer.subscribe(peer.keys.adaptation_plan, lambda p, _k: plans.put(p))
        peer.subscribe(peer.keys.learner_input_error, lambda e, _k: errors.append(e))
        with running(service, router):
            assert wait_for_subscriber(peer, peer.keys.plan_result)
            assert wait_until(lambda: bool(errors), TIMEOUT_S)
            assert "no learned skill 'home->" in errors[0].message
            seen: list[m.RobotTrajectory] = []
            for _ in range(4):
                plan = plans.get(timeout=TIMEOUT_S)
                seen.append(plan)
                # The learner waits for the motion: no next plan before this one ended.
                with pytest.raises(queue.Empty):
                    plans.get(timeout=0.3)
                peer.publish(
                    peer.keys.plan_result,
                    m.PlanResult(
                        plan_id=plan.plan_id, outcome="done", stamp_s=0.0, skill=plan.skill
                    ),
                )
            assert wait_until(lambda: service.skill_outcomes["done"] >= 4, TIMEOUT_S)
    assert all(p.source == "learner" and p.space == "task" for p in seen)
    assert all(p.skill in skill_names("sorting") and not p.skill.startswith("home->") for p in seen)
    assert len({p.plan_id for p in seen}) == 4
    assert all(p.positions.to_numpy().shape == (50, 3) for p in seen)
    assert service.skills_missing >= 1


def test_a_missing_library_is_a_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cannot read the skill library"):
        LearnerService(_config(tmp_path / "nowhere.json"))


def _adaptation_library_field() -> str | None:
    from kobo.services.adaptation.config import AdaptationConfig

    names = {f.name for f in msgspec.structs.fields(AdaptationConfig)}
    for candidate in ("skill_library_path", "library_path", "skills_path", "promp_library_path"):
        if candidate in names:
            return candidate
    return None


@pytest.mark.skipif(
    _adaptation_library_field() is None,
    reason="the adaptation service does not execute named skills yet (issue 10 contract)",
)
def test_skills_run_through_the_real_adaptation_service_and_sim(
    router: str, tmp_path: Path
) -> None:
    """Against the contract: named task-space skills, PlanResult, the sim commanded by
    adaptation. Runs once the adaptation service loads a skill library."""
    from kobo.services.adaptation.config import AdaptationConfig
    from kobo.services.adaptation.service import AdaptationService
    from kobo.services.sim.config import SimConfig
    from kobo.services.sim.service import SimService

    library = _library(tmp_path / "skills.json")
    field = _adaptation_library_field()
    assert field is not None
    adaptation = msgspec.structs.replace(AdaptationConfig(), **{field: str(library)})
    service = LearnerService(_config(library))
    with (
        running(SimService(SimConfig()), router),
        running(AdaptationService(adaptation), router),
        client_bus(router, service="watcher") as watcher,
    ):
        results = watcher.queue(watcher.keys.plan_result, maxsize=1000)
        executed = watcher.queue(watcher.keys.sim_executed, maxsize=100_000)
        with running(service, router):
            outcomes = []
            while len(outcomes) < 3:
                item = results.get(60.0)
                assert item is not None, f"no PlanResult after {outcomes}"
                outcomes.append(item[0].outcome)
        assert outcomes == ["done"] * 3
        command = executed.get(TIMEOUT_S)
        assert command is not None and command[0].source == "adaptation"
