"""The bridge's blueprint in the web viewer, in headless Chromium, as a person sees it.

A recording made by the bridge's own mapper and recorder (robot, two people -- one with
shoulder and elbow markers --, goals, particles, planned and adapted paths, belief,
activation, safety, learner) is served by ``rerun --serve-web`` on loopback. The page's
viewer handle must report the blueprint's views (not Rerun's automatic grid) and the
recorded time range; a screenshot is written to ``KOBO_SCREENSHOT`` (default: the test's tmp
folder) for a person to look at.

The page renders with SwiftShader on the CPU (no GPU on these machines): loading the viewer
and its first frames take most of this test's 20-60 s, so it draws as few frames as it can.
"""

from __future__ import annotations

import base64
import os
import shutil
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.keys import Keys
from kobo.common.testing import CHROMIUM, CHROMIUM_ARGS
from kobo.services.bridge.blueprint import VIEW_NAMES, kobo_blueprint
from kobo.services.bridge.mapping import RerunMapper, static_entries
from kobo.services.bridge.recording import Recorder, entity_paths
from kobo.services.bridge.viewer import LiveViewer, free_port
from kobo.services.bridge.viewer_state import STATE_JS, newest_times, view_names

TIMEOUT_MS = 60_000
KEYS = Keys()
T0_S = float(int(time.time()))  # stamps in the future would be taken for bad clocks

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason="Debian chromium is not installed"),
]


def scene(duration_s: float = 3.0) -> list[tuple[m.Message, str, float]]:
    """(message, key, receive time) of a short shared-workspace scene."""
    out: list[tuple[m.Message, str, float]] = []
    goals = np.array([[0.55, 0.35, 0.05], [0.55, -0.35, 0.05], [0.3, 0.45, 0.2]])
    for k, subject in enumerate(("alice", "bob")):
        out.append(
            (
                m.GoalModel(
                    subject=subject,
                    stamp_s=T0_S,
                    means_m=m.NDArray.of(goals + np.array([0.0, 0.0, 0.1 * k])),
                    covariances_m2=m.NDArray.of(np.stack([np.eye(3) * 4e-4] * 3)),
                    supports=m.NDArray.of([5.0, 5.0, 5.0]),
                    goal_ids=(0, 1, 2),
                ),
                KEYS.goals(subject).key,
                T0_S,
            )
        )
    for i in range(int(duration_s * 50)):
        t = i / 50
        now = T0_S + t
        q = (0.3 * np.sin(t), -0.4, 0.0, -2.2 + 0.2 * np.sin(t), 0.0, 1.9, 0.8)
        joint = m.JointState(
            sim_time_s=t,
            stamp_s=now,
            position_rad=tuple(float(v) for v in q),
            velocity_rad_s=(0.0,) * 7,
            ee_position_m=(0.45, 0.1 * np.sin(t), 0.35),
            mode="task",
        )
        out.append((joint, KEYS.sim_joint_state.key, now))
        for k, subject in enumerate(("alice", "bob")):
            wrist = (0.6 - 0.1 * t / duration_s, 0.3 - 0.6 * k + 0.05 * np.sin(3 * t), 0.15)
            pose = m.WristPose(
                subject=subject,
                stamp_s=now,
                position_m=wrist,
                seq=i,
                shoulder_m=(0.95, 0.25, 0.45) if k == 0 else None,  # alice's mocap has more
                elbow_m=(0.8, 0.3, 0.25) if k == 0 else None,  # markers; bob's a wrist only
            )
            out.append((pose, KEYS.wrist(subject).key, now))
            p = np.array([0.6, 0.3, 0.1]) + 0.05 * np.sin(t + k)
            belief = m.GoalBelief(
                subject=subject,
                stamp_s=now,
                probabilities=m.NDArray.of(p / p.sum()),
                goal_ids=(0, 1, 2),
            )
            out.append((belief, KEYS.belief(subject).key, now))
        if i % 5 == 0:
            steps = np.linspace(0.0, 1.0, 15)[None, :, None]
            rng = np.random.default_rng(i)
            particles = np.array([0.6, 0.3, 0.15]) + steps * rng.normal(0, 0.08, (40, 1, 3))
            out.append(
                (
                    m.HumanPrediction(
                        subject="alice",
                        stamp_s=now,
                        times_s=m.NDArray.of(now + np.linspace(0, 1, 15)),
                        particles_m=m.NDArray.of(particles),
                    ),
                    KEYS.prediction("alice").key,
                    now,
                )
            )
            times = np.linspace(0.0, 2.0, 30)
            plan = np.column_stack((0.3 + 0.15 * times, 0.2 - 0.2 * times, 0.3 + 0 * times))
            lifted = plan.copy()
            lifted[:, 2] += 0.08 * np.sin(times * 2)
            out.append(
                (
                    m.RobotTrajectory(
                        source="skills",
                        space="task",
                        times_s=m.NDArray.of(times),
                        positions=m.NDArray.of(plan),
                        stamp_s=now,
                    ),
                    KEYS.adaptation_plan.key,
                    now,
                )
            )
            out.append(
                (
                    m.AdaptedTrajectory(
                        stamp_s=now,
                        mode="combined",
                        times_s=m.NDArray.of(times),
                        positions_m=m.NDArray.of(lifted),
                        min_separation_m=0.25 + 0.1 * np.sin(t),
                        protective_distance_m=0.18,
                        safety="slowed: separation below S_p" if np.sin(t) < -0.5 else "",
                    ),
                    KEYS.adapted_trajectory.key,
                    now,
                )
            )
            r = 0.5 + 0.5 * np.sin(t)
            activation = m.SkillActivation(
                subject="alice",
                stamp_s=now,
                state="skill",
                skill_id=0,
                responsibilities=m.NDArray.of([r, 1 - r]),
                phase=t / duration_s,
            )
            out.append((activation, KEYS.activation("alice").key, now))
        if i % 25 == 0:
            proposal = m.RLProposal(
                episode=1,
                step=i // 25,
                state=0,
                state_description={},
                available_actions=(0, 1),
                action_names=("wait", "grasp"),
                proposed_action=1,
                q_values=(0.0, 1.0),
                advice_values=(0.0, 0.0),
                confidence=0.4 + 0.1 * (i // 25),
                reason="",
                deadline_s=now + 5.0,
                stamp_s=now,
            )
            out.append((proposal, KEYS.learner_proposal.key, now))
    out.sort(key=lambda item: item[2])
    return out


def record_scene(path: Path) -> None:
    mapper = RerunMapper()
    recorder = Recorder(
        "kobo-test", record_path=path, batch_period_s=0.2, blueprint=kobo_blueprint(), compact=True
    )
    recorder.log_static(static_entries())
    for message, key, received_s in scene():
        frame = mapper.map(message, key, received_s)
        if frame is not None:
            recorder.apply(frame)
    recorder.close()
    assert not mapper.stats.invalid


def png_size_and_colours(png: bytes) -> tuple[tuple[int, int], int]:
    """Width, height and a count of distinct colours of an 8-bit RGB(A) PNG."""
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height, depth, colour_type = struct.unpack(">IIBB", png[16:26])
    assert depth == 8 and colour_type in (2, 6)
    channels = 3 if colour_type == 2 else 4
    data, i = b"", 8
    while i < len(png):
        (length,) = struct.unpack(">I", png[i : i + 4])
        kind = png[i + 4 : i + 8]
        if kind == b"IDAT":
            data += png[i + 8 : i + 8 + length]
        i += 12 + length
    raw = zlib.decompress(data)
    stride = width * channels + 1
    # The first pixel of every row (filter byte skipped) is enough to see a varied picture.
    firsts = {raw[r * stride + 1 : r * stride + 1 + channels] for r in range(height)}
    middles = {
        raw[r * stride + 1 + (width // 2) * channels : r * stride + 1 + (width // 2 + 1) * channels]
        for r in range(height)
    }
    return (width, height), len(firsts | middles)


def test_the_blueprint_shows_robot_people_and_panels(tmp_path: Path) -> None:
    from playwright.sync_api import sync_playwright

    record = tmp_path / "scene.rrd"
    record_scene(record)
    assert {"robot/links", "mocap/alice/arm", "perception/bob/goals", "adaptation/safety"} <= (
        entity_paths(record)
    )
    viewer = LiveViewer(web_port=free_port(), grpc_port=free_port(), sources=[str(record)])
    viewer.start(timeout_s=30.0)
    shot = Path(os.environ.get("KOBO_SCREENSHOT", tmp_path / "blueprint.png"))
    try:
        with sync_playwright() as pw:
            browser = pw.chromium.launch(
                executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True
            )
            try:
                page = browser.new_page(viewport={"width": 1024, "height": 576})
                page.goto(viewer.url)
                page.wait_for_function("window._handle !== undefined", timeout=TIMEOUT_MS)
                # Loaded when the viewer holds the whole recorded time range.
                page.wait_for_function(
                    """() => { try { return window._handle.viewer_state().length > 400; }
                               catch (e) { return false; } }""",
                    timeout=TIMEOUT_MS,
                )
                state = b""
                for _ in range(200):  # frames, not time: each evaluate waits for the page
                    _, encoded = page.evaluate(STATE_JS)
                    state = base64.b64decode(encoded)
                    newest = newest_times(state).get("sim_time", 0)
                    if newest >= 2.9e9 and set(VIEW_NAMES) <= view_names(state):
                        break
                    page.evaluate("() => new Promise(r => requestAnimationFrame(r))")
                assert set(VIEW_NAMES) <= view_names(state), view_names(state)
                assert newest_times(state)["sim_time"] >= 2.9e9  # ns: 3 s of sim time
                for _ in range(2):  # let a frame or two draw what was loaded
                    page.evaluate("() => new Promise(r => requestAnimationFrame(r))")
                png = page.screenshot(path=str(shot))
            finally:
                browser.close()
    finally:
        viewer.close()
    (width, height), colours = png_size_and_colours(png)
    assert (width, height) == (1024, 576)
    assert colours > 20  # panels, plots and 3D content, not a blank or loading page
