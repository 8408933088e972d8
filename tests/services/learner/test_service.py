"""The learner service over a real in-process router with a scripted teacher."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.services.learner.config import LearnerConfig
from kobo.services.learner.motions import PLACES_M
from kobo.services.learner.service import LearnerService

TIMEOUT_S = 10.0


def config(tmp_path: Path, **kw: object) -> LearnerConfig:
    base: dict[str, object] = {
        "task": "sorting",
        "headless": True,
        "advice_window_s": 30.0,  # never reached: the teacher answers every window
        "feedback_window_s": 30.0,
        "repeat_s": 0.2,
        "state_path": str(tmp_path / "{task}.npz"),
    }
    base.update(kw)
    return LearnerConfig(**base)  # type: ignore[arg-type]


def next_open(q: Any, seen: set[tuple[int, int, str]], kind: str) -> Any:
    """The next open proposal / question / feedback window not answered yet: repeated
    announcements and closing messages are skipped."""
    while True:
        item = q.get(TIMEOUT_S)
        assert item is not None, f"no {kind} within {TIMEOUT_S} s"
        msg = item[0]
        if not getattr(msg, "open", True):
            continue
        tag = (msg.episode, msg.step, getattr(msg, "phase", "feedback"))
        if tag not in seen:
            seen.add(tag)
            return msg


def send(bus: Bus, **kw: object) -> None:
    bus.publish(bus.keys.learner_input, m.TeacherInput(**kw))  # type: ignore[arg-type]


def test_scripted_teacher_decisions_follow_eq_4_1(router: str, tmp_path: Path) -> None:
    with client_bus(router) as bus:
        proposals = bus.queue(bus.keys.learner_proposal)
        decisions = bus.queue(bus.keys.learner_decision)
        windows = bus.queue(bus.keys.learner_feedback_window)
        service = LearnerService(config(tmp_path))
        seen: set[tuple[int, int, str]] = set()
        seen_windows: set[tuple[int, int, str]] = set()
        with running(service, router):
            for step in range(12):
                p = next_open(proposals, seen, "proposal")
                assert p.phase == "advice" and p.task == "sorting"
                assert len(p.q_values) == 6 and p.deadline_s > p.stamp_s
                script = step % 3
                others = [a for a in p.available_actions if a != p.proposed_action]
                if script == 0 and others:
                    send(bus, kind="suggest", episode=p.episode, step=p.step, action=others[0])
                    expected = others[0]
                elif script == 1:
                    send(bus, kind="reject", episode=p.episode, step=p.step)
                    expected = -1
                else:
                    send(bus, kind="dont_know", episode=p.episode, step=p.step)
                    expected = p.proposed_action
                got = decisions.get(TIMEOUT_S)
                assert got is not None
                d = got[0]
                # eq. 4.1: a_h = -1 -> nothing, a_h >= 0 -> a_h, a_h = empty -> a_pi
                assert (d.episode, d.step, d.action) == (p.episode, p.step, expected)
                assert d.source in (("human",) if script < 2 else ("robot", "random"))
                if expected >= 0:
                    w = next_open(windows, seen_windows, "feedback window")
                    assert w.open and w.action == expected
                    send(bus, kind="feedback", episode=w.episode, step=w.step, feedback=1)
            tables = service.live.learner.to_arrays()
        # every suggested or executed step left its trace in A (Alg. 4)
        assert service.errors == 0
        assert tables["advice"].sum() > 0
    # persistence: a new service resumes from the saved tables
    resumed = LearnerService(config(tmp_path))
    saved = resumed.live.learner.to_arrays()
    for name in ("q", "advice"):
        assert np.array_equal(saved[name], tables[name]), name


def test_bad_input_is_answered_and_changes_nothing(router: str, tmp_path: Path) -> None:
    with client_bus(router) as bus:
        proposals = bus.queue(bus.keys.learner_proposal)
        errors = bus.queue(bus.keys.learner_input_error)
        decisions = bus.queue(bus.keys.learner_decision)
        service = LearnerService(config(tmp_path, state_path=""))
        with running(service, router):
            got = proposals.get(TIMEOUT_S)
            assert got is not None
            p = got[0]
            before = service.live.learner.to_arrays()
            ep, st = p.episode, p.step
            cases = [
                (dict(kind="suggest", episode=ep, step=st, action=17), "unknown action id 17"),
                (dict(kind="suggest", episode=ep, step=st, action=4), "PICK-UP is not available"),
                (
                    dict(kind="suggest", episode=ep, step=st + 5, action=1),
                    "outside the open window",
                ),
                (dict(kind="feedback", episode=ep, step=st, feedback=1), "not taken now"),
                (dict(kind="accept", episode=ep, step=st), "not taken now"),
            ]
            for body, text in cases:
                send(bus, **body)
                err = errors.get(TIMEOUT_S)
                assert err is not None and text in err[0].message, (body, err)
            bus.publish_raw(bus.keys.learner_input, b"\x93garbage")
            err = errors.get(TIMEOUT_S)
            assert err is not None and err[0].message.startswith("malformed teacher input")
            after = service.live.learner.to_arrays()
            for name in ("q", "advice"):
                assert np.array_equal(before[name], after[name])
            assert service.bus.stats.malformed[bus.keys.learner_input.key] == 1
            # the window is still open: valid input is still taken
            send(bus, kind="dont_know", episode=ep, step=st)
            d = decisions.get(TIMEOUT_S)
            assert d is not None and d[0].action == p.proposed_action


def test_robot_questions_wrong_advice_on_the_bus(router: str, tmp_path: Path) -> None:
    with client_bus(router) as bus:
        proposals = bus.queue(bus.keys.learner_proposal)
        decisions = bus.queue(bus.keys.learner_decision)
        service = LearnerService(
            config(tmp_path, state_path="", confidence="heuristic", feedback_window_s=0.0)
        )
        live = service.live
        live.learner.beta[:] = 1.0
        live.learner.q[0, 0] = [0.0, 5.0, -1.0, -1.0, 0.0, 0.0]  # home: GO-TO-OBJECT is best
        seen: set[tuple[int, int, str]] = set()
        with running(service, router):
            p = next_open(proposals, seen, "proposal")
            assert p.state == 0
            send(bus, kind="suggest", episode=p.episode, step=p.step, action=2)  # GO-TO-BOX1
            q = next_open(proposals, seen, "question")
            assert q.phase == "question" and q.suggested_action == 2 and q.robot_actions == (1,)
            assert "I am not sure if it is a good idea to do GO-TO-BOX1" in q.question
            send(bus, kind="accept", episode=q.episode, step=q.step)
            d = decisions.get(TIMEOUT_S)
            assert d is not None
            assert (d[0].action, d[0].source) == (1, "robot_questioned")
            assert d[0].robot_message == q.question


def test_each_action_moves_the_panda_unless_headless(router: str, tmp_path: Path) -> None:
    with client_bus(router) as bus:
        proposals = bus.queue(bus.keys.learner_proposal)
        commands: Any = bus.queue(bus.keys.sim_command)
        service = LearnerService(
            config(
                tmp_path, state_path="", headless=False, feedback_window_s=0.0, motion_timeout_s=0.2
            )
        )
        with running(service, router):
            p = proposals.get(TIMEOUT_S)
            assert p is not None
            send(
                bus, kind="suggest", episode=p[0].episode, step=p[0].step, action=1
            )  # GO-TO-OBJECT
            got = commands.get(TIMEOUT_S)
            assert got is not None
            command = got[0]
            assert isinstance(command, m.TaskTarget) and command.command_id == 1
            assert command.position_m == (0.55, 0.0, 0.30)


@pytest.mark.slow
def test_executed_actions_move_the_simulated_panda(router: str, tmp_path: Path) -> None:
    """Real MuJoCo sim: GO-TO-OBJECT, PICK-UP, GO-TO-BOX1 end where :data:`PLACES_M` says."""
    from kobo.services.sim.config import SimConfig
    from kobo.services.sim.service import SimService

    with running(SimService(SimConfig()), router), client_bus(router) as bus:
        assert wait_for_subscriber(bus, bus.keys.sim_command)
        proposals = bus.queue(bus.keys.learner_proposal)
        decisions = bus.queue(bus.keys.learner_decision)
        executed = bus.queue(bus.keys.sim_executed)
        joints = bus.latest(bus.keys.sim_joint_state)
        service = LearnerService(
            config(tmp_path, state_path="", headless=False, feedback_window_s=0.0)
        )
        seen: set[tuple[int, int, str]] = set()
        with running(service, router):
            plan = [(1, "object"), (4, "object"), (2, "box1")]  # GO-TO-OBJECT, PICK-UP, GO-TO-BOX1
            for command_id, (action, place) in enumerate(plan, start=1):
                p = next_open(proposals, seen, "proposal")
                send(bus, kind="suggest", episode=p.episode, step=p.step, action=action)
                d = decisions.get(TIMEOUT_S)
                assert d is not None and d[0].action == action
                done = executed.get(TIMEOUT_S)
                assert done is not None and done[0].command_id == command_id
                # the learner proposes again only once the sim holds the motion's end
                next_p = next_open(proposals, seen, "proposal")
                seen.discard((next_p.episode, next_p.step, next_p.phase))
                # (our subscription may lag the learner's by a sample)

                def holds(cid: int = command_id) -> bool:
                    s = joints.get()
                    return s is not None and s.command_id == cid and s.mode == "idle"

                assert wait_until(holds)
                state = joints.get()
                assert state is not None
                error_m = np.linalg.norm(np.subtract(state.ee_position_m, PLACES_M[place]))
                assert error_m < 0.01, (place, state.ee_position_m)
