"""``kobo skills record``: kinesthetic teaching in the sim ("show me", thesis 2.2.3, fig. 2.8).

On a real Panda the teacher guides the arm by hand while the person's wrist is tracked.
Here a second wrist stream stands in for the hand on the robot: while the person's next
motion lasts (segmented like the skills service does), every sample of the guide's wrist
(plus ``offset_m``) is sent to the sim as a ``TaskTarget`` (the sim's IK and ruckig move the
arm), and the sim's joint state at each of the person's samples becomes the robot part.
The coupled :class:`~kobo.common.formats.Demonstration` is taught through the
``skills/teach`` queryable, whose reply comes once the demonstration is durable in the
skills log; then the library learns it at once.

Every way this can go wrong ends in a :class:`RecordError` with one line, and nothing is
sent to the library: a stream that never arrives (the person's, the guide's, the sim's joint
states), a motion that does not start or end before the timeout, a motion too short,
non-finite samples, joint states of the wrong dimension, or a refusal by the service.
"""

from __future__ import annotations

import math
import queue
import threading
import time
from dataclasses import dataclass

import numpy as np

from kobo.common import messages as m
from kobo.common.bus import Bus, BusError
from kobo.common.control import SimControl
from kobo.common.errors import KoboError
from kobo.common.formats import Demonstration, FormatError, to_message
from kobo.common.panda.limits import N_JOINTS
from kobo.services.skills.config import SkillsConfig
from kobo.services.skills.segment import MotionSegmenter

__all__ = ["RecordError", "RecordResult", "record_demonstration"]

ROBOT_COLUMNS = tuple(f"q{i}" for i in range(1, N_JOINTS + 1))
MIN_SAMPLES = 10  # fewer samples cannot carry N = 8 basis weights per dimension


class RecordError(KoboError, RuntimeError):
    """Recording a demonstration failed (one line saying why)."""


@dataclass(frozen=True)
class RecordResult:
    demo_id: str
    samples: int
    duration_s: float
    sequence: int  # the skills log record that holds it
    components: int  # the library's components after learning it
    guide_targets: int  # task targets sent to the sim


def _finite(values: tuple[float, ...] | list[float]) -> bool:
    return all(math.isfinite(v) for v in values)


def record_demonstration(
    bus: Bus,
    human: str,
    guide: str,
    *,
    label: str = "",
    timeout_s: float = 30.0,
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
    config: SkillsConfig | None = None,
    stream_wait_s: float = 5.0,
) -> RecordResult:
    """Record ``human``'s next motion with ``guide`` driving the sim, teach it (module doc)."""
    cfg = config or SkillsConfig()
    keys = bus.keys
    wrists: queue.Queue[m.WristPose] = queue.Queue()
    joints = bus.latest(keys.sim_joint_state)
    recording = threading.Event()
    guide_seen = threading.Event()
    sent = [0]
    guide_error: list[str] = []

    def on_guide(pose: m.WristPose, _key: str) -> None:
        guide_seen.set()
        if not _finite(pose.position_m):
            guide_error.append(f"{guide}'s wrist stream sent a non-finite sample")
            return
        if recording.is_set():
            target = tuple(p + o for p, o in zip(pose.position_m, offset_m, strict=True))
            sent[0] += 1
            bus.publish(
                keys.sim_command,
                m.TaskTarget(position_m=(target[0], target[1], target[2]), command_id=sent[0]),
            )

    bus.subscribe(keys.wrist(human), lambda pose, _key: wrists.put(pose))
    bus.subscribe(keys.wrist(guide), on_guide)
    start = time.monotonic()

    def waited(event_ok: bool, what: str) -> None:
        if not event_ok:
            raise RecordError(f"no {what} within {min(stream_wait_s, timeout_s):g} s")

    waited(
        joints.wait(min(stream_wait_s, timeout_s)) is not None,
        f"joint states from the sim on {keys.sim_joint_state} (is the sim running?)",
    )
    try:
        first = wrists.get(timeout=min(stream_wait_s, timeout_s))
    except queue.Empty:
        first = None
    waited(first is not None, f"samples of {human}'s wrist on {keys.wrist(human)}")
    waited(
        guide_seen.wait(min(stream_wait_s, timeout_s)),
        f"samples of the guide {guide}'s wrist on {keys.wrist(guide)}",
    )
    segmenter = MotionSegmenter(
        cfg.motion_start_speed_m_s,
        cfg.motion_stop_speed_m_s,
        cfg.stop_hold_s,
        cfg.speed_window_s,
        cfg.min_motion_s,
        rest_speed_m_s=cfg.motion_rest_speed_m_s,
        lookback_s=cfg.motion_lookback_s,
        rest_hold_s=cfg.motion_rest_hold_s,
    )
    robot_at: dict[float, tuple[float, ...]] = {}
    pose: m.WristPose | None = first
    event = None
    # The guide's hand moves the robot as a person's would on a real Panda: an operator's
    # action, so control is taken with force (whoever held it) and given back at the end.
    control = SimControl(bus)
    if not control.take(force=True):
        raise RecordError(f"the sim did not grant control of the robot to {bus.service}")
    try:
        while True:
            if pose is None:
                remaining = timeout_s - (time.monotonic() - start)
                if remaining <= 0:
                    what = "end" if segmenter.moving else "start"
                    raise RecordError(f"{human}'s motion did not {what} within {timeout_s:g} s")
                try:
                    pose = wrists.get(timeout=min(remaining, 0.1))
                except queue.Empty:
                    continue
            if guide_error:
                raise RecordError(guide_error[0])
            if not (_finite(pose.position_m) and math.isfinite(pose.stamp_s)):
                raise RecordError(f"{human}'s wrist stream sent a non-finite sample")
            state = joints.get()
            if state is not None:
                if len(state.position_rad) != N_JOINTS or not _finite(state.position_rad):
                    raise RecordError(
                        f"the sim's joint state has {len(state.position_rad)} joints, "
                        f"not {N_JOINTS} finite ones"
                    )
                robot_at[pose.stamp_s] = state.position_rad
            was_moving = segmenter.moving
            event = segmenter.push(pose.stamp_s, pose.position_m)
            pose = None
            if event is not None and event.kind == "start":
                recording.set()
            elif event is not None and event.kind == "end":
                break
            elif was_moving and not segmenter.moving:
                raise RecordError(
                    f"{human}'s motion was too short (under {cfg.min_motion_s:g} s): "
                    "move for longer"
                )
    finally:
        recording.clear()
        control.release()
    assert event is not None
    times = event.times_s
    rows = [robot_at.get(float(t)) for t in times]
    known = [i for i, r in enumerate(rows) if r is not None]
    if len(times) < MIN_SAMPLES or len(known) < MIN_SAMPLES:
        raise RecordError(
            f"{human}'s motion has {len(known)} samples with a robot state, need {MIN_SAMPLES}"
        )
    first_known = known[0]
    robot = np.array(
        [rows[i] if rows[i] is not None else rows[first_known] for i in range(len(rows))]
    )
    demo_id = label or f"{human}-taught-{int(time.time())}"
    try:
        demo = Demonstration(
            times_s=times,
            human=event.positions_m,
            human_columns=("x", "y", "z"),
            robot=robot,
            robot_columns=ROBOT_COLUMNS,
            demo_id=demo_id,
            subject=human,
        )
    except FormatError as exc:
        raise RecordError(str(exc)) from exc
    before = _library(bus)
    try:
        ack = bus.query(keys.skills_teach, to_message(demo), timeout_s=10.0)
    except BusError as exc:
        raise RecordError(f"the skills service did not take the demonstration: {exc}") from exc
    if not ack.accepted:
        raise RecordError(f"the skills service refused {demo_id}: {ack.error}")
    deadline = time.monotonic() + 10.0
    after = before
    while time.monotonic() < deadline:  # learned at once: wait until the summary shows it
        after = _library(bus)
        if after is not None and (before is None or after.demonstrations > before.demonstrations):
            break
        time.sleep(0.02)
    return RecordResult(
        demo_id=demo_id,
        samples=int(times.size),
        duration_s=float(times[-1] - times[0]),
        sequence=ack.sequence,
        components=0 if after is None else after.components,
        guide_targets=sent[0],
    )


def _library(bus: Bus) -> m.LibrarySummary | None:
    try:
        return bus.query(bus.keys.skills_library, m.LibraryRequest(), timeout_s=2.0)
    except BusError:
        return None
