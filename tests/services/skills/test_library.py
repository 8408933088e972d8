"""The library end to end on synthetic skills: learn, decide, condition, persist."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import msgspec
import numpy as np
import pytest

from kobo.common.formats import Demonstration
from kobo.common.promp import arclength
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.decision import Decision
from kobo.services.skills.evaluation import component_labels, evaluate, observe_prefix
from kobo.services.skills.library import LibraryError, SkillLibrary, estimate_timing, log_times
from kobo.services.skills.mixture import pooled_statistics
from kobo.services.skills.normalize import Workspace

from .synth import GOALS_M, calibration, make_demo

LABELS = sorted(GOALS_M)


@pytest.fixture(scope="module")
def trained() -> tuple[SkillLibrary, dict[str, str]]:
    rng = np.random.default_rng(0)
    lib = SkillLibrary()
    lib.set_workspace("s1", Workspace.from_recording(calibration()))
    labels = {}
    demos = [make_demo(label, rng, demo_id=f"{label}{i}") for label in LABELS for i in range(6)]
    for i in rng.permutation(len(demos)):
        lib.learn(demos[i])
        labels[demos[i].demo_id] = demos[i].demo_id.rstrip("0123456789")
    return lib, labels


def one_skill_library(
    config: LibraryConfig, label: str, rng: np.random.Generator, noise_m: float = 0.01
) -> tuple[SkillLibrary, list[Demonstration]]:
    """A library learned from 8 demonstrations of one skill (ids b0 ... b7), and them."""
    lib = SkillLibrary(config)
    lib.set_workspace("s1", Workspace.from_recording(calibration()))
    demos = [make_demo(label, rng, noise_m=noise_m, demo_id=f"b{i}") for i in range(8)]
    for d in demos:
        lib.learn(d)
    return lib, demos


def test_recognises_partial_motions_and_conditions(
    trained: tuple[SkillLibrary, dict[str, str]],
) -> None:
    lib, labels = trained
    comp_label = component_labels(lib, labels)
    rng = np.random.default_rng(1)
    correct = 0
    for label in LABELS:
        demo = make_demo(label, rng)
        t, h = observe_prefix(demo, 0.6)
        d = lib.decide(t, h, "s1")
        assert np.isclose(d.responsibilities.sum(), 1.0) and np.all(np.isfinite(d.responsibilities))
        assert d.state == "skill"
        correct += comp_label[d.component_id] == label
        assert d.robot_trajectory is not None and d.robot_trajectory.shape == (50, 7)
        assert 0.4 <= d.phase_end <= 0.8  # the observation is not stretched to phase 1
    assert correct == len(LABELS)


def test_far_motion_is_unknown(trained: tuple[SkillLibrary, dict[str, str]]) -> None:
    lib, _ = trained
    t = np.linspace(0, 1.5, 60)
    away = np.stack([0.1 - 0.4 * t, -0.5 * t, -0.3 * t], axis=1)  # backwards: no skill does it
    d = lib.decide(t, away, "s1")
    assert d.state == "unknown" and d.component_id == -1


def test_persistence_roundtrip(
    tmp_path: Path, trained: tuple[SkillLibrary, dict[str, str]]
) -> None:
    lib, _ = trained
    path = tmp_path / "lib.kobo"
    lib.save(path)
    again = SkillLibrary.load(path)
    assert again.components == lib.components and again.demonstrations == lib.demonstrations
    rng = np.random.default_rng(2)
    demo = make_demo("bowl", rng)
    a = lib.decide(demo.times_s, demo.human, "s1")
    b = again.decide(demo.times_s, demo.human, "s1")
    assert a.component_id == b.component_id
    assert a.robot_trajectory is not None and b.robot_trajectory is not None
    np.testing.assert_allclose(a.robot_trajectory, b.robot_trajectory)
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary left behind
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(LibraryError, match="not a skill library"):
        SkillLibrary.load(path)


def test_conditioning_beats_prior_on_correlated_robot() -> None:
    # Robot joints depend linearly on where the hand goes: conditioning must exploit it.
    rng = np.random.default_rng(3)
    # One component for the one skill; the synthetic demos have no rests: time phase.
    lib = SkillLibrary(LibraryConfig(sigma_init_nu=1.5, phase_mode="time"))
    lib.set_workspace("s1", Workspace.from_recording(calibration()))
    demos = []
    for i in range(30):
        d = make_demo("tomato", rng, demo_id=f"t{i}")
        goal_y = d.human[-1, 1]
        robot = d.robot + 6.0 * (goal_y - 0.2) * np.linspace(0, 1, d.times_s.size)[:, None]
        demos.append(dataclasses.replace(d, robot=robot, subject="s1"))
    train, test = demos[:25], demos[25:]
    res = evaluate(
        [("tomato", d) for d in train],
        [("tomato", d) for d in test],
        lib.config,
        observe=0.8,
        workspaces=lib.workspaces,
    )
    assert res["overall"]["correct"] == 1.0 and res["components"] == 1
    # Sigma_init still inflates the human block after 25 demos (thesis fig. 2.5), which
    # weakens but does not remove the gain of conditioning.
    assert res["robot_rmse"] < res["robot_rmse_unconditioned"]


def test_column_mismatch_rejected(trained: tuple[SkillLibrary, dict[str, str]]) -> None:
    lib, _ = trained
    rng = np.random.default_rng(4)
    with pytest.raises(ValueError, match="columns"):
        lib.learn(make_demo("bowl", rng, with_robot=False))


def test_the_response_uses_where_the_hand_is_not_only_the_shape() -> None:
    # The same reach from different starts; the robot's goal depends on the hand's absolute
    # end point. Start-relative weights (the gate's, eq. 2.15) cannot tell these apart, the
    # experts' absolute ones can: conditioning on the complete motion must beat the prior.
    rng = np.random.default_rng(8)
    demos = []
    for i in range(16):
        start = rng.normal(0.0, 0.05, 3)
        d = make_demo("tomato", rng, demo_id=f"t{i}", offset_m=tuple(start), noise_m=0.003)
        end_y = d.human[-1, 1]
        robot = d.robot + 4.0 * (end_y - 0.2) * np.linspace(0, 1, d.times_s.size)[:, None]
        demos.append(("tomato", dataclasses.replace(d, robot=robot)))
    ws = {"s1": Workspace.from_recording(calibration())}
    cfg = LibraryConfig(phase_mode="time")
    res = evaluate(demos[:12], demos[12:], cfg, observe=1.0, workspaces=ws)
    assert res["components"] == 1
    assert res["robot_rmse"] < 0.5 * res["robot_rmse_unconditioned"]


def test_a_complete_observation_has_phase_end_one(
    trained: tuple[SkillLibrary, dict[str, str]],
) -> None:
    lib, _ = trained
    d = make_demo("bowl", np.random.default_rng(9))
    assert lib.decide(d.times_s, d.human, "s1", complete=True).phase_end == 1.0


def test_timing_onset_and_duration_from_a_late_start() -> None:
    # Demonstrations of one motion at different speeds; the observation starts 0.2 s into
    # the motion (a segmenter sees a slow start late): the onset is recovered from the
    # intervals between progress levels, and the duration is the whole motion's.
    base = np.linspace(0.0, 1.0, 201)
    progress = 10 * base**3 - 15 * base**4 + 6 * base**5
    feats = [log_times(base * d, progress) for d in (1.5, 1.6, 1.7, 1.8, 1.9, 2.0)]
    mean, scatter, n = pooled_statistics(feats)
    lib = SkillLibrary(LibraryConfig())
    cov = lib.timing_covariance(scatter, n)
    true_d = 1.75
    t = base * true_d
    late = t >= 0.2
    u = progress[late] - progress[late][0]
    u = u / u[-1]
    duration, onset = estimate_timing(mean, cov, 1.0, t[late], u)
    assert abs(onset - (-0.2)) < 0.06, onset
    assert abs(duration - true_d) < 0.1, duration


def test_the_timing_of_a_noisy_motion_reads_a_smoothed_path() -> None:
    # 1 cm of white marker noise at 60 Hz moves the times at which the dead-banded arc
    # length of raw samples reaches each progress level: the onset of a complete motion was
    # off by 5-9 % of its duration (rms). Read off the smoothed path, 2-3 %.
    def onset_error(config: LibraryConfig) -> float:
        rng = np.random.default_rng(1)
        lib, _ = one_skill_library(config, "board", rng)
        errors = []
        for _ in range(10):
            d = make_demo("board", rng)
            decision = lib.decide(d.times_s, d.human, "s1", complete=True)
            errors.append(decision.onset_s / (d.times_s[-1] - d.times_s[0]))
        return float(np.sqrt(np.mean(np.square(errors))))

    assert LibraryConfig().timing_smoothing_s > 0.0
    assert onset_error(LibraryConfig()) < 0.04
    assert onset_error(LibraryConfig(timing_smoothing_s=0.0)) > 0.05  # the raw samples'


def test_resting_samples_before_a_complete_motion_do_not_change_its_timing() -> None:
    # A segmented motion begins with some of the rest before it. Each resting sample moves
    # where the dead band's steps fall along the path; read at the sample completing each
    # step, the levels moved enough to change the estimated duration or onset by up to 11 %
    # of the motion here (2 % within the steps), and the live response's last revision
    # with it (test_live: 1.36 s for a motion of 1.67 s, whose revisions before had 1.71 s).
    def worst_change(config: LibraryConfig) -> float:
        lib, _ = one_skill_library(config, "bowl", np.random.default_rng(20), noise_m=0.003)
        worst = 0.0
        for draw in range(4):
            motion = make_demo("bowl", np.random.default_rng(100 + draw), noise_m=0.003)
            t, h = motion.times_s, motion.human
            plain = lib.decide(t, h, "s1", complete=True)
            for rest in (1, 4, 8):
                tt = np.concatenate([t[0] - np.arange(rest, 0, -1) / 60.0, t])
                hh = np.concatenate([np.repeat(h[:1], rest, axis=0), h])
                rested = lib.decide(tt, hh, "s1", complete=True)
                onset_moved = abs(rested.onset_s - plain.onset_s - rest / 60.0)  # seconds
                duration_moved = abs(rested.duration_s / plain.duration_s - 1.0)  # fraction
                worst = max(worst, duration_moved, onset_moved / plain.duration_s)
        return worst

    assert LibraryConfig().timing_within_step
    assert worst_change(LibraryConfig()) < 0.03
    assert worst_change(LibraryConfig(timing_within_step=False)) > 0.08  # read at the steps


def test_a_library_file_from_before_the_smoothed_progress_keeps_raw_samples(
    trained: tuple[SkillLibrary, dict[str, str]],
) -> None:
    lib, _ = trained
    assert SkillLibrary.from_bytes(lib.to_bytes()).config == lib.config
    raw = msgspec.msgpack.decode(lib.to_bytes())
    del raw["config"]["timing_smoothing_s"]
    del raw["config"]["phase_smoothing_s"]
    del raw["config"]["timing_within_step"]
    legacy = SkillLibrary.from_bytes(msgspec.msgpack.encode(raw))
    assert legacy.config.timing_smoothing_s == 0.0  # its timing statistics are of raw samples
    assert legacy.config.phase_smoothing_s == 0.0  # and its weights' phases
    assert not legacy.config.timing_within_step


def test_persistence_keeps_the_remembered_demonstrations(
    trained: tuple[SkillLibrary, dict[str, str]],
) -> None:
    lib, _ = trained
    assert lib.mixture is not None and lib.mixture.memory
    back = SkillLibrary.from_bytes(lib.to_bytes())
    assert back.mixture is not None and back.mixture.consolidatable
    assert [a.demo_id for a in back.mixture.memory] == [a.demo_id for a in lib.mixture.memory]
    for a, b in zip(back.mixture.memory, lib.mixture.memory, strict=True):
        np.testing.assert_array_equal(a.weights, b.weights)
        assert a.component_id == b.component_id
    # A file without them (an older writer): the components stay as they are.
    old = msgspec.structs.replace(lib.to_file(), memory=[], consolidatable=False)
    legacy = SkillLibrary.from_bytes(msgspec.msgpack.encode(old))
    assert legacy.mixture is not None and not legacy.mixture.consolidatable
    assert legacy.mixture.consolidate() == ((), (), 0)


@pytest.mark.parametrize("phase_smoothing_s", [0.0, LibraryConfig().phase_smoothing_s])
def test_the_phase_of_half_a_motion_comes_from_path_lengths_measured_alike(
    phase_smoothing_s: float,
) -> None:
    # Marker noise (1 cm at 60 Hz here) adds arc length that a smooth mean path lacks: on
    # raw samples the component's mean path is 0.4 x as long as its demonstrations, and a
    # window centred by it put half of a motion near phase 0.8. The component keeps its
    # demonstrations' own mean length, measured as an observation's is (on the path the
    # phase reads, raw or smoothed).
    rng = np.random.default_rng(5)
    lib, demos = one_skill_library(LibraryConfig(phase_smoothing_s=phase_smoothing_s), "board", rng)
    assert lib.mixture is not None and lib.components == 1
    lengths = [lib.path_length_of(d) for d in demos]
    component = lib.mixture.components[0]
    assert component.path_length_nu == pytest.approx(np.mean(lengths), rel=1e-6)
    mean_path = lib._path_lengths([dataclasses.replace(component, path_length_nu=0.0)],
                                  component.gate_mean[None])[0]  # fmt: skip
    if phase_smoothing_s == 0.0:
        assert mean_path < 0.6 * component.path_length_nu  # the noise is not negligible here
    for _ in range(6):
        demo = make_demo("board", rng)
        t, h = observe_prefix(demo, 0.5)
        path = lib.phase_path(demo.times_s, lib.normalise_human(demo.human, "s1"))
        covered = arclength(path, lib.config.arclength_min_step_nu)
        true_phase = covered[t.size - 1] / covered[-1]
        decision = lib.decide(t, h, "s1")
        assert abs(decision.phase_end - true_phase) < 0.15, (decision.phase_end, true_phase)


def test_a_slow_and_a_fast_motion_along_one_path_get_the_same_gate_weights() -> None:
    # White marker noise (1 cm at 60 Hz) adds arc length at every sample, so on raw samples
    # a slow motion's phase is nearer its time fraction than a fast one's: its speed leaks
    # into the shape the gate compares. The phase reads the smoothed path instead.
    def speed_gap(config: LibraryConfig) -> float:
        lib = SkillLibrary(config)
        lib.set_workspace("s1", Workspace.from_recording(calibration()))
        gaps = []
        for i in range(10):  # one path per seed (drawn before the noise), two speeds
            slow, fast = (
                lib.features(make_demo("board", np.random.default_rng(i), duration_s=d))[1]
                for d in (3.0, 1.0)
            )
            gaps.append(np.linalg.norm(slow - fast))
        return float(np.mean(gaps))

    assert LibraryConfig().phase_smoothing_s > 0.0
    assert speed_gap(LibraryConfig()) < 0.7  # 0.47 nu (0.17 without noise)
    assert speed_gap(LibraryConfig(phase_smoothing_s=0.0)) > 0.9  # raw samples: 1.21 nu


def test_a_library_file_without_path_lengths_falls_back_to_the_mean_path(
    trained: tuple[SkillLibrary, dict[str, str]],
) -> None:
    lib, _ = trained
    back = SkillLibrary.from_bytes(lib.to_bytes())
    assert back.mixture is not None and lib.mixture is not None
    kept = [c.path_length_nu for c in back.mixture.components]
    assert kept == [c.path_length_nu for c in lib.mixture.components] and min(kept) > 0.0
    assert [a.path_length_nu for a in back.mixture.memory] == [
        a.path_length_nu for a in lib.mixture.memory
    ]
    # An older writer had no such field: the file loads, and decisions use the mean path.
    raw = msgspec.msgpack.decode(lib.to_bytes())
    for record in raw["components"] + raw["memory"]:
        del record["path_length_nu"]
    legacy = SkillLibrary.from_bytes(msgspec.msgpack.encode(raw))
    assert legacy.mixture is not None
    assert all(c.path_length_nu == 0.0 for c in legacy.mixture.components)
    demo = make_demo("bowl", np.random.default_rng(6))
    t, h = observe_prefix(demo, 0.5)
    assert legacy.decide(t, h, "s1").state == "skill"


def test_evaluation_keeps_recognition_apart_from_regression() -> None:
    # A test motion of "bowl" filed under "tomato": ours and the gate from the true labels
    # both answer bowl, which counts as wrong for both; the robot figures on the tests ours
    # recognised correctly leave it out, the overall ones keep it.
    rng = np.random.default_rng(11)
    ws = {"s1": Workspace.from_recording(calibration())}
    train = [(lab, make_demo(lab, rng, demo_id=f"{lab}{i}")) for lab in LABELS for i in range(5)]
    test = [(lab, make_demo(lab, rng, demo_id=f"{lab}t")) for lab in LABELS]
    clean = evaluate(train, test, observe=1.0, workspaces=ws)
    assert clean["overall"]["correct"] == 1.0 and clean["labeled_gate"]["correct"] == 1.0
    assert clean["robot_tests_correct"] == clean["robot_tests"] == len(LABELS)
    assert clean["robot_rmse_correct"] == pytest.approx(clean["robot_rmse"])
    assert clean["robot_rmse_labeled_correct"] == pytest.approx(clean["robot_rmse_labeled"])
    filed = [("tomato" if lab == "bowl" else lab, d) for lab, d in test]
    res = evaluate(train, filed, observe=1.0, workspaces=ws)
    n = len(LABELS)
    assert res["overall"]["wrong"] == pytest.approx(1 / n)
    assert res["labeled_gate"]["wrong"] == pytest.approx(1 / n)
    # The same as counts, so that seeds can be pooled.
    assert res["overall_counts"] == {"correct": n - 1, "wrong": 1, "unknown": 0}
    assert res["labeled_gate_counts"] == res["overall_counts"]
    assert res["robot_tests"] == n and res["robot_tests_correct"] == n - 1
    # Ours conditioned the bowl expert; the labeled baseline was handed tomato's.
    assert res["robot_rmse_labeled"] > 1.3 * res["robot_rmse"]
    assert res["robot_rmse_labeled_correct"] < res["robot_rmse_labeled"]


def _decided_both_ways(lib: SkillLibrary, **config: object) -> tuple[Decision, Decision]:
    """One motion decided by ``lib`` and by the same learned library under ``config``."""
    record = lib.to_file()
    changed = msgspec.structs.replace(record.config, **config)
    other = SkillLibrary.from_bytes(
        msgspec.msgpack.encode(msgspec.structs.replace(record, config=changed))
    )
    demo = make_demo("tomato", np.random.default_rng(12))
    return (
        lib.decide(demo.times_s, demo.human, "s1", complete=True),
        other.decide(demo.times_s, demo.human, "s1", complete=True),
    )


def test_the_gate_noise_changes_the_evidence_not_the_response(
    trained: tuple[SkillLibrary, dict[str, str]],
) -> None:
    a, b = _decided_both_ways(trained[0], gate_observation_noise_var_nu2=0.03)
    assert a.component_id == b.component_id
    assert not np.allclose(a.log_evidence, b.log_evidence)
    assert a.robot_trajectory is not None and b.robot_trajectory is not None
    np.testing.assert_allclose(a.robot_trajectory, b.robot_trajectory)


def test_the_response_floor_changes_the_response_not_the_evidence(
    trained: tuple[SkillLibrary, dict[str, str]],
) -> None:
    a, b = _decided_both_ways(trained[0], response_floor_var_nu2=0.05)
    assert a.component_id == b.component_id
    np.testing.assert_array_equal(a.log_evidence, b.log_evidence)
    assert a.robot_trajectory is not None and b.robot_trajectory is not None
    assert not np.allclose(a.robot_trajectory, b.robot_trajectory)


def test_with_eight_demonstrations_the_response_follows_the_coupling_closer() -> None:
    # The robot's goal is linear in where the hand ends, 8 demonstrations of one skill. The
    # response is a regression of the robot weights on 24 human weights; the floor and
    # Sigma_o shared with learning and the gate (0.05, 0.3) shrink it by about as much as
    # the goal spreads the human weights, the response's own (config.py) far less: over
    # seeds 15-26 the error fell to 0.64-0.79 of the shared one's.
    rng = np.random.default_rng(21)
    demos = []
    for i in range(14):
        d = make_demo("tomato", rng, demo_id=f"t{i}", noise_m=0.003)
        end = d.human[-1] - np.array([0.55, 0.2, 0.2])
        ramp = np.linspace(0, 1, d.times_s.size)[:, None]
        robot = d.robot + ramp * (np.array([3.0, -2.0, 1.5, 0.0, 2.5, -1.0, 0.5]) * end[1])
        demos.append(("tomato", dataclasses.replace(d, robot=robot)))
    ws = {"s1": Workspace.from_recording(calibration())}
    shared = LibraryConfig(
        phase_mode="time",
        observation_noise_var_nu2=0.3,
        gate_observation_noise_var_nu2=0.0,
        response_floor_var_nu2=0.05,
    )
    own = LibraryConfig(phase_mode="time")
    before = evaluate(demos[:8], demos[8:], shared, observe=1.0, workspaces=ws)
    after = evaluate(demos[:8], demos[8:], own, observe=1.0, workspaces=ws)
    assert before["overall_counts"] == after["overall_counts"]
    assert after["robot_rmse"] < 0.8 * before["robot_rmse"]


def test_the_same_reach_from_two_places_is_told_apart_by_where_it_starts() -> None:
    # Two skills make the same reach (the same shape relative to its start, eq. 2.15) from
    # two rest places 20 cm apart, and the robot answers each its own way (learning, on the
    # whole demonstration, keeps them apart). The gate compares shapes, so half a reach
    # cannot tell them apart; where the motion began can.
    rng = np.random.default_rng(5)
    train, test = [], []
    for label, offset, robot_rad in (("near", 0.0, 0.0), ("far", 0.2, 0.5)):
        for i in range(12):
            d = make_demo("tomato", rng, offset_m=(0.0, offset, 0.0), noise_m=0.003)
            assert d.robot is not None
            (train if i < 8 else test).append(
                (label, dataclasses.replace(d, robot=d.robot + robot_rad))
            )
    ws = {"s1": Workspace.from_recording(calibration())}
    shape_only = LibraryConfig(phase_mode="time", gate_start_term=False)
    with_start = LibraryConfig(phase_mode="time")
    before = evaluate(train, test, shape_only, observe=0.5, workspaces=ws)
    after = evaluate(train, test, with_start, observe=0.5, workspaces=ws)
    assert before["components"] == after["components"] == 2
    assert before["overall_counts"]["correct"] < len(test)
    assert after["overall_counts"]["correct"] == len(test)
