"""Fault injection against a real ``kobo up`` (supervisord): kill -9, SIGSTOP, learn-then-kill.

Used by ``tests/cli/test_faults.py`` (a short version in ``make test``) and
``benchmarks/faults.py`` (every service, with times and rates). Everything is observed from
outside, as an operator would: liveliness tokens, the services' streams and queryables,
supervisord's process ids, and the state files the services keep.

- :class:`Stack` starts ``kobo up`` in a directory of its own (state files land there) on a
  free endpoint, gives process ids, signals and restart counts.
- :class:`Watch` is a client of the stack's router that timestamps every token change.
- :func:`kill_and_recover` / :func:`pause_and_resume` inject one fault and measure the time
  until the token is gone, back, and data flows again (``probe``).
- :func:`learn_goal_then_kill` and :func:`teach_then_kill`: learning, a kill -9 at once,
  and what the restarted service holds.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from kobo.common import messages as m
from kobo.common.bus import Bus, BusConfig, BusError, Latest, open_session
from kobo.common.keys import EVENT, Keys
from kobo.common.net import free_endpoint
from kobo.services.learner.config import LearnerConfig
from kobo.services.learner.service import LearnerService
from kobo.services.learner.store import load_learner

__all__ = [
    "GoalDurability",
    "Recovery",
    "Stack",
    "TeachDurability",
    "Watch",
    "brake_time_when_adaptation_stalls",
    "kill_and_recover",
    "learn_goal_then_kill",
    "pause_and_resume",
    "probe_for",
    "start_plan",
    "stream_rate_hz",
    "teach_then_kill",
    "watching",
]

Probe = Callable[[float], bool]  # probe(timeout_s): True once the service's data flows


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


@dataclass
class Stack:
    """``kobo up --only ...`` in ``cwd`` (its state files live there) on a free endpoint."""

    cwd: Path
    services: tuple[str, ...]
    endpoint: str = field(default_factory=free_endpoint)
    extra: tuple[str, ...] = ()  # more `kobo up` flags (e.g. --inject pickplace)
    injectors: tuple[str, ...] = ()  # programs those flags add (e.g. inject-alice)

    @property
    def programs(self) -> tuple[str, ...]:
        """Every program but the router (all hold a token once up)."""
        return (*self.services, *self.injectors)

    @property
    def run_dir(self) -> Path:
        return self.cwd / "up"

    @property
    def config(self) -> Path:
        return self.run_dir / "supervisord.conf"

    def up(self, wait_s: float = 180.0) -> float:
        """Start the stack; seconds until every token was seen (RuntimeError if not)."""
        self.cwd.mkdir(parents=True, exist_ok=True)
        only = [arg for name in self.services for arg in ("--only", name)]
        command = [_bin("kobo"), "up", "--listen", self.endpoint, "--run-dir", str(self.run_dir)]
        command += ["--no-serve", "--wait-s", str(wait_s), *only, *self.extra]
        started = time.monotonic()
        result = subprocess.run(command, cwd=self.cwd, capture_output=True, text=True)
        if result.returncode != 0:
            self.down()
            raise RuntimeError(f"kobo up failed: {result.stdout[-800:]} {result.stderr[-800:]}")
        return time.monotonic() - started

    def down(self) -> None:
        subprocess.run(
            [_bin("kobo"), "down", "--run-dir", str(self.run_dir)],
            cwd=self.cwd,
            capture_output=True,
            check=False,
        )

    def _ctl(self, *args: str) -> str:
        result = subprocess.run(
            [_bin("supervisorctl"), "-c", str(self.config), *args],
            capture_output=True,
            text=True,
            check=False,
        )
        return result.stdout.strip()

    def pid(self, name: str) -> int:
        """The process id supervisord runs ``name`` as (0 while it is not running)."""
        text = self._ctl("pid", name)
        return int(text) if text.isdigit() else 0

    def signal(self, name: str, signum: int) -> int:
        """Send ``signum`` to ``name``'s process group (what a crash or a hang looks like)."""
        pid = self.pid(name)
        if pid <= 0:
            raise RuntimeError(f"{name} is not running")
        os.killpg(os.getpgid(pid), signum)
        return pid

    def ctl(self, *args: str) -> str:
        """Any supervisorctl command (``stop inject-alice``, ``status``)."""
        return self._ctl(*args)

    def spawns(self) -> dict[str, int]:
        """How often supervisord started each program (1 each without a restart)."""
        log = self.run_dir / "logs" / "supervisord.log"
        counts: dict[str, int] = {}
        for line in log.read_text(errors="replace").splitlines():
            if "spawned: '" in line:
                name = line.split("spawned: '", 1)[1].split("'", 1)[0]
                counts[name] = counts.get(name, 0) + 1
        return counts

    def rss_mb(self, name: str) -> float:
        """Resident memory of ``name``'s process [MB] (0 if it is not running)."""
        pid = self.pid(name)
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
        except OSError:
            pass
        return 0.0


class Watch:
    """Token changes of one cell, timestamped on ``time.monotonic``."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._cond = threading.Condition()
        self.alive: dict[str, bool] = {}
        self.changed_s: dict[str, float] = {}
        bus.watch_alive(self._on_change)

    def _on_change(self, name: str, alive: bool) -> None:
        with self._cond:
            self.alive[name] = alive
            self.changed_s[name] = time.monotonic()
            self._cond.notify_all()

    def wait(self, names: set[str], alive: bool, timeout_s: float) -> float | None:
        """Monotonic time at which every one of ``names`` had ``alive``; None on timeout."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not all(self.alive.get(n, False) == alive for n in names):
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                self._cond.wait(min(remaining, 0.05))
            return max(self.changed_s.get(n, 0.0) for n in names)


@contextmanager
def watching(stack: Stack, connect_timeout_s: float = 30.0) -> Iterator[Watch]:
    config = BusConfig(connect=(stack.endpoint,), connect_timeout_s=connect_timeout_s)
    with open_session(config) as session:
        bus = Bus(session, service="faults", keys=Keys())
        try:
            yield Watch(bus)
        finally:
            bus.close()


def _fresh(slot: Latest[Any], timeout_s: float) -> bool:
    """True once a message arrives that was sent after this call (older ones drained)."""
    slot.wait(0.0)
    return slot.wait(timeout_s) is not None


def _fresh_any(slots: Sequence[Latest[Any]], timeout_s: float) -> bool:
    """True once any slot receives a message sent after this call."""
    before = [slot.count for slot in slots]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if any(slot.count > seen for slot, seen in zip(slots, before, strict=True)):
            return True
        time.sleep(0.01)  # polling several slots; the figure's resolution, not a sync
    return False


def _answers(ask: Callable[[], object]) -> Probe:
    def probe(timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                ask()
                return True
            except BusError:
                continue
        return False

    return probe


def probe_for(name: str, bus: Bus) -> Probe:
    """A check that ``name``'s data flows: a fresh message, or an answered query."""
    keys = bus.keys
    if name == "sim":
        states = bus.latest(keys.sim_joint_state)
        return lambda timeout_s: _fresh(states, timeout_s)
    if name == "perception":
        beliefs = bus.latest(keys.belief("probe"))
        topic = keys.wrist("probe").with_delivery(EVENT)

        def perception(timeout_s: float) -> bool:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline:
                bus.publish(
                    topic,
                    m.WristPose(subject="probe", stamp_s=time.time(), position_m=(0.4, 0.0, 0.2)),
                )
                if beliefs.wait(0.2) is not None:
                    return True
            return False

        return perception
    if name == "learner":
        # The learner speaks when a step needs a person: a proposal or a feedback window,
        # re-announced every repeat_s while it is open, then its decision. Watching proposals
        # alone measured a whole feedback window (10 s) as an outage.
        outputs: list[Latest[Any]] = [
            bus.latest(keys.learner_proposal),
            bus.latest(keys.learner_feedback_window),
            bus.latest(keys.learner_decision),
        ]
        return lambda timeout_s: _fresh_any(outputs, timeout_s)
    if name == "adaptation":
        return _answers(lambda: bus.query(keys.adaptation_mode, m.AdaptationModeRequest()))
    if name == "skills":
        return _answers(lambda: bus.query(keys.skills_library, m.LibraryRequest()))
    return lambda _timeout_s: True  # bridge, teach: the token is what others can see


@dataclass(frozen=True)
class Recovery:
    service: str
    fault: str  # "kill -9" | "SIGSTOP"
    token_gone_s: float | None  # from the fault
    token_back_s: float | None  # from the fault (SIGSTOP: from SIGCONT)
    data_back_s: float | None  # from the fault (SIGSTOP: from SIGCONT)
    new_pid: bool

    @property
    def recovered(self) -> bool:
        return self.token_back_s is not None and self.data_back_s is not None


def kill_and_recover(
    stack: Stack, watch: Watch, name: str, probe: Probe, timeout_s: float = 60.0
) -> Recovery:
    """kill -9 ``name``; times until its token (every token, for the router) is gone and
    back, and until ``probe`` sees its data again."""
    names = set(stack.programs) if name == "router" else {name}
    old = stack.signal(name, signal.SIGKILL)
    t0 = time.monotonic()
    gone = watch.wait(names, False, 10.0)
    back = watch.wait(names, True, timeout_s)
    data = None
    if back is not None and probe(max(1.0, t0 + timeout_s - time.monotonic())):
        data = time.monotonic()
    return Recovery(
        name,
        "kill -9",
        None if gone is None else max(0.0, gone - t0),
        None if back is None else back - t0,
        None if data is None else data - t0,
        stack.pid(name) not in (0, old),
    )


def pause_and_resume(
    stack: Stack,
    watch: Watch,
    name: str,
    probe: Probe,
    pause_s: float = 5.0,
    timeout_s: float = 60.0,
    while_paused: Callable[[], None] | None = None,
) -> Recovery:
    """SIGSTOP ``name`` for ``pause_s`` (the fault itself, not a wait), then SIGCONT."""
    stack.signal(name, signal.SIGSTOP)
    t0 = time.monotonic()
    try:
        gone = watch.wait({name}, False, max(pause_s, 10.0))
        if while_paused is not None:
            while_paused()
        rest = pause_s - (time.monotonic() - t0)
        if rest > 0:
            time.sleep(rest)  # the length of the hang is what is being injected
    finally:
        stack.signal(name, signal.SIGCONT)
    t1 = time.monotonic()
    back = watch.wait({name}, True, timeout_s)
    data = time.monotonic() if back is not None and probe(timeout_s) else None
    return Recovery(
        name,
        "SIGSTOP",
        None if gone is None else gone - t0,
        None if back is None else back - t1,
        None if data is None else data - t1,
        False,
    )


def stream_rate_hz(bus: Bus, window_s: float = 2.0) -> dict[str, float]:
    """Messages per second on every data key of the cell over ``window_s``."""
    counts: dict[str, int] = {}
    lock = threading.Lock()

    def count(key: str, _payload: bytes) -> None:
        with lock:
            counts[key] = counts.get(key, 0) + 1

    bus.subscribe_raw(bus.keys.everything, count)
    time.sleep(window_s)  # a measurement window, not a synchronisation
    with lock:
        return {key: n / window_s for key, n in sorted(counts.items())}


def start_plan(watch: Watch, timeout_s: float = 30.0) -> None:
    """Hand adaptation a slow task-space plan near the arm, until the sim executes the
    trajectories adaptation streams for it (nothing else may command the sim meanwhile:
    hang the learner first)."""
    bus = watch.bus
    states = bus.latest(bus.keys.sim_joint_state)
    executed = bus.queue(bus.keys.sim_executed, maxsize=1000)
    state = states.wait(10.0)
    if state is None:
        raise RuntimeError("no joint state")
    start = np.array(state.ee_position_m)
    times = np.linspace(0.0, 6.0, 61)
    path = start + np.outer(np.sin(times / 6.0 * np.pi), [0.0, 0.1, 0.0])
    # Adaptation executes learned skills by name (issue 10) and refuses unnamed plans: the
    # refill motion F->E (3 s) is always in its library; the samples are only informative.
    plan = m.RobotTrajectory(
        source="faults",
        space="task",
        times_s=m.NDArray.of(times),
        positions=m.NDArray.of(path),
        stamp_s=time.time(),
        plan_id=7001,
        skill="F->E",
    )
    deadline = time.monotonic() + timeout_s
    streamed = 0
    bus.publish(bus.keys.adaptation_plan, plan)
    while time.monotonic() < deadline:
        item = executed.get(1.0)
        if item is None:
            bus.publish(
                bus.keys.adaptation_plan, msgspec.structs.replace(plan, stamp_s=time.time())
            )
            continue
        streamed += item[0].kind == "task_trajectory"
        if streamed >= 3:  # a stream, not a single command
            return
    raise RuntimeError("the sim never executed adaptation's stream")


def brake_time_when_adaptation_stalls(stack: Stack, watch: Watch) -> float | None:
    """SIGSTOP adaptation while the sim follows its stream: seconds until the sim's
    watchdog brakes (the learner hung meanwhile so that it commands nothing); None if it
    does not within 10 s. SIGCONT after."""
    bus = watch.bus
    hold_learner = "learner" in stack.services
    if hold_learner:
        stack.signal("learner", signal.SIGSTOP)
    try:
        start_plan(watch)
        before = bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=5.0)
        stack.signal("adaptation", signal.SIGSTOP)
        t0 = time.monotonic()
        try:
            while time.monotonic() - t0 < 10.0:
                try:
                    status = bus.query(bus.keys.sim_status, m.SimStatusRequest(), timeout_s=5.0)
                except BusError:  # a loaded machine: ask again
                    continue
                if status.watchdog_brakes > before.watchdog_brakes:
                    return time.monotonic() - t0
            return None
        finally:
            stack.signal("adaptation", signal.SIGCONT)
    finally:
        if hold_learner:
            stack.signal("learner", signal.SIGCONT)


# --- learning, then kill -9 at once ------------------------------------------------------------
@dataclass(frozen=True)
class GoalDurability:
    before: m.GoalModel  # the goal model announced right before the kill
    after: m.GoalModel | None  # the one the restarted service announced from its file

    @property
    def same(self) -> bool:
        if self.after is None or self.after.goal_ids != self.before.goal_ids:
            return False
        return bool(
            np.allclose(self.after.means_m.to_numpy(), self.before.means_m.to_numpy())
            and np.allclose(self.after.supports.to_numpy(), self.before.supports.to_numpy())
        )


def _rest_and_reach(t0_s: float, rate_hz: float = 150.0) -> list[tuple[float, np.ndarray]]:
    """A wrist resting 0.6 s at A, reaching B in 0.5 s, resting 0.6 s (two stops)."""
    a, b = np.array([0.45, 0.25, 0.05]), np.array([0.35, -0.25, 0.15])
    frames: list[tuple[float, np.ndarray]] = []
    dt = 1.0 / rate_hz
    for i in range(int(0.6 * rate_hz)):
        frames.append((t0_s + i * dt, a))
    t = frames[-1][0]
    for i in range(1, int(0.5 * rate_hz) + 1):
        s = i / (0.5 * rate_hz)
        frames.append((t + i * dt, a + (b - a) * (3 * s**2 - 2 * s**3)))
    t = frames[-1][0]
    for i in range(1, int(0.6 * rate_hz) + 1):
        frames.append((t + i * dt, b))
    return frames


def learn_goal_then_kill(
    stack: Stack, watch: Watch, subject: str = "durable", timeout_s: float = 60.0
) -> GoalDurability:
    """Feed ``subject``'s wrist until perception announces a goal, kill -9 perception at
    once, and take the goal model the restarted perception announces from its file."""
    bus = watch.bus
    models = bus.queue(bus.keys.goals(subject), maxsize=1000)
    beliefs = bus.latest(bus.keys.belief(subject))
    topic = bus.keys.wrist(subject).with_delivery(EVENT)
    before: m.GoalModel | None = None
    started, base_s = time.monotonic(), time.time()
    while before is None:
        if time.monotonic() - started > timeout_s:
            raise RuntimeError("perception learned no goal")
        for stamp, x in _rest_and_reach(base_s):
            position = (float(x[0]), float(x[1]), float(x[2]))
            bus.publish(topic, m.WristPose(subject=subject, stamp_s=stamp, position_m=position))
            while (got := beliefs.wait(5.0)) is not None and got.stamp_s < stamp:
                pass  # paced by perception: newest-wins must not drop the stops
            item = models.get(0.0)
            if item is not None and len(item[0].goal_ids) > 0:
                before = item[0]
                break
        base_s += 3.0
    stack.signal("perception", signal.SIGKILL)  # right after the announcement
    while models.get(0.0) is not None:
        pass  # announcements that were in flight
    watch.wait({"perception"}, False, 10.0)
    watch.wait({"perception"}, True, timeout_s)
    item = models.get(timeout_s)
    return GoalDurability(before, None if item is None else item[0])


@dataclass(frozen=True)
class TeachDurability:
    advice_before_input: float  # A(s, a_h) before the suggestion
    advice_after_learning: float  # the same entry in the file right after learning
    tables_match: bool  # the restarted learner proposes with exactly the saved Q and A


def teach_then_kill(stack: Stack, watch: Watch, timeout_s: float = 90.0) -> TeachDurability:
    """Suggest an action, give feedback, and kill -9 the learner the moment it proposes the
    next step (it has learned); the restarted learner must propose with those tables."""
    bus = watch.bus
    proposals = bus.queue(bus.keys.learner_proposal, maxsize=1000)
    windows = bus.queue(bus.keys.learner_feedback_window, maxsize=1000)

    def next_proposal(after: tuple[int, int] | None) -> m.RLProposal:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            item = proposals.get(1.0)
            if item is None or item[0].phase != "advice":
                continue
            p = item[0]
            if after is None or (p.episode, p.step) != after:
                return p
        raise RuntimeError("the learner proposed nothing")

    first = next_proposal(None)
    action = first.available_actions[0]
    bus.publish(
        bus.keys.learner_input,
        m.TeacherInput(kind="suggest", episode=first.episode, step=first.step, action=action),
    )
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:  # the feedback window of this step: +1
        item = windows.get(1.0)
        if item is not None and item[0].open and item[0].step == first.step:
            bus.publish(
                bus.keys.learner_input,
                m.TeacherInput(
                    kind="feedback", episode=item[0].episode, step=item[0].step, feedback=1
                ),
            )
            break
    following = next_proposal((first.episode, first.step))
    stack.signal("learner", signal.SIGKILL)  # it has learned: it proposes the next step
    # wherever `kobo up` keeps state (the working directory, or its run dir)
    found = sorted(stack.cwd.rglob("kitchen.npz"))
    if not found:
        raise RuntimeError(f"no learner state below {stack.cwd}")
    path = found[0]
    saved = path.read_bytes()
    watch.wait({"learner"}, False, 10.0)
    watch.wait({"learner"}, True, timeout_s)
    while proposals.get(0.0) is not None:
        pass
    resumed = next_proposal(None)
    # the tables of the file taken right after the kill, as the restarted learner sees them
    copy = stack.cwd / "saved.npz"
    copy.write_bytes(saved)
    config = LearnerService(LearnerConfig(headless=True, state_path="")).mint_config
    tables = load_learner(copy, "kitchen", config)
    if tables is None:
        raise RuntimeError(f"{path} vanished")
    q = tuple(float(x) for x in tables.q[0, resumed.state])
    advice = tuple(float(x) for x in tables.advice[0, resumed.state])
    assert following.step != first.step or following.episode != first.episode
    return TeachDurability(
        advice_before_input=float(first.advice_values[action]),
        advice_after_learning=float(tables.advice[0, first.state, action]),
        tables_match=q == resumed.q_values and advice == resumed.advice_values,
    )
