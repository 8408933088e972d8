from __future__ import annotations

import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.panda.limits import HOME_RAD, PANDA_LIMITS
from kobo.services.sim.motion import ReferenceGenerationError
from kobo.services.sim.robot import InvalidCommandError, PandaSim

# The physics tracks the jerk-limited reference through a PD law: measured velocities may
# exceed the reference's (which is within the limits by construction) by the tracking error.
TRACKING_TOLERANCE = 1.02
FAR = (2.5, 0.8, -2.0, -0.5, 2.0, 3.0, -2.0)


@pytest.fixture
def sim() -> PandaSim:
    return PandaSim()


def _mode(sim: PandaSim) -> str:
    return sim.mode  # a call, so that mypy does not narrow the property across steps


def _run(sim: PandaSim, seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step and record measured q, q̇ and the reference q̈, shapes (N, 7)."""
    q, qd, qdd_r = [], [], []
    for _ in range(round(seconds / sim.dt_s)):
        sim.step()
        q.append(sim.position())
        qd.append(sim.velocity())
        qdd_r.append(sim.reference.acceleration.copy())
    return np.array(q), np.array(qd), np.array(qdd_r)


def test_joint_target_is_reached_within_velocity_and_acceleration_limits(sim: PandaSim) -> None:
    done = sim.command(m.JointTarget(position_rad=FAR, command_id=7))
    assert done == m.ExecutedCommand(
        command_id=7, kind="joint_target", clipped=False, detail="", sim_time_s=0.0
    )
    assert _mode(sim) == "joint"
    _, qd, qdd_r = _run(sim, 3.0)
    np.testing.assert_allclose(sim.position(), FAR, atol=1e-3)
    assert _mode(sim) == "idle" and sim.command_id == 7
    peak = np.abs(qd).max(axis=0)
    assert np.all(peak <= PANDA_LIMITS.v_max * TRACKING_TOLERANCE)
    assert peak[0] >= 0.95 * PANDA_LIMITS.v_max[0]  # the move does use the velocity limit
    assert np.all(np.abs(qdd_r) <= PANDA_LIMITS.a_max * (1 + 1e-9))


def test_out_of_limit_target_is_clipped_and_never_reaches_the_physics(sim: PandaSim) -> None:
    target = list(HOME_RAD)
    target[3] = 0.5  # joint 4 must stay <= -0.0698
    target[1] = -3.0  # joint 2 must stay >= -1.7628
    done = sim.command(m.JointTarget(position_rad=tuple(target), command_id=3))
    assert done.clipped and "joints 2,4" in done.detail
    assert sim.counters.targets_clipped == 1
    q, _, _ = _run(sim, 2.0)
    assert np.all(q[:, 3] <= PANDA_LIMITS.q_max[3] + 1e-3)
    assert np.all(q[:, 1] >= PANDA_LIMITS.q_min[1] - 1e-3)
    assert sim.position()[3] == pytest.approx(PANDA_LIMITS.q_max[3], abs=1e-3)
    assert sim.counters.reference_clips == 0


def test_joint_trajectory_is_followed(sim: PandaSim) -> None:
    t = np.linspace(0.0, 2.0, 41)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)  # starts and ends at rest
    path = np.array(HOME_RAD) + np.outer(s, np.array([0.6, 0.3, -0.4, 0.5, 0.3, -0.2, 0.8]))
    sim.command(m.JointTrajectory(times_s=m.NDArray.of(t), positions_rad=m.NDArray.of(path)))
    errors = []
    for k in range(1, 2000):
        sim.step()
        expected = np.array([np.interp(k * sim.dt_s, t, path[:, j]) for j in range(7)])
        errors.append(np.abs(sim.position() - expected).max())
    assert max(errors) < 5e-3
    sim.advance(0.5)
    np.testing.assert_allclose(sim.position(), path[-1], atol=1e-3)
    assert _mode(sim) == "idle"


def test_task_target_moves_the_end_effector_there(sim: PandaSim) -> None:
    target = (0.5, 0.2, 0.3)
    done = sim.command(m.TaskTarget(position_m=target, command_id=2))
    assert not done.clipped and "ik residual" in done.detail
    assert _mode(sim) == "task"
    sim.advance(2.0)
    assert np.linalg.norm(sim.ee_position() - np.array(target)) < 1e-3
    state = sim.state()
    assert state.mode == "idle" and state.command_id == 2
    assert state.ee_position_m == pytest.approx(tuple(sim.ee_position()))


def test_unreachable_task_target_is_reported_as_clipped(sim: PandaSim) -> None:
    done = sim.command(m.TaskTarget(position_m=(1.6, 0.0, 0.3)))
    assert done.clipped and "not reachable" in done.detail


def test_task_trajectory_is_followed_by_the_end_effector(sim: PandaSim) -> None:
    start = sim.ee_position()
    t = np.linspace(0.0, 2.0, 81)
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    path = start + np.outer(s, [0.15, 0.25, -0.15])
    sim.command(m.TaskTrajectory(times_s=m.NDArray.of(t), positions_m=m.NDArray.of(path)))
    errors = []
    for k in range(1, 2000):
        sim.step()
        expected = np.array([np.interp(k * sim.dt_s, t, path[:, i]) for i in range(3)])
        errors.append(np.linalg.norm(sim.ee_position() - expected))
    assert max(errors) < 5e-3
    sim.advance(0.5)
    assert np.linalg.norm(sim.ee_position() - path[-1]) < 1e-3
    assert sim.counters.ik_failures == 0


def _streamed(stale_after_s: float, command_id: int = 1) -> m.JointTrajectory:
    t = np.linspace(0.0, 2.0, 21)
    path = np.array(HOME_RAD) + np.outer(t, [0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    return m.JointTrajectory(
        times_s=m.NDArray.of(t),
        positions_rad=m.NDArray.of(path),
        stale_after_s=stale_after_s,
        command_id=command_id,
    )


def test_watchdog_brakes_a_stale_streamed_trajectory_within_the_limits(sim: PandaSim) -> None:
    sim.command(_streamed(stale_after_s=0.3))
    sim.advance(0.3)
    assert _mode(sim) == "joint" and sim.velocity()[0] > 0.5  # moving, not yet stale
    sim.step(2)
    assert _mode(sim) == "braking" and sim.counters.watchdog_brakes == 1
    _, _, qdd_r = _run(sim, 0.5)
    assert _mode(sim) == "idle"
    assert np.abs(sim.velocity()).max() < 1e-3
    assert np.all(np.abs(qdd_r) <= PANDA_LIMITS.a_max * (1 + 1e-9))
    jerk = np.diff(qdd_r, axis=0) / sim.dt_s
    assert np.all(np.abs(jerk) <= PANDA_LIMITS.j_max * (1 + 1e-6))
    # it stopped near where it was, far before the trajectory's end (home + 1.6 rad)
    assert sim.position()[0] < HOME_RAD[0] + 0.5


def test_a_newer_command_keeps_the_watchdog_quiet(sim: PandaSim) -> None:
    sim.command(_streamed(stale_after_s=0.3, command_id=1))
    sim.advance(0.2)
    sim.command(_streamed(stale_after_s=0.3, command_id=2))
    sim.advance(0.2)
    assert _mode(sim) == "joint" and sim.command_id == 2
    assert sim.counters.watchdog_brakes == 0


def test_stop_brakes_to_rest(sim: PandaSim) -> None:
    sim.command(m.JointTarget(position_rad=FAR))
    sim.advance(0.4)
    assert np.abs(sim.velocity()).max() > 1.0
    done = sim.stop(command_id=9)
    assert done.kind == "sim_stop"
    assert _mode(sim) == "braking"
    sim.advance(0.5)
    assert _mode(sim) == "idle" and np.abs(sim.velocity()).max() < 1e-3
    assert np.abs(sim.position() - np.array(FAR)).max() > 0.5


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (m.JointTarget(position_rad=(0.0,) * 6), "7 finite"),
        (m.JointTarget(position_rad=(float("nan"),) * 7), "7 finite"),
        (
            m.JointTrajectory(
                times_s=m.NDArray.of([0.0, 0.2, 0.1]), positions_rad=m.NDArray.of(np.zeros((3, 7)))
            ),
            "strictly increasing",
        ),
        (
            m.JointTrajectory(
                times_s=m.NDArray.of([0.0, 0.1]), positions_rad=m.NDArray.of(np.zeros((3, 7)))
            ),
            "shape",
        ),
        (
            m.TaskTrajectory(
                times_s=m.NDArray(data=b"\x00" * 3, dtype="<f8", shape=(1,)),
                positions_m=m.NDArray.of(np.zeros((1, 3))),
            ),
            "times_s",
        ),
        (m.TaskTarget(position_m=(0.4, 0.0, 0.3), orientation_wxyz=(0, 0, 0, 0)), "quaternion"),
    ],
)
def test_bad_commands_are_rejected_and_change_nothing(
    sim: PandaSim, command: m.SimCommand, message: str
) -> None:
    before = sim.position()
    with pytest.raises(InvalidCommandError, match=message):
        sim.command(command)
    assert sim.counters.commands_rejected == 1 and sim.counters.commands_accepted == 0
    assert _mode(sim) == "idle"
    sim.advance(0.05)
    np.testing.assert_allclose(sim.position(), before, atol=1e-6)


def test_reset_and_time_helpers(sim: PandaSim) -> None:
    sim.command(m.JointTarget(position_rad=FAR, command_id=4))
    sim.step_until(0.25)
    assert sim.sim_time_s == pytest.approx(0.25)
    status = sim.reset()
    assert status.mode == "idle" and status.commands_accepted == 1
    np.testing.assert_allclose(sim.position(), HOME_RAD)
    assert np.all(sim.velocity() == 0.0)
    sim.advance(0.1)
    np.testing.assert_allclose(sim.position(), HOME_RAD, atol=1e-6)  # holds still
    fk = sim.forward_kinematics(np.array(HOME_RAD))
    np.testing.assert_allclose(fk.position_m, [0.3069, 0.0, 0.4869], atol=1e-4)


@pytest.mark.parametrize("with_orientation", [False, True])
def test_task_circle_is_tracked_after_the_initial_catch_up(
    sim: PandaSim, with_orientation: bool
) -> None:
    """A 10 cm circle at 0.5 Hz that starts at full speed (0.31 m/s) from rest."""
    pose = sim.ee_pose()
    t = np.linspace(0.0, 3.0, 151)
    phase = np.pi * t
    path = pose.position_m + 0.1 * np.stack([np.cos(phase) - 1, np.sin(phase), 0 * t], axis=1)
    quats = np.tile(pose.orientation_wxyz, (t.size, 1))
    sim.command(
        m.TaskTrajectory(
            times_s=m.NDArray.of(t),
            positions_m=m.NDArray.of(path),
            orientations_wxyz=m.NDArray.of(quats) if with_orientation else None,
        )
    )
    errors = []
    for k in range(1, 2950):
        sim.step()
        expected = [np.interp(k * sim.dt_s, t, path[:, i]) for i in range(3)]
        errors.append(np.linalg.norm(sim.ee_position() - expected))
    catch_up = 500
    assert max(errors[:catch_up]) > 5e-3  # it did have to catch up
    assert max(errors[catch_up:]) < 3e-3


def test_a_refusing_reference_generator_makes_the_sim_brake_not_crash(
    sim: PandaSim, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim.command(m.JointTarget(position_rad=FAR))
    sim.advance(0.2)

    def refuse(*_args: object, **_kwargs: object) -> bool:
        raise ReferenceGenerationError("test")

    monkeypatch.setattr(sim.reference, "track", refuse)
    sim.step()
    assert _mode(sim) == "braking" and sim.counters.reference_errors == 1
    sim.advance(0.5)
    assert _mode(sim) == "idle" and np.abs(sim.velocity()).max() < 1e-3


def test_repeated_task_motions_do_not_drift_in_the_null_space(sim: PandaSim) -> None:
    """Pseudo-inverse IK alone turned joint 1 by ~0.25 rad per circle (1.1 rad after 4)."""
    pose = sim.ee_pose()
    t = np.linspace(0.0, 6.0, 301)
    phase = np.pi * t  # three circles of 2 s
    path = pose.position_m + 0.1 * np.stack([np.cos(phase) - 1, np.sin(phase), 0 * t], axis=1)
    sim.command(m.TaskTrajectory(times_s=m.NDArray.of(t), positions_m=m.NDArray.of(path)))
    postures = []
    for _ in range(3):
        sim.advance(2.0)
        postures.append(sim.position())
    assert np.abs(postures[2] - postures[0]).max() < 0.02  # cyclic: same posture each lap
    assert np.abs(postures[2] - np.array(HOME_RAD)).max() < 0.1
