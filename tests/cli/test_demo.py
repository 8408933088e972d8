"""`kobo demo`, the main job, end to end: every service up, recording with the key streams."""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from kobo.common.testing import free_endpoint
from kobo.scenarios.robot_tasks import skill_names
from kobo.services.bridge import entity_paths

KOBO = str(Path(sys.executable).parent / "kobo")


@pytest.mark.slow
def test_demo_exits_zero_and_records_wrist_and_joint_state(tmp_path: Path) -> None:
    record = tmp_path / "demo" / "kobo.rrd"
    mcap = tmp_path / "demo" / "bus.mcap"
    command = [KOBO, "demo", "--duration", "6", "--listen", free_endpoint()]
    command += ["--record", str(record), "--mcap", str(mcap)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Kobo demo" in result.stdout
    paths = entity_paths(record)
    assert any(p.startswith("mocap/") and p.endswith("/wrist") for p in paths)
    assert any(p.startswith("robot/joint_state") for p in paths)
    assert (record.parent / "logs" / "sim.log").exists()
    # The whole bus, readable with the plain mcap reader: a channel per key, named by tag.
    from kobo.cli.record import summary

    channels = summary(mcap)
    assert channels["kobo/lab/mocap/subject1/wrist"]["wrist_pose@1"] > 0
    assert channels["kobo/lab/sim/joint_state"]["joint_state@1"] > 0
    assert channels["kobo/lab/learner/decision"]["rl_decision@1"] > 0
    assert any(k.startswith("kobo/lab/skills/") and k.endswith("/activation") for k in channels)


@pytest.mark.slow
def test_the_assist_phase_executes_adapted_skills_taught_by_a_simulated_teacher(
    tmp_path: Path,
) -> None:
    """One bounded run of the assistive session (the 60 s figures are in the report)."""
    record = tmp_path / "demo" / "kobo.rrd"
    command = [KOBO, "demo", "--phases", "assist", "--duration", "12", "--json"]
    command += ["--listen", free_endpoint(), "--record", str(record)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stdout + result.stderr
    summary = json.loads(result.stdout)  # one JSON object, nothing else on stdout
    assist = summary["assist"]
    assert assist["skill_executions"] >= 1 and assist["teacher_inputs"] > 0
    # every skill went through the adaptation service (the last may still be on its way)
    assert assist["adapted_plans"] >= assist["skill_executions"] - 1
    # Body to body, measured from the joint states and the wrist stream. Its value in a
    # live session depends on how late the services run on a loaded machine: the safety
    # figures are the sim-time benchmark's (kobo bench sharedspace); here it must be measured.
    assert assist["min_separation_m"] is not None and math.isfinite(assist["min_separation_m"])
    assert isinstance(assist["contacts"], int) and assist["contacts"] >= 0
    assert assist["min_separation_m"] > 0 or assist["contacts"] >= 1  # one story
    assert set(assist["skills"]) <= set(skill_names("sorting"))


def test_demo_refuses_unknown_phases() -> None:
    result = subprocess.run(
        [KOBO, "demo", "--phases", "salad,dance"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "unknown phase(s) dance" in result.stderr


def test_demo_refuses_a_bad_duration() -> None:
    result = subprocess.run(
        [KOBO, "demo", "--duration", "0"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "--duration must be positive" in result.stderr


def _children_of(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (from /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:  # the process ended while we looked
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.slow
def test_sigterm_stops_the_demo_and_its_children(tmp_path: Path) -> None:
    record = tmp_path / "demo" / "kobo.rrd"
    command = [KOBO, "demo", "--duration", "120", "--scenario", "salad", "--only", "sim"]
    command += ["--listen", free_endpoint(), "--record", str(record)]
    demo = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    children: list[int] = []
    try:
        assert demo.stderr is not None
        for line in demo.stderr:  # wait for the event, not for a time
            if "demo.phase" in line:
                break
        children = _children_of(demo.pid)
        assert len(children) >= 3  # sim, bridge, injector
        demo.send_signal(signal.SIGTERM)
        assert demo.wait(timeout=60) == 128 + signal.SIGTERM
        alive = [pid for pid in children if Path(f"/proc/{pid}").exists()]
        assert alive == [], f"children left running: {alive}"
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
        if demo.stderr is not None:
            demo.stderr.close()
        for pid in children:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(pid, signal.SIGKILL)


def test_the_assist_phase_points_adaptation_at_the_learners_skill_library(tmp_path: Path) -> None:
    """Adaptation executes the learner's skills by name: both read the one library file."""
    from kobo.cli.demo import DemoPlan, service_config
    from kobo.services.adaptation.config import AdaptationConfig
    from kobo.services.adaptation.service import load_task_library
    from kobo.services.graph import nodes
    from kobo.services.learner.config import LearnerConfig

    plan = DemoPlan(tmp_path, tmp_path / "kobo.rrd", "assist", 0, 0)
    by_name = {n.name: n for n in nodes()}
    # Adaptation starts with the other services, before the assist phase.
    adaptation = service_config(by_name["adaptation"], plan)
    learner = service_config(by_name["learner"], plan, assist=True)
    assert isinstance(adaptation, AdaptationConfig) and isinstance(learner, LearnerConfig)
    assert adaptation.skill_library_path == learner.skill_library_path == str(plan.skill_library)
    assert set(skill_names("sorting")) <= set(load_task_library(adaptation.skill_library_path))
    # A demo without the assist phase keeps the adaptation service's defaults.
    salad = DemoPlan(tmp_path, tmp_path / "kobo.rrd", "salad", 0, 0)
    assert service_config(by_name["adaptation"], salad) is None
