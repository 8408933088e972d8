"""One voice commands the robot: control taken and released through the sim's queryable."""

from __future__ import annotations

import threading

import pytest

from kobo.common import control
from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.control import SimControl
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.services.sim.config import SimConfig
from kobo.services.sim.control import ControlArbiter
from kobo.services.sim.service import SimService

TIMEOUT_S = 10.0
# A lease far longer than any test: expiry must never decide an outcome here.
CONFIG = SimConfig(control_lease_s=600.0)


def _status(bus: Bus) -> m.SimStatus:
    return bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=10.0)


def _target(command_id: int, y_m: float) -> m.TaskTarget:
    return m.TaskTarget(position_m=(0.45, y_m, 0.45), command_id=command_id)


def test_only_the_holders_commands_execute_and_each_names_its_source(router: str) -> None:
    with (
        running(SimService(CONFIG), router) as sim,
        client_bus(router, service="skills") as skills,
        client_bus(router, service="learner") as learner,
        client_bus(router, service="watcher") as watcher,
    ):
        executed = watcher.queue(watcher.keys.sim_executed, maxsize=10_000)
        changes = watcher.queue(watcher.keys.sim_control, maxsize=1000)
        assert wait_for_subscriber(skills, skills.keys.sim_command)
        assert wait_for_subscriber(learner, learner.keys.sim_command)
        first, second = SimControl(skills), SimControl(learner)
        assert first.take()
        assert not second.take()  # skills holds it and its lease is far from over
        assert _status(watcher).control_holder == "skills"

        # Both command at once, from two threads.
        rounds = 30

        def send(bus: Bus, base: int, y_m: float) -> None:
            for i in range(1, rounds + 1):
                bus.publish(bus.keys.sim_command, _target(base + i, y_m))

        threads = [
            threading.Thread(target=send, args=(skills, 0, 0.1)),
            threading.Thread(target=send, args=(learner, 1000, -0.1)),
        ]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        # Every learner command reached the sim and was refused.
        assert wait_until(lambda: _status(watcher).commands_refused == rounds, TIMEOUT_S)
        # The holder's last command executes (earlier ones may be superseded by newer ones).
        seen: list[m.ExecutedCommand] = []
        while not seen or seen[-1].command_id != rounds:
            item = executed.get(TIMEOUT_S)
            assert item is not None, f"the holder's last command did not execute: {seen}"
            seen.append(item[0])
        assert all(e.source == "skills" for e in seen)
        assert all(e.command_id <= rounds for e in seen)

        # A stop is obeyed from anyone allowed to command, holder or not.
        learner.publish(learner.keys.sim_command, m.SimStop(command_id=2001))
        item = executed.get(TIMEOUT_S)
        assert item is not None
        assert (item[0].command_id, item[0].kind, item[0].source) == (2001, "sim_stop", "learner")

        # Released: the other takes control, and now its commands are the ones that execute.
        first.release()
        assert wait_until(lambda: second.holder() == "", TIMEOUT_S)  # announced on sim/control
        assert second.take()
        learner.publish(learner.keys.sim_command, _target(3001, -0.1))
        skills.publish(skills.keys.sim_command, _target(3002, 0.1))
        assert wait_until(lambda: sim.control.refused == rounds + 1, TIMEOUT_S)
        item = executed.get(TIMEOUT_S)
        assert item is not None and (item[0].command_id, item[0].source) == (3001, "learner")

        # Every change was announced on sim/control, in order.
        reasons: list[tuple[str, str]] = []
        while len(reasons) < 3:
            change = changes.get(TIMEOUT_S)
            assert change is not None, reasons
            if change[0].reason:  # skip the periodic re-announcements
                reasons.append((change[0].holder, change[0].reason))
        assert reasons == [("skills", "taken"), ("", "released"), ("learner", "taken")]


def test_control_is_freed_and_the_robot_brakes_when_the_holder_goes(router: str) -> None:
    with (
        running(SimService(CONFIG), router) as sim,
        client_bus(router, service="watcher") as watcher,
    ):
        executed = watcher.queue(watcher.keys.sim_executed, maxsize=1000)
        with client_bus(router, service="adaptation") as holder:
            holder.declare_alive()
            assert wait_until(lambda: "adaptation" in watcher.alive_services(0.2), TIMEOUT_S)
            assert SimControl(holder).take()
        assert wait_until(lambda: sim.control.holder == "", TIMEOUT_S)
        item = executed.get(TIMEOUT_S)
        assert item is not None and (item[0].kind, item[0].source) == ("sim_stop", "sim")


def _answered(control: SimControl) -> bool:
    """Whether a take that did not wait has had its answer (granted or refused)."""
    return control.take(wait=False) or control.refusals > 0


def test_a_take_that_does_not_wait_is_answered_by_a_later_call(router: str) -> None:
    """``take(wait=False)`` (the adaptation's replans) never blocks on the sim: the request
    goes out in the background, and a later call takes up the grant or the refusal."""
    with (
        running(SimService(CONFIG), router),
        client_bus(router, service="skills") as skills,
        client_bus(router, service="adaptation") as adaptation,
        client_bus(router, service="watcher") as watcher,
    ):
        streaming = SimControl(adaptation)
        try:
            assert not streaming.take(wait=False)  # sent, not answered yet
            assert wait_until(lambda: streaming.take(wait=False), TIMEOUT_S)
            assert _status(watcher).control_holder == "adaptation"
            streaming.release()
            assert wait_until(lambda: _status(watcher).control_holder == "", TIMEOUT_S)
            assert SimControl(skills).take()  # another holder now: the next ask is refused
            assert not streaming.take(wait=False)
            assert wait_until(lambda: _answered(streaming), TIMEOUT_S)
            assert streaming.refusals == 1 and not streaming.take(wait=False)
            assert _status(watcher).control_holder == "skills"
        finally:
            streaming.close()


def test_a_refused_take_that_does_not_wait_asks_again_only_after_the_retry(
    router: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A streaming caller that was refused does not turn every command into a request."""
    monkeypatch.setattr(control, "_RETRY_REFUSED_S", 600.0)  # no test waits that long
    asked: list[m.ControlRequest] = []

    def answer(request: m.ControlRequest) -> m.SimStatus:  # a sim that "skills" commands
        asked.append(request)
        return m.SimStatus(
            sim_time_s=0.0, real_time_factor=1.0, mode="idle", commands_accepted=0,
            commands_rejected=0, targets_clipped=0, watchdog_brakes=0, control_holder="skills",
        )  # fmt: skip

    with (
        client_bus(router, service="sim") as sim,
        client_bus(router, service="adaptation") as adaptation,
    ):
        sim.serve(sim.keys.sim_status, answer)
        streaming = SimControl(adaptation)
        try:
            assert wait_until(lambda: _answered(streaming), TIMEOUT_S)
            assert streaming.refusals == 1
            for _ in range(20):  # within the retry: none of these asks
                assert not streaming.take(wait=False)
            assert len(asked) == 1
        finally:
            streaming.close()


def test_arbiter_lease_force_and_allowed_sources() -> None:
    arbiter = ControlArbiter(lease_s=2.0, allowed=("skills", "learner", "operator"))
    take = m.ControlRequest
    arbiter.request(take(holder="skills"), now_s=0.0, sim_time_s=0.0)
    assert arbiter.holder == "skills"
    arbiter.set_resting(False)
    arbiter.request(take(holder="learner"), now_s=5.0, sim_time_s=0.0)
    assert arbiter.holder == "skills"  # moving: the lease holds however old
    arbiter.set_resting(True)
    arbiter.request(take(holder="learner"), now_s=1.0, sim_time_s=0.0)
    assert arbiter.holder == "skills"  # at rest, but commanded within the lease
    arbiter.request(take(holder="learner"), now_s=2.5, sim_time_s=0.0)
    assert arbiter.holder == "learner"  # lease expired
    arbiter.request(take(holder="operator", force=True), now_s=2.6, sim_time_s=0.0)
    assert arbiter.holder == "operator"
    arbiter.request(take(holder="stranger", force=True), now_s=2.7, sim_time_s=0.0)
    assert arbiter.holder == "operator"  # not allowed to command at all
    assert not arbiter.check(m.SimStop(), "stranger", now_s=3.0).execute
    assert arbiter.check(m.SimStop(), "skills", now_s=3.0).execute
    assert not arbiter.check(_target(1, 0.0), "skills", now_s=3.0).execute
    assert [c.reason for c in arbiter.changes] == ["taken", "lease expired", "forced"]
