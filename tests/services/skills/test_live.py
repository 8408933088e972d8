"""Live re-conditioning and "show me", with a real router, the real skills service and the sim.

Motions are streamed in real time (the sim moves in real time); assertions wait on events.
"""

from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.control import SimControl
from kobo.common.formats import Demonstration
from kobo.common.keys import EVENT
from kobo.common.panda.limits import PANDA_LIMITS
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.services.sim.config import SimConfig
from kobo.services.sim.service import SimService
from kobo.services.skills.config import SkillsConfig
from kobo.services.skills.library import SkillLibrary
from kobo.services.skills.normalize import Workspace
from kobo.services.skills.record import record_demonstration

from .synth import GOALS_M, calibration, make_demo

LABELS = sorted(GOALS_M)[:3]
RATE_HZ = 60.0


def _library(path: Path) -> None:
    rng = np.random.default_rng(20)
    lib = SkillLibrary()
    lib.set_workspace("s1", Workspace.from_recording(calibration()))
    demos = [make_demo(label, rng, noise_m=0.003) for label in LABELS for _ in range(8)]
    for i in rng.permutation(len(demos)):
        lib.learn(demos[int(i)])
    lib.save(path)


@contextmanager
def _stack(router: str, tmp_path: Path, **skills: object) -> Iterator[Bus]:
    lib = tmp_path / "lib.kobo"
    if not lib.exists():
        _library(lib)
    cfg = SkillsConfig(
        library_path=str(lib),
        demo_log_path=str(tmp_path / "demos.log"),
        default_workspace_lower_m=tuple(float(x) for x in calibration().min(axis=0)),
        default_workspace_upper_m=tuple(
            float(x) for x in Workspace.from_recording(calibration()).upper
        ),
        **skills,  # type: ignore[arg-type]
    )
    with (
        running(SimService(SimConfig()), router),
        running(SkillsService(cfg), router),
        client_bus(router) as bus,
    ):
        assert wait_for_subscriber(bus, bus.keys.wrist("s1"))
        yield bus


def _stream(
    bus: Bus, subject: str, path: np.ndarray, t0: float, guide: np.ndarray | None = None
) -> None:
    """Publish ``path`` (T, 3) at RATE_HZ in real time (and the guide's, sample by sample)."""
    start = time.monotonic()
    for i, p in enumerate(path):
        delay = start + i / RATE_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)  # pacing a real-time stream, not synchronising
        stamp = t0 + i / RATE_HZ
        bus.publish(
            bus.keys.wrist(subject).with_delivery(EVENT),
            m.WristPose(
                subject=subject,
                stamp_s=stamp,
                position_m=(float(p[0]), float(p[1]), float(p[2])),
                seq=i,
            ),
        )
        if guide is not None:
            g = guide[i]
            bus.publish(
                bus.keys.wrist("bob").with_delivery(EVENT),
                m.WristPose(
                    subject="bob",
                    stamp_s=stamp,
                    position_m=(float(g[0]), float(g[1]), float(g[2])),
                    seq=i,
                ),
            )


def _vec(p: np.ndarray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


def _with_rests(demo: Demonstration, before: int = 20, after: int = 40) -> np.ndarray:
    h = demo.human
    return np.concatenate([np.repeat(h[:1], before, axis=0), h, np.repeat(h[-1:], after, axis=0)])


def _timed_rmse(traj: m.RobotTrajectory, demo: Demonstration) -> float:
    t, q = traj.times_s.to_numpy(), traj.positions.to_numpy()
    rel = demo.times_s - demo.times_s[0]
    pred = np.stack([np.interp(rel, t, q[:, j]) for j in range(q.shape[1])], axis=1)
    assert demo.robot is not None
    return float(np.sqrt(np.mean((pred - demo.robot) ** 2)))


from kobo.services.skills.service import SkillsService  # noqa: E402


def test_the_response_is_reconditioned_as_the_motion_unfolds(router: str, tmp_path: Path) -> None:
    rng = np.random.default_rng(21)
    motion = make_demo("bowl", rng, noise_m=0.003, goal_offset_m=(0.05, -0.04, 0.04))
    with _stack(router, tmp_path) as bus:
        plans: list[m.RobotTrajectory] = []
        bus.subscribe(bus.keys.robot_trajectory, lambda msg, _k: plans.append(msg))
        commands: list[m.JointTrajectory] = []
        bus.subscribe(
            bus.keys.sim_command,
            lambda msg, _k: commands.append(msg) if isinstance(msg, m.JointTrajectory) else None,
        )
        states = bus.queue(bus.keys.sim_joint_state, maxsize=100_000)
        done = threading.Event()
        finals: list[m.SkillActivation] = []

        def on_activation(a: m.SkillActivation, _k: str) -> None:
            if a.state == "done":
                finals.append(a)
                done.set()

        bus.subscribe(bus.keys.activation("s1"), on_activation)
        _stream(bus, "s1", _with_rests(motion), 100.0)
        assert done.wait(10.0)
        assert wait_until(lambda: len(commands) == len(plans), timeout_s=5.0)
        seen = []
        while (item := states.get(0.0)) is not None:
            seen.append(item[0])
    assert plans, "no robot response"
    assert finals[-1].phase == 1.0  # the end decision sees the whole motion
    plan = [p for p in plans if p.plan_id == plans[-1].plan_id]
    assert [p.revision for p in plan] == list(range(len(plan)))
    assert len(plan) >= 3, f"only {len(plan)} revisions"
    assert [(c.plan_id, c.revision) for c in commands] == [(p.plan_id, p.revision) for p in plans]
    assert motion.robot is not None
    goal_err = [float(np.abs(p.positions.to_numpy()[-1] - motion.robot[-1]).max()) for p in plan]
    rmse = [_timed_rmse(p, motion) for p in plan]
    print(
        f"revisions {len(plan)}: goal error (max joint) {np.round(goal_err, 4)} rad, "
        f"timed RMSE {np.round(rmse, 4)} rad, durations "
        f"{[round(float(p.times_s.to_numpy()[-1]), 3) for p in plan]} s "
        f"(true {motion.times_s[-1]:.3f})"
    )
    assert goal_err[-1] < goal_err[0] and rmse[-1] < rmse[0]
    # The sim's reference stays continuous across revisions: bounded jerk (so continuous
    # acceleration, velocity and position) and the joints never faster than their limit.
    assert len(seen) > 100
    lim = PANDA_LIMITS
    for a, b in itertools.pairwise(seen):
        dt = b.sim_time_s - a.sim_time_s
        assert dt > 0
        da = np.abs(np.subtract(b.acceleration_rad_s2, a.acceleration_rad_s2))
        assert np.all(da <= np.asarray(lim.jerk_max_rad_s3) * dt + 1e-6)
        dq = np.abs(np.subtract(b.position_rad, a.position_rad))
        assert np.all(dq <= 1.05 * np.asarray(lim.velocity_max_rad_s) * dt + 1e-4)


def test_show_me_then_recognise_and_answer_with_the_taught_motion(
    router: str, tmp_path: Path
) -> None:
    t = np.linspace(0.0, 1.5, int(1.5 * RATE_HZ))
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
    # A motion no skill explains (backwards and down), and the guide's hand on the robot.
    alice = np.array([0.1, 0.0, 0.0]) + np.outer(s, [-0.35, -0.3, -0.2])
    bob = np.array([0.45, -0.1, 0.45]) + np.outer(s, [0.0, 0.3, -0.15])
    rest = 25
    alice_path = np.concatenate(
        [np.repeat(alice[:1], rest, 0), alice, np.repeat(alice[-1:], 40, 0)]
    )
    bob_path = np.concatenate([np.repeat(bob[:1], rest, 0), bob, np.repeat(bob[-1:], 40, 0)])
    with _stack(router, tmp_path) as bus:
        requests: list[m.DemonstrationRequest] = []
        bus.subscribe(bus.keys.demo_request("s1"), lambda r, _k: requests.append(r))
        before = bus.query(bus.keys.skills_library, m.LibraryRequest(), timeout_s=10.0)
        _stream(bus, "s1", alice_path, 10.0)
        assert wait_until(lambda: bool(requests), timeout_s=5.0)
        assert requests[0].motion_end_s > requests[0].motion_start_s >= 10.0

        # Bring the arm to where the guide starts, then teach.
        control = SimControl(bus)
        joints = bus.latest(bus.keys.sim_joint_state)

        def at_guide_start() -> bool:
            s = joints.get()
            return s is not None and bool(
                np.linalg.norm(np.subtract(s.ee_position_m, bob[0])) < 0.01
            )

        # Asked again while not there: on a loaded machine the skills service may still hold
        # or retake control for its last answer, and a target sent meanwhile is refused.
        for attempt in range(1, 11):
            assert control.take(force=True)
            target = m.TaskTarget(position_m=_vec(bob[0]), command_id=attempt)
            bus.publish(bus.keys.sim_command, target)
            if wait_until(at_guide_start, timeout_s=5.0):
                break
        assert at_guide_start()
        result: list[object] = []
        recorder = threading.Thread(
            target=lambda: result.append(
                record_demonstration(bus, "s1", "bob", label="backwards", timeout_s=20.0)
            )
        )
        recorder.start()
        time.sleep(0.3)  # let the recorder's subscriptions form before streaming
        _stream(bus, "s1", alice_path, 20.0, guide=bob_path)
        recorder.join(20.0)
        assert result, "record_demonstration did not finish"
        taught = result[0]
        after = bus.query(bus.keys.skills_library, m.LibraryRequest(), timeout_s=10.0)
        assert after.components == before.components + 1

        # Again: recognised, and the robot moves along the taught path.
        bus.publish(bus.keys.sim_command, m.TaskTarget(position_m=_vec(bob[0]), command_id=2))
        assert wait_until(
            lambda: (
                (s := joints.get()) is not None
                and np.linalg.norm(np.subtract(s.ee_position_m, bob[0])) < 0.01
            ),
            timeout_s=10.0,
        )
        activations: list[m.SkillActivation] = []
        bus.subscribe(bus.keys.activation("s1"), lambda a, _k: activations.append(a))
        responses: list[m.JointTrajectory] = []
        bus.subscribe(
            bus.keys.sim_command,
            lambda c, _k: responses.append(c) if isinstance(c, m.JointTrajectory) else None,
        )
        states = bus.queue(bus.keys.sim_joint_state, maxsize=100_000)
        asked = len(requests)  # the first motion, and the one shown while recording
        _stream(bus, "s1", alice_path, 30.0)
        assert wait_until(lambda: any(a.state == "done" for a in activations), timeout_s=5.0)

        def response_finished() -> bool:
            # the robot finishes its response after the hand has stopped: the sim holds
            # (idle) under the id of the last revision it was sent
            s = joints.get()
            return (
                bool(responses)
                and s is not None
                and s.mode == "idle"
                and (s.command_id == responses[-1].command_id)
            )

        assert wait_until(response_finished, timeout_s=15.0)
        ee = []
        while (item := states.get(0.0)) is not None:
            ee.append(item[0].ee_position_m)
    recognised = [a.skill_id for a in activations if a.state == "skill"]
    assert recognised and recognised[-1] >= before.components  # the new component
    assert len(requests) == asked  # the taught motion is no longer unknown
    path = np.array(ee)
    # End-effector error: distance from each point of the guide's path to the robot's path.
    err = np.array([np.min(np.linalg.norm(path - p, axis=1)) for p in bob])
    print(
        f"taught {taught}; end-effector error vs the guide's path: "
        f"mean {err.mean():.4f} m, max {err.max():.4f} m"
    )
    assert err.mean() < 0.04 and err.max() < 0.1
