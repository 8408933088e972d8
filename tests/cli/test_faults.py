"""Faults against a real `kobo up` (supervisord): kill -9, SIGSTOP, kill right after learning.

One stack (router, sim, perception, adaptation, learner) serves every case, in order; the
full set (every service, times and stream rates) is ``benchmarks/faults.py``. Nothing here
is timed: each case waits on tokens, messages and replies, with generous timeouts.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator

import numpy as np
import pytest

from kobo.bench.faults import (
    Stack,
    Watch,
    kill_and_recover,
    learn_goal_then_kill,
    pause_and_resume,
    probe_for,
    teach_then_kill,
    watching,
)
from kobo.common import messages as m

SERVICES = ("sim", "perception", "adaptation", "learner")
pytestmark = pytest.mark.timeout(600)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    stack = Stack(tmp_path_factory.mktemp("faults"), SERVICES)
    stack.up()
    try:
        yield stack
    finally:
        stack.down()


@pytest.fixture(scope="module")
def watch(stack: Stack) -> Iterator[Watch]:
    with watching(stack) as watch:
        assert watch.wait(set(SERVICES), True, 30.0) is not None
        yield watch


def test_kill_9_of_the_router_every_service_comes_back_and_data_flows(
    stack: Stack, watch: Watch
) -> None:
    sim = probe_for("sim", watch.bus)
    assert sim(10.0)
    recovery = kill_and_recover(stack, watch, "router", sim, timeout_s=120.0)
    assert recovery.new_pid and recovery.token_gone_s is not None
    assert recovery.recovered, recovery
    for name in ("perception", "adaptation", "learner"):
        assert probe_for(name, watch.bus)(30.0), name
    assert stack.spawns().get("sim") == 1  # reconnected by itself, not restarted


def test_kill_9_of_the_sim_it_comes_back_and_streams_again(stack: Stack, watch: Watch) -> None:
    recovery = kill_and_recover(stack, watch, "sim", probe_for("sim", watch.bus), 120.0)
    assert recovery.new_pid and recovery.recovered, recovery


def test_kill_9_right_after_perception_learned_a_goal_keeps_it(stack: Stack, watch: Watch) -> None:
    durability = learn_goal_then_kill(stack, watch, timeout_s=120.0)
    assert durability.after is not None, "the restarted perception announced no goals"
    assert durability.same, (durability.before, durability.after)
    assert probe_for("perception", watch.bus)(30.0)


def test_kill_9_right_after_the_learner_learned_from_a_teacher_keeps_q_and_a(
    stack: Stack, watch: Watch
) -> None:
    durability = teach_then_kill(stack, watch, timeout_s=120.0)
    assert durability.advice_after_learning > durability.advice_before_input  # it learned
    assert durability.tables_match  # and the restarted learner proposes with those tables


def _start_a_plan(watch: Watch) -> None:
    """Hand adaptation a slow task-space plan near the arm, until the sim follows it."""
    bus = watch.bus
    states = bus.latest(bus.keys.sim_joint_state)
    state = states.wait(10.0)
    assert state is not None
    start = np.array(state.ee_position_m)
    times = np.linspace(0.0, 6.0, 61)
    path = start + np.outer(np.sin(times / 6.0 * np.pi), [0.0, 0.1, 0.0])
    plan = m.RobotTrajectory(
        source="faults",
        space="task",
        times_s=m.NDArray.of(times),
        positions=m.NDArray.of(path),
        stamp_s=time.time(),
        plan_id=7001,
    )
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        bus.publish(bus.keys.adaptation_plan, plan)
        got = states.wait(1.0)
        if got is not None and got.mode == "task":
            return
    raise AssertionError("the sim never followed adaptation's plan")


def test_sigstop_tokens_go_within_the_lease_the_sim_brakes_and_all_recover(
    stack: Stack, watch: Watch
) -> None:
    bus = watch.bus
    # the learner would command the sim too: hang it first (a SIGSTOP case of its own)
    stack.signal("learner", signal.SIGSTOP)
    try:
        assert watch.wait({"learner"}, False, 15.0) is not None  # lease 2 s (+ load)
        _start_a_plan(watch)
        before = bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=5.0)
        brakes: list[int] = []

        def sim_brakes() -> None:
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline:
                status = bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=5.0)
                if status.watchdog_brakes > before.watchdog_brakes:
                    brakes.append(status.watchdog_brakes - before.watchdog_brakes)
                    return

        recovery = pause_and_resume(
            stack,
            watch,
            "adaptation",
            probe_for("adaptation", bus),
            pause_s=5.0,
            while_paused=sim_brakes,
        )
    finally:
        stack.signal("learner", signal.SIGCONT)
    assert recovery.token_gone_s is not None and recovery.recovered, recovery
    assert brakes and brakes[0] >= 1  # the stream went stale: the sim braked by itself
    assert watch.wait({"learner"}, True, 30.0) is not None
    assert probe_for("learner", bus)(30.0)
    assert stack.spawns().get("adaptation") == 1  # a hang is not a crash: no restart
