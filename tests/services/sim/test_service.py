"""The sim service over a real in-process zenoh router (no mocked middleware)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future
from contextlib import contextmanager

import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.bus import Bus, BusError, MessageQueue
from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.services.sim.config import SimConfig
from kobo.services.sim.service import SimService

TRACKING_TOLERANCE = 1.02  # measured q̇ may exceed the reference's by the tracking error
TIMEOUT_S = 10.0


@contextmanager
def sim_and_client(router: str) -> Iterator[tuple[SimService, Bus]]:
    with running(SimService(SimConfig()), router) as service, client_bus(router) as bus:
        assert wait_for_subscriber(bus, bus.keys.sim_command)
        yield service, bus


def _collect_until(
    states: MessageQueue[m.JointState], done: Callable[[m.JointState], bool]
) -> list[m.JointState]:
    """Joint states received until ``done`` holds for one (fails on timeout)."""
    seen: list[m.JointState] = []
    while True:
        item = states.get(TIMEOUT_S)
        assert item is not None, f"no joint state within {TIMEOUT_S} s (last: {seen[-1:]})"
        seen.append(item[0])
        if done(item[0]):
            return seen


def _status(bus: Bus) -> m.SimStatus:
    return bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=10.0)


def test_sim_reaches_a_joint_target_within_the_panda_limits(router: str) -> None:
    target = (1.4, -0.2, -0.6, -1.6, 0.8, 2.2, 0.0)
    with sim_and_client(router) as (_, bus):
        states = bus.queue(bus.keys.sim_joint_state, maxsize=100_000)
        executed = bus.queue(bus.keys.sim_executed)
        bus.publish(bus.keys.sim_command, m.JointTarget(position_rad=target, command_id=11))
        reply = executed.get(TIMEOUT_S)
        assert reply is not None
        assert reply[0].command_id == 11 and reply[0].kind == "joint_target"
        assert not reply[0].clipped
        seen = _collect_until(
            states,
            lambda s: (
                s.command_id == 11
                and s.mode == "idle"
                and np.abs(np.subtract(s.position_rad, target)).max() < 1e-3
            ),
        )
    moving = [s for s in seen if s.command_id == 11]
    velocity = np.array([s.velocity_rad_s for s in moving])
    acceleration = np.array([s.acceleration_rad_s2 for s in moving])
    assert len(moving) > 20  # the motion was observed, not just its end
    assert np.all(np.abs(velocity).max(axis=0) <= PANDA_LIMITS.v_max * TRACKING_TOLERANCE)
    assert np.all(np.abs(acceleration) <= PANDA_LIMITS.a_max * (1 + 1e-9))
    assert np.abs(velocity).max() > 1.0  # it really moved fast
    sim_times = np.array([s.sim_time_s for s in seen])
    assert np.all(np.diff(sim_times) > 0)  # one state per tick, on sim time


def test_watchdog_brakes_when_a_streamed_trajectory_goes_stale(router: str) -> None:
    t = np.linspace(0.0, 3.0, 31)
    path = np.array(HOME_RAD) + np.outer(t, [0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    command = m.JointTrajectory(
        times_s=m.NDArray.of(t),
        positions_rad=m.NDArray.of(path),
        stale_after_s=0.25,
        command_id=21,
    )
    with sim_and_client(router) as (_, bus):
        states = bus.queue(bus.keys.sim_joint_state, maxsize=100_000)
        bus.publish(bus.keys.sim_command, command)  # ... and nothing after it
        seen = _collect_until(states, lambda s: s.command_id == 21 and s.mode == "braking")
        seen += _collect_until(states, lambda s: s.mode == "idle")
        status = _status(bus)
    assert status.watchdog_brakes == 1
    ours = [s for s in seen if s.command_id == 21]
    assert max(s.velocity_rad_s[0] for s in ours) > 0.4  # it was following the trajectory
    assert abs(ours[-1].velocity_rad_s[0]) < 1e-2  # and came to rest
    assert ours[-1].position_rad[0] < 1.0  # long before the trajectory's end (1.8 rad)
    braking = np.array([s.acceleration_rad_s2 for s in ours if s.mode == "braking"])
    assert np.all(np.abs(braking) <= PANDA_LIMITS.a_max * (1 + 1e-9))


def test_garbage_and_wrong_types_are_counted_while_joint_states_keep_flowing(
    router: str,
) -> None:
    with sim_and_client(router) as (service, bus):
        latest = bus.latest(bus.keys.sim_joint_state)
        assert latest.wait(TIMEOUT_S) is not None
        bus.publish_raw(bus.keys.sim_command, b"\xc1 not messagepack at all")
        bus.publish(
            bus.keys.sim_command, m.WristPose(subject="a", stamp_s=0.0, position_m=(0, 0, 0))
        )
        bus.publish(bus.keys.sim_command, m.SimReset())  # a real message, but not a command
        assert wait_until(lambda: _status(bus).commands_malformed == 3, timeout_s=TIMEOUT_S)
        before = latest.wait(TIMEOUT_S)
        after = latest.wait(TIMEOUT_S)
        assert before is not None and after is not None and after.sim_time_s > before.sim_time_s
        # and valid commands still work
        executed = bus.queue(bus.keys.sim_executed)
        bus.publish(bus.keys.sim_command, m.SimStop(command_id=31))
        reply = executed.get(TIMEOUT_S)
        assert reply is not None and reply[0].command_id == 31
        status = _status(bus)
    assert status.commands_accepted == 1 and status.commands_rejected == 0
    assert service.sim.counters.commands_accepted == 1


def test_out_of_limit_target_is_clipped_reported_and_never_reaches_the_physics(
    router: str,
) -> None:
    target = list(HOME_RAD)
    target[5] = 4.5  # joint 6 max is 3.7525
    with sim_and_client(router) as (_, bus):
        states = bus.queue(bus.keys.sim_joint_state, maxsize=100_000)
        executed = bus.queue(bus.keys.sim_executed)
        bus.publish(bus.keys.sim_command, m.JointTarget(position_rad=tuple(target), command_id=41))
        reply = executed.get(TIMEOUT_S)
        assert reply is not None
        assert reply[0].clipped and "joints 6" in reply[0].detail
        seen = _collect_until(states, lambda s: s.command_id == 41 and s.mode == "idle")
        status = _status(bus)
    assert status.targets_clipped == 1
    q6 = np.array([s.position_rad[5] for s in seen])
    assert q6.max() <= PANDA_LIMITS.q_max[5] + 1e-3
    assert q6[-1] == pytest.approx(PANDA_LIMITS.q_max[5], abs=1e-3)


def test_status_and_reset_queries(router: str) -> None:
    with sim_and_client(router) as (_, bus):
        executed = bus.queue(bus.keys.sim_executed)
        bus.publish(bus.keys.sim_command, m.JointTarget(position_rad=(0.5, *HOME_RAD[1:])))
        assert executed.get(TIMEOUT_S) is not None
        status = bus.query(bus.keys.sim_status, m.SimReset(), timeout_s=10.0)
        assert status.mode == "idle"
        np.testing.assert_allclose(status.position_rad, HOME_RAD)
        assert status.commands_accepted == 1
        assert _status(bus).sim_time_s >= status.sim_time_s


def test_reset_to_a_malformed_position_gets_an_error_reply_and_the_sim_carries_on(
    router: str,
) -> None:
    with sim_and_client(router) as (_, bus):
        with pytest.raises(BusError, match="7 finite numbers"):
            bus.query(bus.keys.sim_status, m.SimReset(position_rad=(0.0,) * 3))
        assert _status(bus).mode == "idle"


def test_a_stall_is_caught_up_with_capped_steps_and_the_excess_dropped(router: str) -> None:
    offset = [0.0]

    def clock() -> float:  # wall clock that can jump, as after a VM stall
        return time.monotonic() + offset[0]

    config = SimConfig(max_lag_s=0.05, max_catchup_steps_per_tick=10)
    service = SimService(config, clock=clock)
    with running(service, router), client_bus(router) as bus:
        latest = bus.latest(bus.keys.sim_joint_state)
        assert latest.wait(TIMEOUT_S) is not None
        dropped_before = _status(bus).sim_time_dropped_s  # real stalls of this VM count too
        offset[0] = 0.145  # the loop wakes up 145 ms later than it expected
        # 145 ms behind with 50 ms allowed: ~95 ms are given up, the rest caught up
        assert wait_until(
            lambda: _status(bus).sim_time_dropped_s >= dropped_before + 0.09, timeout_s=TIMEOUT_S
        )
        # Never more than the jump itself plus what real stalls of a loaded VM add meanwhile.
        assert _status(bus).sim_time_dropped_s < dropped_before + 0.145 + 0.5
        assert service.pacer.capped_ticks >= 1
        before = latest.wait(TIMEOUT_S)
        after = latest.wait(TIMEOUT_S)
        assert before is not None and after is not None and after.sim_time_s > before.sim_time_s


def test_a_reset_drops_the_command_that_was_waiting_before_it() -> None:
    service = SimService(SimConfig())
    service._commands.put(m.JointTarget(position_rad=(0.5,) * 7))
    done: Future[m.SimStatus] = Future()
    service._resets.put((m.SimReset(), done))
    service._take_resets()  # what the physics loop does first on each tick
    assert done.result(timeout=1.0).mode == "idle"
    assert service._commands.take() == (None, None)
