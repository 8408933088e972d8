"""The skills service over a real in-process router: learn, persist, recognise, restart."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import structlog
import structlog.testing

from kobo.common import messages as m
from kobo.common.bus import Bus, BusError, Latest
from kobo.common.config import ConfigError, load_config
from kobo.common.formats import to_message
from kobo.common.keys import EVENT
from kobo.common.persist import read_records
from kobo.common.testing import client_bus, running, wait_alive, wait_for_subscriber, wait_until
from kobo.services.skills.config import SkillsConfig
from kobo.services.skills.library import SkillLibrary
from kobo.services.skills.service import SkillsService

from .synth import GOALS_M, calibration, make_demo

LABELS = sorted(GOALS_M)[:3]


def _config(tmp_path: Path) -> SkillsConfig:
    cal_dir = tmp_path / "cal" / "s1"
    cal_dir.mkdir(parents=True)
    cal = calibration()
    t = np.arange(cal.shape[0]) / 100.0
    np.savetxt(
        cal_dir / "calibration.csv",
        np.hstack([t[:, None], cal]),
        delimiter=",",
        header="t,x,y,z",
        comments="",
    )
    return SkillsConfig(
        library_path=str(tmp_path / "lib.kobo"),
        demo_log_path=str(tmp_path / "demos.log"),
        calibration_dir=str(tmp_path / "cal"),
    )


def _summary(bus: Bus, timeout_s: float = 10.0) -> m.LibrarySummary:
    """The library's summary, asked again while no queryable answers: a freshly started
    service's liveliness token can reach this client before its queryable's route does."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return bus.query(
                bus.keys.skills_library,
                m.LibraryRequest(),
                timeout_s=max(deadline - time.monotonic(), 0.1),
            )
        except BusError:
            if time.monotonic() >= deadline:
                raise
            time.sleep(0.05)


def test_learn_persist_recognise_restart(router: str, tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    rng = np.random.default_rng(0)
    demos = [
        make_demo(label, rng, noise_m=0.002, demo_id=f"{label}{i}")
        for i in range(4)
        for label in LABELS
    ]
    with running(SkillsService(cfg), router) as svc, client_bus(router) as bus:
        assert wait_for_subscriber(bus, bus.keys.demonstrations)
        bus.publish_raw(bus.keys.demonstrations, b"\x93garbage")  # malformed: counted, dropped
        odd = make_demo("bowl", rng, with_robot=False, demo_id="odd")
        for d in demos:
            bus.publish(bus.keys.demonstrations, to_message(d))
        bus.publish(bus.keys.demonstrations, to_message(odd))  # wrong columns
        assert wait_until(lambda: svc.library.demonstrations == len(demos), timeout_s=20.0)
        assert svc.rejected == 1
        summary = _summary(bus)
        assert summary.demonstrations == len(demos)
        assert summary.components >= len(LABELS)
        assert Path(cfg.library_path).exists() and Path(cfg.demo_log_path).exists()
        assert svc._bus is not None
        assert svc._bus.stats.malformed[bus.keys.demonstrations.key] == 1

        activations: list[m.SkillActivation] = []
        done = threading.Event()

        def on_activation(msg: m.SkillActivation, _key: str) -> None:
            activations.append(msg)
            if msg.state == "done":
                done.set()

        bus.subscribe(bus.keys.activation("s1"), on_activation)
        trajectory = bus.latest(bus.keys.robot_trajectory)
        command: Latest[m.JointTrajectory] = bus.latest(bus.keys.sim_command)
        assert wait_for_subscriber(bus, bus.keys.wrist("s1"))
        motion = make_demo("tomato", rng, noise_m=0.002, rate_hz=60.0)
        rest_before = np.repeat(motion.human[:1], 30, axis=0)
        rest_after = np.repeat(motion.human[-1:], 40, axis=0)
        path = np.concatenate([rest_before, motion.human, rest_after])
        for i, p in enumerate(path):
            bus.publish(
                bus.keys.wrist("s1").with_delivery(EVENT),  # faster than real time: lose nothing
                m.WristPose(
                    subject="s1",
                    stamp_s=100.0 + i / 60.0,
                    position_m=(float(p[0]), float(p[1]), float(p[2])),
                    seq=i,
                ),
            )
        got = trajectory.wait(10.0)
        assert got is not None and got.space == "joint" and got.source == "skills"
        assert got.positions.to_numpy().shape == (cfg.library.trajectory_samples, 7)
        cmd = command.wait(5.0)
        assert isinstance(cmd, m.JointTrajectory)
        assert done.wait(10.0)
        states = [a.state for a in activations]
        assert states[0] == "observing" and "skill" in states and states[-1] == "done"
        skill = [a for a in activations if a.state == "skill"][-1]
        assert skill.skill_id == got.skill_id
        r = skill.responsibilities
        assert r is not None and abs(float(r.to_numpy().sum()) - 1.0) < 1e-9
        components = summary.components

    # Restart: the library is reloaded from the file.
    with running(SkillsService(cfg), router), client_bus(router) as bus:
        again = _summary(bus)
        assert again.components == components and again.demonstrations == len(demos)


def test_logged_but_unsaved_demonstrations_are_replayed(router: str, tmp_path: Path) -> None:
    from kobo.common.persist import append_record

    cfg = _config(tmp_path)
    rng = np.random.default_rng(5)
    for i in range(3):  # a crash after the log append, before the library was saved
        append_record(
            cfg.demo_log_path, m.encode(to_message(make_demo("bowl", rng, demo_id=f"b{i}")))
        )
    with running(SkillsService(cfg), router), client_bus(router) as bus:
        assert _summary(bus).demonstrations == 3
    assert Path(cfg.library_path).exists()


def test_only_the_configured_subjects_are_served(tmp_path: Path) -> None:
    cfg = SkillsConfig(
        library_path=str(tmp_path / "lib.kobo"),
        demo_log_path=str(tmp_path / "demos.log"),
        subjects=("s1",),
    )
    svc = SkillsService(cfg)
    for subject in ("s2", "s1", "s3"):
        pose = m.WristPose(subject=subject, stamp_s=0.0, position_m=(0.5, 0.0, 0.2))
        svc._on_wrist(pose, f"kobo/lab/mocap/{subject}/wrist")
    assert svc._wrist.qsize() == 1
    assert svc._wrist.get_nowait().subject == "s1"


def test_replay_counts_each_rejected_record_once(tmp_path: Path) -> None:
    # A logged demonstration that cannot be learned is consumed exactly once, so that the
    # library's log position stays equal to the number of log records.
    from kobo.common.persist import append_record, read_records

    cfg = _config(tmp_path)
    rng = np.random.default_rng(6)
    demos = [
        make_demo("bowl", rng, demo_id="b0"),
        make_demo("bowl", rng, with_robot=False, demo_id="odd"),  # wrong columns
        make_demo("bowl", rng, demo_id="b1"),
    ]
    for d in demos:
        append_record(cfg.demo_log_path, m.encode(to_message(d)))
    append_record(cfg.demo_log_path, b"\x93garbage")  # undecodable
    svc = SkillsService(cfg)
    svc._load()
    assert svc.rejected == 2
    assert svc.library.demonstrations == 2
    assert svc.library.log_sequence == len(read_records(cfg.demo_log_path)) == 4


def test_wrist_subject_comes_from_the_key(tmp_path: Path) -> None:
    # A payload subject that is no valid key chunk (here empty) must not reach the run
    # loop, where the activation key is built from it.
    cfg = SkillsConfig(
        library_path=str(tmp_path / "lib.kobo"), demo_log_path=str(tmp_path / "demos.log")
    )
    svc = SkillsService(cfg)
    for subject in ("", "a/b"):
        pose = m.WristPose(subject=subject, stamp_s=0.0, position_m=(0.5, 0.0, 0.2))
        svc._on_wrist(pose, "kobo/lab/mocap/s1/wrist")
    assert [svc._wrist.get_nowait().subject for _ in range(2)] == ["s1", "s1"]


def test_people_without_calibration_get_the_default_workspace(router: str, tmp_path: Path) -> None:
    cfg = SkillsConfig(
        library_path=str(tmp_path / "lib.kobo"),
        demo_log_path=str(tmp_path / "demos.log"),
        default_workspace_lower_m=(0.0, -1.0, 0.0),
        default_workspace_upper_m=(2.0, 1.0, 1.0),
    )
    with running(SkillsService(cfg), router) as svc:
        workspace = svc.library.workspace_for("uncalibrated")
        assert workspace is not None
        assert (workspace.lower, workspace.upper) == ((0.0, -1.0, 0.0), (2.0, 1.0, 1.0))


def test_a_default_workspace_must_be_a_box() -> None:
    with pytest.raises(ConfigError, match="must exceed"):
        load_config(SkillsConfig, None, ["default_workspace_upper_m=[0.0, 0.0, 0.0]"])


def test_a_demonstration_is_acknowledged_once_durable_and_bad_ones_refused(
    router: str, tmp_path: Path
) -> None:
    # robot=None with robot_columns set used to crash the learner and lose the queue.
    cfg = _config(tmp_path)
    rng = np.random.default_rng(7)
    good = [make_demo("bowl", rng, demo_id=f"g{i}") for i in range(3)]
    bad = msgspec.structs.replace(to_message(good[0]), demo_id="no-robot", robot=None)
    acks: list[m.DemonstrationAck] = []
    with running(SkillsService(cfg), router) as svc, client_bus(router) as bus:
        bus.subscribe(bus.keys.demonstration_ack, lambda a, _k: acks.append(a))
        assert wait_for_subscriber(bus, bus.keys.demonstrations)
        bus.publish(bus.keys.demonstrations, to_message(good[0]))
        bus.publish(bus.keys.demonstrations, bad)
        bus.publish(bus.keys.demonstrations, to_message(good[1]))
        reply = bus.query(bus.keys.skills_teach, to_message(good[2]), timeout_s=5.0)
        assert reply.accepted and reply.sequence >= 1
        refused = bus.query(bus.keys.skills_teach, bad, timeout_s=5.0)
        assert not refused.accepted and "robot_columns given without robot data" in refused.error
        assert wait_until(lambda: svc.library.demonstrations == 3, timeout_s=10.0)
        assert wait_until(lambda: len(acks) == 5, timeout_s=5.0)
    by_id = {a.demo_id: a for a in acks}
    assert not by_id["no-robot"].accepted and "\n" not in by_id["no-robot"].error
    logged = [a.sequence for a in acks if a.accepted]
    assert sorted(logged) == [1, 2, 3]
    assert len(read_records(cfg.demo_log_path)) == 3  # refused ones never reach the log


def test_a_damaged_library_file_is_moved_aside_and_rebuilt_from_the_log(tmp_path: Path) -> None:
    cfg = _config(tmp_path)
    rng = np.random.default_rng(8)
    svc = SkillsService(cfg)
    svc._load()
    for i in range(4):
        assert svc._receive_demo(make_demo("tomato", rng, demo_id=f"t{i}")).accepted
    while not svc._pending.empty():
        seq, demo = svc._pending.get_nowait()
        svc._learn(demo, seq)
    good = Path(cfg.library_path).read_bytes()
    for damage in (good[: len(good) // 2], b"\x00" * 10, b""):
        Path(cfg.library_path).write_bytes(damage)
        again = SkillsService(cfg)
        # structlog's own capture: what another test configured for output does not matter.
        with structlog.testing.capture_logs() as logs:
            again._load()  # never raises: rebuilt from the log
        assert again.library.demonstrations == 4
        assert SkillLibrary.load(cfg.library_path).demonstrations == 4
        aside = sorted(tmp_path.glob("lib.kobo.corrupt-*"))
        assert aside and any(p.read_bytes() == damage for p in aside)  # kept, not overwritten
        unreadable = [e for e in logs if e["event"] == "skills.library_unreadable"]
        assert unreadable and unreadable[0]["file"] == str(cfg.library_path)


def test_acknowledged_demonstrations_survive_kill_9(router: str, tmp_path: Path) -> None:
    # A real `kobo skills serve` process, killed right after the demonstrations were sent.
    import os
    import signal
    import subprocess
    import sys

    cfg = _config(tmp_path)
    exe = Path(sys.executable).with_name("kobo")
    sets = [
        f"library_path={cfg.library_path}",
        f"demo_log_path={cfg.demo_log_path}",
        f"calibration_dir={cfg.calibration_dir}",
    ]
    cmd = [str(exe), "skills", "serve", "--connect", router]
    for s in sets:
        cmd += ["--set", s]
    rng = np.random.default_rng(9)
    demos = [make_demo(LABELS[i % 3], rng, demo_id=f"d{i}") for i in range(25)]
    acked: list[str] = []
    with client_bus(router) as bus:
        bus.subscribe(
            bus.keys.demonstration_ack,
            lambda a, _k: acked.append(a.demo_id) if a.accepted else None,
        )
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            assert wait_alive(bus, "skills", timeout_s=20.0)
            assert wait_for_subscriber(bus, bus.keys.demonstrations)
            for d in demos:
                bus.publish(bus.keys.demonstrations, to_message(d))
            assert wait_until(lambda: len(acked) >= 5, timeout_s=10.0)
        finally:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        survivors = list(acked)  # acknowledged before the kill
        # the router drops the dead session's token a moment later: until then the token
        # seen would be the old process's, and the query would find no queryable at all
        assert wait_until(lambda: "skills" not in bus.alive_services(), timeout_s=10.0)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            assert wait_alive(bus, "skills", timeout_s=20.0)
            summary = _summary(bus, timeout_s=20.0)
        finally:
            proc.terminate()
            proc.wait(timeout=10)
    assert summary.demonstrations >= len(survivors)
    lib = SkillLibrary.load(cfg.library_path)
    assert lib.mixture is not None
    learned = {i for c in lib.mixture.components for i in c.demo_ids}
    assert set(survivors) <= learned
