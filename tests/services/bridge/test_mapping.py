"""The message -> Rerun mapping on synthetic messages: paths, content, decimation, bad input."""

from __future__ import annotations

import math
import typing
from typing import Any

import msgspec
import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.keys import Keys
from kobo.services.bridge.config import MappingConfig
from kobo.services.bridge.mapping import LogFrame, RerunMapper, ellipsoid_axes

KEYS = Keys()
NOW_S = 1_800_000_000.0  # an epoch stamp (2027)


def values(batch: Any) -> Any:
    return batch.as_arrow_array().to_pylist()


def paths(frame: LogFrame | None) -> list[str]:
    assert frame is not None
    return [path for path, _ in frame.entries]


def entry(frame: LogFrame | None, path: str) -> Any:
    assert frame is not None
    found = [archetype for p, archetype in frame.entries if p == path]
    assert len(found) == 1, f"{path} in {paths(frame)}"
    return found[0]


def wrist(i: int, subject: str = "alice", rate_hz: float = 150.0) -> m.WristPose:
    return m.WristPose(
        subject=subject, stamp_s=NOW_S + i / rate_hz, position_m=(0.1, 0.2, i * 1e-3)
    )


def joint_state(i: int, rate_hz: float = 200.0) -> m.JointState:
    q = tuple(0.1 * j + i * 1e-3 for j in range(7))
    return m.JointState(
        sim_time_s=i / rate_hz,
        stamp_s=NOW_S + i / rate_hz,
        position_rad=q,
        velocity_rad_s=(0.0,) * 7,
        ee_position_m=(0.4, 0.0, 0.5 + i * 1e-3),
    )


def test_wrist_point_and_trail_keep_the_last_n_samples() -> None:
    mapper = RerunMapper(MappingConfig(trail_length=5, trail_rate_hz=0.0))
    frames = [mapper.map(wrist(i), KEYS.wrist("alice").key, NOW_S) for i in range(12)]
    last = frames[-1]
    assert paths(last) == ["mocap/alice/wrist", "mocap/alice/trail"]
    assert values(entry(last, "mocap/alice/wrist").positions) == [pytest.approx([0.1, 0.2, 0.011])]
    (strip,) = values(entry(last, "mocap/alice/trail").strips)
    assert [p[2] for p in strip] == pytest.approx([i * 1e-3 for i in range(7, 12)])
    assert last is not None and last.sim_time_s is None
    assert last.wall_time_s == pytest.approx(NOW_S + 11 / 150)
    # The first sample has no trail yet (a strip needs two points).
    assert paths(frames[0]) == ["mocap/alice/wrist"]


def test_subjects_have_separate_trails() -> None:
    mapper = RerunMapper(MappingConfig(trail_rate_hz=0.0))
    for i in range(3):
        mapper.map(wrist(i, "alice"), KEYS.wrist("alice").key, NOW_S)
    frame = mapper.map(wrist(10, "bob"), KEYS.wrist("bob").key, NOW_S)
    frame = mapper.map(wrist(11, "bob"), KEYS.wrist("bob").key, NOW_S)
    (strip,) = values(entry(frame, "mocap/bob/trail").strips)
    assert len(strip) == 2


def test_joint_state_is_decimated_on_sim_time() -> None:
    mapper = RerunMapper(MappingConfig(joint_state_rate_hz=50.0, robot_links=False))
    frames = [mapper.map(joint_state(i), KEYS.sim_joint_state.key, NOW_S) for i in range(200)]
    logged = [f for f in frames if f is not None and "robot/joint_state" in paths(f)]
    assert len(logged) == 50  # 1 s of 200 Hz kept at 50 Hz: every 4th sample
    assert [f.sim_time_s for f in logged[:3]] == pytest.approx([0.0, 0.02, 0.04])
    assert mapper.stats.decimated["joint_state@1"] == 150
    frame = logged[1]
    assert values(entry(frame, "robot/joint_state").scalars)[6] == pytest.approx(0.6 + 0.004)
    assert frame.wall_time_s == pytest.approx(NOW_S + 0.02)
    assert "robot/ee" in paths(frame) and "robot/ee_path" in paths(frame)


def test_joint_state_every_sample_when_rate_is_zero_and_mode_logged_on_change() -> None:
    mapper = RerunMapper(MappingConfig(joint_state_rate_hz=0.0))
    frames = [mapper.map(joint_state(i), KEYS.sim_joint_state.key, NOW_S) for i in range(10)]
    assert all(f is not None and "robot/joint_state" in paths(f) for f in frames)
    modes = [f for f in frames if f is not None and "robot/mode" in paths(f)]
    assert len(modes) == 1
    braking = msgspec.structs.replace(joint_state(10), mode="braking")
    frame = mapper.map(braking, KEYS.sim_joint_state.key, NOW_S)
    assert values(entry(frame, "robot/mode").text) == ["mode: braking"]


def test_decimation_restarts_when_sim_time_goes_back() -> None:
    mapper = RerunMapper(MappingConfig(joint_state_rate_hz=10.0))
    kept = [mapper.map(joint_state(i), KEYS.sim_joint_state.key, NOW_S) for i in (0, 10, 20)]
    assert [f is not None for f in kept] == [True, False, True]  # 0.0, 0.05, 0.1 s
    reset = mapper.map(joint_state(0), KEYS.sim_joint_state.key, NOW_S)  # sim reset to 0
    assert reset is not None and "robot/joint_state" in paths(reset)


def test_relative_stamps_fall_back_to_receive_time() -> None:
    mapper = RerunMapper()
    relative = m.WristPose(subject="alice", stamp_s=3.5, position_m=(0.0, 0.0, 0.0))
    frame = mapper.map(relative, KEYS.wrist("alice").key, NOW_S + 7.0)
    assert frame is not None and frame.wall_time_s == NOW_S + 7.0


def test_goal_model_points_and_ellipsoids() -> None:
    means = np.array([[0.1, 0.2, 0.3], [0.5, 0.0, 0.2]])
    covariances = np.stack([np.diag([1e-4, 4e-4, 9e-4]), np.diag([1e-4, 1e-4, 1e-4])])
    message = m.GoalModel(
        subject="alice",
        stamp_s=NOW_S,
        means_m=m.NDArray.of(means),
        covariances_m2=m.NDArray.of(covariances),
        supports=m.NDArray.of([3.0, 4.0]),
        goal_ids=(7, 9),
    )
    frame = RerunMapper(MappingConfig(goal_sigma=2.0)).map(message, KEYS.goals("alice").key, NOW_S)
    goals = entry(frame, "perception/alice/goals")
    assert values(goals.positions) == [pytest.approx(list(p)) for p in means]
    assert values(goals.labels) == ["alice goal 7", "alice goal 9"]
    extent = entry(frame, "perception/alice/goals/extent")
    assert sorted(values(extent.half_sizes)[0]) == pytest.approx([0.02, 0.04, 0.06], rel=1e-5)


def test_ellipsoid_axes_reconstruct_the_covariance() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 3, 3))
    covariances = a @ np.swapaxes(a, 1, 2) + 1e-3 * np.eye(3)
    before = covariances.copy()
    half_sizes, quaternions = ellipsoid_axes(covariances, sigma=1.0)
    from scipy.spatial.transform import Rotation

    rotations = Rotation.from_quat(quaternions).as_matrix()  # (K, 3, 3), x y z w
    rebuilt = rotations @ (half_sizes[:, :, None] ** 2 * np.swapaxes(rotations, 1, 2))
    np.testing.assert_allclose(rebuilt, covariances, atol=1e-9)
    np.testing.assert_array_equal(covariances, before)  # input not mutated


def test_belief_is_one_plot_entity_with_a_named_series_per_goal() -> None:
    mapper = RerunMapper(MappingConfig(belief_rate_hz=0.0))
    with_ids = m.GoalBelief(
        subject="bob", stamp_s=NOW_S, probabilities=m.NDArray.of([0.25, 0.75]), goal_ids=(4, 2)
    )
    frame = mapper.map(with_ids, KEYS.belief("bob").key, NOW_S)
    assert values(entry(frame, "perception/bob/belief").scalars) == [0.25, 0.75]
    assert frame is not None
    names: Any = dict(frame.static)["perception/bob/belief"]
    assert values(names.names) == ["bob goal 4", "bob goal 2"]
    again = mapper.map(with_ids, KEYS.belief("bob").key, NOW_S)
    assert again is not None and "perception/bob/belief" not in dict(again.static)  # once
    without_ids = m.GoalBelief(subject="bob", stamp_s=NOW_S, probabilities=m.NDArray.of([1.0]))
    renamed = mapper.map(without_ids, KEYS.belief("bob").key, NOW_S)
    assert renamed is not None  # goals changed: the series are named anew
    renamed_names: Any = dict(renamed.static)["perception/bob/belief"]
    assert values(renamed_names.names) == ["bob goal 0"]


def test_prediction_points_are_capped() -> None:
    particles = np.random.default_rng(1).normal(size=(100, 30, 3))
    message = m.HumanPrediction(
        subject="alice",
        stamp_s=NOW_S,
        times_s=m.NDArray.of(NOW_S + np.arange(30) * 0.05),
        particles_m=m.NDArray.of(particles),
    )
    mapper = RerunMapper(MappingConfig(max_prediction_points=500))
    frame = mapper.map(message, KEYS.prediction("alice").key, NOW_S)
    assert 0 < len(values(entry(frame, "perception/alice/prediction").positions)) <= 500
    (mean,) = values(entry(frame, "perception/alice/prediction/mean").strips)
    np.testing.assert_allclose(mean, particles.mean(axis=0), rtol=1e-6, atol=1e-6)


def test_activation_text_on_change_and_responsibilities() -> None:
    mapper = RerunMapper(MappingConfig(activation_rate_hz=0.0))

    def activation(state: Any, skill_id: int) -> m.SkillActivation:
        return m.SkillActivation(
            subject="alice",
            stamp_s=NOW_S,
            state=state,
            skill_id=skill_id,
            responsibilities=m.NDArray.of([0.2, 0.8]),
            phase=0.4,
        )

    first = mapper.map(activation("skill", 1), KEYS.activation("alice").key, NOW_S)
    assert values(entry(first, "skills/alice/activation").text) == ["skill: skill 1"]
    assert values(entry(first, "skills/alice/activation/responsibility").scalars) == [0.2, 0.8]
    again = mapper.map(activation("skill", 1), KEYS.activation("alice").key, NOW_S)
    assert "skills/alice/activation" not in paths(again)
    unknown = mapper.map(activation("unknown", -1), KEYS.activation("alice").key, NOW_S)
    assert values(entry(unknown, "skills/alice/activation").level) == ["WARN"]


def test_robot_trajectory_path_depends_on_key_and_space() -> None:
    mapper = RerunMapper()
    times = m.NDArray.of(np.linspace(0.0, 1.0, 5))
    task = m.RobotTrajectory(
        source="skills", space="task", times_s=times, positions=m.NDArray.of(np.zeros((5, 3)))
    )
    joint = m.RobotTrajectory(
        source="skills", space="joint", times_s=times, positions=m.NDArray.of(np.zeros((5, 7)))
    )
    assert paths(mapper.map(task, KEYS.robot_trajectory.key, NOW_S)) == ["robot/trajectory"]
    assert paths(mapper.map(task, KEYS.adaptation_plan.key, NOW_S)) == ["adaptation/plan"]
    curves = entry(mapper.map(joint, KEYS.robot_trajectory.key, NOW_S), "robot/trajectory/joints")
    assert len(values(curves.strips)) == 7


def test_adapted_trajectory_and_fallback_warning() -> None:
    message = m.AdaptedTrajectory(
        stamp_s=NOW_S,
        mode="temporal",
        times_s=m.NDArray.of(np.linspace(0.0, 1.0, 4)),
        positions_m=m.NDArray.of(np.ones((4, 3))),
        phase_velocity=0.5,
        feasible=False,
        fallback="stop",
        reason="an obstacle is -0.116 m from the current point",
    )
    frame = RerunMapper().map(message, KEYS.adapted_trajectory.key, NOW_S)
    assert values(entry(frame, "adaptation/phase_velocity").scalars) == [0.5]
    assert "adaptation/min_predicted_distance_m" not in paths(frame)  # inf is not plotted
    assert values(entry(frame, "adaptation/fallback").level) == ["WARN"]
    assert "-0.116 m from the current point" in str(
        values(entry(frame, "adaptation/fallback").text)
    )


def test_task_event_and_learner_text() -> None:
    mapper = RerunMapper()
    event = m.TaskEvent(name="delivered", stamp_s=NOW_S, source="sim", detail={"piece": "3"})
    text = values(entry(mapper.map(event, KEYS.sim_events.key, NOW_S), "task/events").text)
    assert text == ["delivered [sim] piece=3"]
    decision = m.RLDecision(
        episode=1, step=2, state=3, action=1, action_name="grasp", source="human", reason="told"
    )
    frame = mapper.map(decision, KEYS.learner_decision.key, NOW_S)
    assert "grasp by human" in values(entry(frame, "learner/decision").text)[0]
    assert frame is not None and frame.wall_time_s == NOW_S  # no stamp: receive time


def test_bad_array_content_is_counted_not_raised() -> None:
    bad = m.NDArray(data=b"\x00" * 7, dtype="<f8", shape=(2, 3))
    message = m.GoalBelief(subject="alice", stamp_s=NOW_S, probabilities=bad)
    mapper = RerunMapper()
    assert mapper.map(message, KEYS.belief("alice").key, NOW_S) is None
    wide = m.AdaptedTrajectory(
        stamp_s=NOW_S,
        mode="none",
        times_s=m.NDArray.of([0.0, 1.0]),
        positions_m=m.NDArray.of(np.zeros((2, 4))),
    )
    assert mapper.map(wide, KEYS.adapted_trajectory.key, NOW_S) is None
    # An unknown dtype string (numpy raises TypeError) must not escape either: it would
    # end the bridge's drain loop.
    garbage = m.NDArray(data=b"\x00" * 8, dtype="zz", shape=(1,))
    command = m.JointTrajectory(times_s=garbage, positions_rad=m.NDArray.of(np.zeros((1, 7))))
    assert mapper.map(command, KEYS.sim_command.key, NOW_S) is None
    assert mapper.stats.invalid == {
        "goal_belief@1": 1,
        "adapted_trajectory@1": 1,
        "joint_trajectory@1": 1,
    }


def test_requests_are_ignored_and_counted() -> None:
    mapper = RerunMapper()
    assert mapper.map(m.SimStatusRequest(), KEYS.sim_status.key, NOW_S) is None
    assert mapper.stats.ignored["sim_status_request@1"] == 1


def test_every_message_type_except_requests_is_mapped() -> None:
    members = set(typing.get_args(m.Message))
    handled = {t for t in members if t in RerunMapper()._handlers}
    # A new message type needs a mapping (or, for a query request, a place in this set).
    assert members - handled == {
        m.SimStatusRequest,
        m.ControlRequest,
        m.LibraryRequest,
        m.AdaptationModeRequest,
    }


def test_styling_of_high_rate_entities_is_sent_once_as_static() -> None:
    mapper = RerunMapper()
    first = mapper.map(wrist(0), KEYS.wrist("alice").key, NOW_S)
    second = mapper.map(wrist(1), KEYS.wrist("alice").key, NOW_S)
    assert first is not None and second is not None
    assert [path for path, _ in first.static] == ["mocap/alice/wrist", "mocap/alice/trail"]
    assert second.static == ()
    point: Any = dict(first.static)["mocap/alice/wrist"]
    assert len(values(point.colors)) == 1
    assert entry(second, "mocap/alice/wrist").colors is None  # per sample: positions only


def test_package_import_does_not_import_rerun() -> None:
    import subprocess
    import sys

    code = "import sys, kobo.services.bridge; print('rerun' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.stdout.strip() == "False", result.stderr


def test_state_kept_per_subject_is_bounded() -> None:
    # Strangers' names (a fuzzer, 64 one-message subjects) must not grow the bridge.
    mapper = RerunMapper(MappingConfig(max_subjects=8))
    for i in range(100):
        for j in range(2):  # two samples: a trail, and its decimation clock
            mapper.map(wrist(j, subject=f"stranger{i}"), KEYS.wrist(f"stranger{i}").key, NOW_S)
    assert mapper.tracked_subjects == 8
    assert len(mapper._trails) == 8 and len(mapper._trail_gate._next_s) == 8
    # A forgotten subject comes back with its styling sent again.
    frame = mapper.map(wrist(0, subject="stranger0"), KEYS.wrist("stranger0").key, NOW_S)
    assert frame is not None and frame.static


def test_robot_links_and_arm_capsules() -> None:
    mapper = RerunMapper(MappingConfig(links_rate_hz=0.0, arm_rate_hz=0.0))
    frame = mapper.map(joint_state(0), KEYS.sim_joint_state.key, NOW_S)
    assert frame is not None
    style: Any = dict(frame.static)["robot/links"]
    posed = entry(frame, "robot/links")
    n = len(values(style.lengths))
    assert n >= 15 and len(values(posed.translations)) == n == len(values(posed.quaternions))
    pose = m.WristPose(
        subject="alice",
        stamp_s=NOW_S,
        position_m=(0.5, 0.2, 0.1),
        shoulder_m=(0.9, 0.3, 0.5),
        elbow_m=(0.7, 0.3, 0.2),
    )
    arm = entry(mapper.map(pose, KEYS.wrist("alice").key, NOW_S), "mocap/alice/arm")
    starts = np.array(values(arm.translations))
    np.testing.assert_allclose(starts, [[0.9, 0.3, 0.5], [0.7, 0.3, 0.2]], atol=1e-6)
    lengths = values(arm.lengths)
    expected = [np.linalg.norm([0.2, 0.0, 0.3]), np.linalg.norm([0.2, 0.1, 0.1])]
    assert lengths == pytest.approx(expected, rel=1e-5)
    # The quaternion turns +z onto the segment: z' = R e_z points from start to end.
    from scipy.spatial.transform import Rotation

    z = Rotation.from_quat(values(arm.quaternions)).apply([0.0, 0.0, 1.0])
    ends = np.array([[0.7, 0.3, 0.2], [0.5, 0.2, 0.1]])
    np.testing.assert_allclose(starts + z * np.array(lengths)[:, None], ends, atol=1e-5)
    # Without markers, no arm (the wrist alone is drawn).
    bare = m.WristPose(subject="bob", stamp_s=NOW_S, position_m=(0.5, 0.2, 0.1))
    assert "mocap/bob/arm" not in paths(mapper.map(bare, KEYS.wrist("bob").key, NOW_S))


def test_goal_labels_of_two_people_never_clash() -> None:
    mapper = RerunMapper()
    labels = []
    for subject in ("alice", "bob"):
        message = m.GoalModel(
            subject=subject,
            stamp_s=NOW_S,
            means_m=m.NDArray.of(np.zeros((3, 3))),
            covariances_m2=m.NDArray.of(np.stack([np.eye(3) * 1e-4] * 3)),
            supports=m.NDArray.of([1.0, 1.0, 1.0]),
        )
        frame = mapper.map(message, KEYS.goals(subject).key, NOW_S)
        labels += values(entry(frame, f"perception/{subject}/goals").labels)
    assert len(set(labels)) == 6


def test_safety_clearance_and_protective_distance() -> None:
    mapper = RerunMapper()

    def adapted(separation_m: float, s_p_m: float, safety: str) -> m.AdaptedTrajectory:
        return m.AdaptedTrajectory(
            stamp_s=NOW_S,
            mode="combined",
            times_s=m.NDArray.of([0.0, 1.0]),
            positions_m=m.NDArray.of(np.zeros((2, 3))),
            min_separation_m=separation_m,
            protective_distance_m=s_p_m,
            safety=safety,
        )

    frame = mapper.map(adapted(0.2, 0.15, ""), KEYS.adapted_trajectory.key, NOW_S)
    assert values(entry(frame, "adaptation/safety").scalars) == pytest.approx([0.2, 0.15])
    slowed = mapper.map(adapted(0.1, 0.15, "slowed: S_p"), KEYS.adapted_trajectory.key, NOW_S)
    assert values(entry(slowed, "adaptation/safety/events").level) == ["WARN"]
    unknown = mapper.map(adapted(math.inf, 0.0, "slowed: S_p"), KEYS.adapted_trajectory.key, NOW_S)
    assert "adaptation/safety" not in paths(unknown)  # neither figure given: nothing plotted
    assert "adaptation/safety/events" not in paths(unknown)  # unchanged: not repeated


def test_hostile_times_fall_back_to_the_receive_time() -> None:
    mapper = RerunMapper()
    for stamp_s in (1e12, math.inf, math.nan, NOW_S + 7200.0):
        message = m.TaskEvent(name="x", stamp_s=stamp_s)
        frame = mapper.map(message, KEYS.sim_events.key, NOW_S)
        assert frame is not None and frame.wall_time_s == NOW_S
    for k, sim_s in enumerate((math.inf, math.nan, -1.0, 1e300)):
        state = msgspec.structs.replace(joint_state(0), sim_time_s=sim_s, stamp_s=NOW_S + k)
        frame = mapper.map(state, KEYS.sim_joint_state.key, NOW_S)
        assert frame is not None and frame.sim_time_s is None
    assert mapper.stats.restamped == {"task_event@1": 4, "joint_state@1": 4}


def test_a_control_change_at_an_impossible_sim_time_is_logged_without_one() -> None:
    mapper = RerunMapper()
    for sim_s in (1e9 + 1.0, math.inf, math.nan, -1.0):
        change = m.ControlState(holder="learner", stamp_s=NOW_S, sim_time_s=sim_s, reason="taken")
        frame = mapper.map(change, KEYS.sim_control.key, NOW_S)
        assert frame is not None and frame.sim_time_s is None
