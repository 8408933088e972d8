"""Whole-bus record and replay in MCAP: plain-reader layout, determinism, damaged files."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest
from click.testing import CliRunner

from kobo.cli.record import McapFormatError, McapRecorder, read_mcap, replay, replay_file, summary
from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.keys import EVENT
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.scenarios.pickplace import LAYOUT
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.service import PerceptionService
from tests.services.perception.synthetic import reach_and_stop

WAYPOINTS = np.array([LAYOUT.position(g) for g in ("A", "D", "B", "C")])
TIMEOUT_S = 10.0


def _pose(t: float, x: np.ndarray) -> m.WristPose:
    return m.WristPose(
        subject="alice", stamp_s=t, position_m=(float(x[0]), float(x[1]), float(x[2]))
    )


def _perceived(bus: Bus) -> tuple[list[m.GoalModel], list[m.GoalBelief]]:
    goals: list[m.GoalModel] = []
    beliefs: list[m.GoalBelief] = []
    bus.subscribe(bus.keys.goals("alice"), lambda g, _k: goals.append(g))
    bus.subscribe(bus.keys.belief("alice"), lambda b, _k: beliefs.append(b))
    return goals, beliefs


def _lockstep(beliefs: list[m.GoalBelief], stamp_s: float) -> None:
    """Wait for the belief of the frame stamped ``stamp_s``: newest-wins drops nothing then."""
    assert wait_until(lambda: bool(beliefs) and beliefs[-1].stamp_s >= stamp_s, TIMEOUT_S)


def _content(goals: list[m.GoalModel]) -> list[bytes]:
    # A goal model's stamp is the wall clock of its publication; its content is the model.
    return [m.encode(msgspec.structs.replace(g, stamp_s=0.0)) for g in goals]


def test_a_recorded_session_replays_into_a_fresh_perception_service_identically(
    router: str, tmp_path: Path
) -> None:
    times, noisy, _ = reach_and_stop(WAYPOINTS, noise_m=0.01, seed=2)
    times, noisy = times[:900], noisy[:900]  # two reaches and stops: goals and beliefs
    path = tmp_path / "session.mcap"
    first = PerceptionServiceConfig(state_dir=str(tmp_path / "a"), prediction_rate_hz=20.0)
    with (
        running(PerceptionService(first), router),
        client_bus(router, service="mocap") as mocap,
        client_bus(router, service="record") as recording_bus,
    ):
        recorder = McapRecorder(path, "lab")
        recorder.attach(recording_bus)
        goals, beliefs = _perceived(mocap)
        key = mocap.keys.wrist("alice").with_delivery(EVENT)
        assert wait_for_subscriber(mocap, key)
        for t, x in zip(times, noisy, strict=True):
            mocap.publish(key, _pose(float(t), x))
            _lockstep(beliefs, float(t))
        expected = mocap.keys.belief("alice").key
        assert wait_until(lambda: recorder.counts.get(expected, 0) == len(beliefs), TIMEOUT_S)
        recorder.close()
    assert goals and len(beliefs) == len(times)

    # The plain mcap reader lists a channel per key, named by the message tag.
    layout = summary(path)
    assert layout["kobo/lab/mocap/alice/wrist"] == {"wrist_pose@1": len(times)}
    assert layout["kobo/lab/perception/alice/belief"] == {"goal_belief@1": len(beliefs)}
    assert "goal_model@1" in layout["kobo/lab/perception/alice/goals"]

    second = PerceptionServiceConfig(state_dir=str(tmp_path / "b"), prediction_rate_hz=20.0)
    with running(PerceptionService(second), router), client_bus(router, service="cmp") as bus:
        again_goals, again_beliefs = _perceived(bus)
        assert wait_for_subscriber(bus, bus.keys.wrist("alice"))
        sent = replay_file(
            bus,
            path,
            expr="mocap/**",
            timed=False,
            after=lambda r: _lockstep(again_beliefs, m.decode(r.payload, m.WristPose).stamp_s),
        )
        assert sent == {"kobo/lab/mocap/alice/wrist": len(times)}
        assert wait_until(lambda: len(again_goals) >= len(goals), TIMEOUT_S)
    assert [m.encode(b) for b in again_beliefs] == [m.encode(b) for b in beliefs]
    assert _content(again_goals) == _content(goals)


def _written(path: Path, n: int) -> None:
    recorder = McapRecorder(path, "lab", chunk_size=2048)  # many chunks
    for i in range(n):
        pose = m.WristPose(subject="alice", stamp_s=i / 150, position_m=(0.1 * i, 0.0, 0.0), seq=i)
        recorder.on_sample("kobo/lab/mocap/alice/wrist", m.encode(pose), "mocap")
    recorder.close()


def test_a_truncated_file_replays_up_to_the_damage_and_names_the_offset(tmp_path: Path) -> None:
    path = tmp_path / "cut.mcap"
    _written(path, 2000)
    assert len(list(read_mcap(path))) == 2000
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    got = []
    with pytest.raises(McapFormatError) as info:
        for item in read_mcap(path):
            got.append(m.decode(item.payload, m.WristPose).seq)
    assert 0 < len(got) < 2000 and got == list(range(len(got)))  # in order, up to the cut
    assert info.value.messages == len(got)
    assert 0 < info.value.offset <= len(data) // 2
    assert f"at byte {info.value.offset}" in str(info.value) and "\n" not in str(info.value)


def test_a_corrupt_file_is_a_one_line_error_of_kobo_replay(router: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.mcap"
    _written(path, 500)
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = b"\xff" * 64  # damage a chunk in the middle
    path.write_bytes(bytes(data))
    with client_bus(router, service="listener") as bus:
        got = bus.queue(bus.keys.wrist("alice"), maxsize=10_000)
        result = CliRunner().invoke(
            replay, [str(path), "--speed", "100", "--connect", router], catch_exceptions=False
        )
        assert result.exit_code == 1
        line = result.output.strip().splitlines()[-1]
        assert line.startswith("Error: ") and "truncated or corrupt at byte" in line
        sent = int(result.output.split("replayed ")[1].split()[0])
        assert 0 < sent < 500
        assert wait_until(lambda: len(got) == sent, TIMEOUT_S)


def test_a_restarted_recorder_keeps_the_earlier_recording(tmp_path: Path) -> None:
    path = tmp_path / "bus.mcap"
    _written(path, 30)
    _written(path, 5)  # `kobo up --mcap` restarted the recorder
    kept = sorted(p for p in tmp_path.iterdir() if p != path)
    assert len(kept) == 1 and kept[0].suffix == ".mcap"
    assert summary(kept[0]) == {"kobo/lab/mocap/alice/wrist": {"wrist_pose@1": 30}}
    assert summary(path) == {"kobo/lab/mocap/alice/wrist": {"wrist_pose@1": 5}}
