"""Faults against a real `kobo up` (supervisord): kill -9, SIGSTOP, kill right after learning.

One stack (router, sim, perception, adaptation, learner) serves every case, in order; the
full set (every service, times and stream rates) is ``benchmarks/faults.py``. Nothing here
is timed: each case waits on tokens, messages and replies, with generous timeouts.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator

import pytest

from kobo.bench.faults import (
    Stack,
    Watch,
    kill_and_recover,
    learn_goal_then_kill,
    pause_and_resume,
    probe_for,
    start_plan,
    teach_then_kill,
    watching,
)
from kobo.common import messages as m
from kobo.common.bus import BusError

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


def test_sigstop_tokens_go_within_the_lease_the_sim_brakes_and_all_recover(
    stack: Stack, watch: Watch
) -> None:
    bus = watch.bus
    # the learner would command the sim too: hang it first (a SIGSTOP case of its own)
    stack.signal("learner", signal.SIGSTOP)
    try:
        assert watch.wait({"learner"}, False, 15.0) is not None  # lease 2 s (+ load)
        start_plan(watch)
        before = bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=5.0)
        brakes: list[int] = []

        def sim_brakes() -> None:
            deadline = time.monotonic() + 15.0
            while time.monotonic() < deadline:
                try:
                    status = bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=5.0)
                except BusError:  # a loaded machine: ask again
                    continue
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
