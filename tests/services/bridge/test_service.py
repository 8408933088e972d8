"""The bridge over a real in-process router: bus messages end up in a complete .rrd."""

from __future__ import annotations

import contextlib
import functools
import math
import subprocess
import tempfile
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from kobo.common import messages as m
from kobo.common.bus import BusStats
from kobo.common.keys import EVENT
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.services.bridge.config import BridgeConfig
from kobo.services.bridge.mapping import SIM_TIMELINE, WALL_TIMELINE
from kobo.services.bridge.recording import RecordingError, entity_paths, partial_path
from kobo.services.bridge.service import BridgeService
from kobo.services.bridge.viewer import free_port, private_env, rerun_binary

NOW_S = 1_800_000_000.0


@contextlib.contextmanager
def proxy_client(grpc_url: str, saved: Path) -> Iterator[None]:
    """A second client of the viewer's gRPC proxy (a late viewer), saving what it is sent."""
    with tempfile.TemporaryDirectory() as config_home:
        client = subprocess.Popen(
            [
                *(str(rerun_binary()), "--save", str(saved), "--connect", grpc_url),
                *("--bind", "127.0.0.1", "--port", str(free_port())),
            ],
            env=private_env(Path(config_home)),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            yield
        finally:
            client.terminate()
            client.wait(timeout=10)


def test_bus_messages_are_recorded(router: str, tmp_path: Path) -> None:
    record = tmp_path / "session.rrd"
    service = BridgeService(BridgeConfig(record_path=str(record)))
    published = 0
    with running(service, router) as bridge, client_bus(router, "tx") as bus:
        keys = bus.keys
        assert wait_for_subscriber(bus, keys.wrist("alice"))
        for i in range(60):
            for subject in ("alice", "bob"):
                pose = m.WristPose(
                    subject=subject, stamp_s=NOW_S + i / 150, position_m=(0.1, 0.2, 0.3), seq=i
                )
                bus.publish(keys.wrist(subject).with_delivery(EVENT), pose)  # count every one
                published += 1
        for i in range(80):
            state = m.JointState(
                sim_time_s=i / 200,
                stamp_s=NOW_S + i / 200,
                position_rad=(0.0,) * 7,
                velocity_rad_s=(0.0,) * 7,
            )
            bus.publish(keys.sim_joint_state.with_delivery(EVENT), state)
            published += 1
        belief = m.GoalBelief(
            subject="alice", stamp_s=NOW_S, probabilities=m.NDArray.of(np.array([0.4, 0.6]))
        )
        bus.publish(keys.belief("alice").with_delivery(EVENT), belief)
        bus.publish(keys.sim_events, m.TaskEvent(name="grasp", stamp_s=NOW_S))
        published += 2
        bus.publish_raw(keys.sim_command, b"\xff garbage")
        bus.publish_raw(keys.sim_events, b'{"type": "no_such_message@1"}')
        stats = bridge.bus_stats
        assert stats is not None
        assert wait_until(
            lambda: bridge.processed >= published and stats.total_malformed() >= 2,
            timeout_s=10.0,
        )
        malformed = dict(stats.malformed)
    assert malformed == {keys.sim_command.key: 1, keys.sim_events.key: 1}
    assert record.is_file() and not partial_path(record).exists()
    found = entity_paths(record)
    expected = {
        "mocap/alice/wrist",
        "mocap/alice/trail",
        "mocap/bob/wrist",
        "robot/ee",
        "robot/ee_path",
        "perception/alice/belief",
        "robot/links",
        "task/events",
        "bridge/malformed",
        "robot/joint_state",
    }
    assert expected <= found, sorted(expected - found)
    rows = {"/mocap/alice/wrist": 0, "/robot/joint_state": 0}
    for chunk in rr.chunk.RrdReader(record).stream().to_chunks():
        if chunk.entity_path in rows and not chunk.is_static:  # static: colours, once
            rows[chunk.entity_path] += chunk.num_rows
    # Every wrist sample; joint state decimated from 200 Hz to the default 50 Hz.
    assert rows == {"/mocap/alice/wrist": 60, "/robot/joint_state": 20}
    store = rr.chunk.RrdReader(record).store()
    timelines = {column.name for column in store.schema().index_columns()}
    assert {WALL_TIMELINE, SIM_TIMELINE} <= timelines


def test_the_bridge_needs_a_sink() -> None:
    with pytest.raises(ValueError, match="record path"):
        BridgeService(BridgeConfig())


def safe_paths(path: Path) -> set[str]:
    try:
        return entity_paths(path)
    except RecordingError:  # not written yet, or caught mid-write
        return set()


def test_live_viewer_gets_the_stream(router: str, tmp_path: Path) -> None:
    config = BridgeConfig(
        serve=True, web_port=free_port(), grpc_port=free_port(), record_path=str(tmp_path / "a.rrd")
    )
    with running(BridgeService(config), router) as bridge, client_bus(router, "tx") as bus:
        assert bridge.url is not None and bridge.viewer is not None
        with urllib.request.urlopen(bridge.url, timeout=5) as page:
            assert page.status == 200
        assert wait_for_subscriber(bus, bus.keys.wrist("carol"))
        pose = m.WristPose(subject="carol", stamp_s=NOW_S, position_m=(0.0, 0.1, 0.2))
        bus.publish(bus.keys.wrist("carol").with_delivery(EVENT), pose)
        assert wait_until(lambda: bridge.processed >= 1, timeout_s=10.0)
        # A second client of the viewer's gRPC proxy (which buffers for late viewers)
        # saves what it was sent.
        saved = tmp_path / "from_proxy.rrd"
        with proxy_client(bridge.viewer.grpc_url, saved):
            assert wait_until(
                lambda: "mocap/carol/wrist" in safe_paths(saved), timeout_s=20.0, poll_s=0.1
            )
    assert "mocap/carol/wrist" in entity_paths(tmp_path / "a.rrd")


def handled(bridge: BridgeService, stats: BusStats, n: int) -> bool:
    return bridge.processed + stats.total_malformed() >= n


def test_hostile_values_and_a_restart_lose_nothing(router: str, tmp_path: Path) -> None:
    # Issue 11: stamp 1e12, sim time inf or NaN ended the bridge (34 exits in a fuzz run),
    # and each restart overwrote the recording.
    record = tmp_path / "kobo.rrd"
    hostile: list[m.JointState | m.TaskEvent] = [
        m.JointState(
            sim_time_s=sim_s, stamp_s=stamp_s, position_rad=(0.0,) * 7, velocity_rad_s=(0.0,) * 7
        )
        for sim_s, stamp_s in [(math.inf, 1e12), (math.nan, math.nan), (1e300, -math.inf)]
    ] + [m.TaskEvent(name="after", stamp_s=NOW_S)]
    for run in range(2):
        service = BridgeService(BridgeConfig(record_path=str(record)))
        with running(service, router) as bridge, client_bus(router, "tx") as bus:
            assert wait_for_subscriber(bus, bus.keys.sim_joint_state)
            for message in hostile:
                if isinstance(message, m.TaskEvent):
                    bus.publish(bus.keys.sim_events.with_delivery(EVENT), message)
                else:
                    bus.publish(bus.keys.sim_joint_state.with_delivery(EVENT), message)
            stats = bridge.bus_stats
            assert stats is not None
            # (The bus may reject some of these on decode once messages declare limits; the
            # bridge must survive those that it lets through.)
            done = functools.partial(handled, bridge, stats, len(hostile))
            assert wait_until(done, timeout_s=10.0)
            assert bridge.errors == 0
        assert "task/events" in entity_paths(record)  # the message after them got through
        if run == 0:
            first = record.stat().st_size
    kept = [p for p in tmp_path.iterdir() if p.name != record.name]
    assert len(kept) == 1 and kept[0].stat().st_size == first  # the first run's, untouched


def stamps_and_paths(path: Path, entity: str) -> tuple[list[int], set[str]]:
    """Wall times (ns) of the rows on ``entity`` and every entity path, in one read of a
    file perhaps still being written (([], set()) when it cannot be read yet)."""
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", rr.error_utils.RerunWarning)
            chunks = list(rr.chunk.RrdReader(path).stream().to_chunks())
    except (OSError, ValueError, RuntimeError):
        return [], set()
    stamps: list[int] = []
    for chunk in chunks:
        if chunk.entity_path == entity and not chunk.is_static:
            stamps += chunk.to_record_batch().column(WALL_TIMELINE).cast("int64").to_pylist()
    return sorted(stamps), {chunk.entity_path.lstrip("/") for chunk in chunks}


def test_the_live_view_gets_view_rates_while_the_file_keeps_every_sample(
    router: str, tmp_path: Path
) -> None:
    # 150 Hz of wrist poses (stamps 1/150 s apart): every one into the file, the viewer's
    # own stream at the view rate (30 Hz), on the same recording.
    config = BridgeConfig(
        serve=True, web_port=free_port(), grpc_port=free_port(), record_path=str(tmp_path / "a.rrd")
    )
    assert config.live_mapping.wrist_rate_hz == 30.0 and config.mapping.wrist_rate_hz == 0.0
    n = 150
    base_s = float(int(time.time()))  # live stamps: a stamp far from the present is restamped
    with running(BridgeService(config), router) as bridge, client_bus(router, "tx") as bus:
        assert bridge.viewer is not None and bridge.live_recorder is not None
        key = bus.keys.wrist("dana").with_delivery(EVENT)
        assert wait_for_subscriber(bus, bus.keys.wrist("dana"))
        for i in range(n):
            pose = m.WristPose(
                subject="dana", stamp_s=base_s + i / 150.0, position_m=(0.0, 0.1, 0.2)
            )
            bus.publish(key, pose)
        last_ns = round(1e9 * (base_s + (n - 1) / 150.0))
        assert wait_until(lambda: bridge.processed >= n, timeout_s=20.0)
        saved = tmp_path / "from_proxy.rrd"
        with proxy_client(bridge.viewer.grpc_url, saved):
            # 30 Hz on the stream's own clock: the gate passes the sample at 29/30 s.
            live_last_ns = round(1e9 * (base_s + 145 / 150.0))
            seen: list[tuple[list[int], set[str]]] = []

            def has_the_last_sample() -> bool:
                seen[:] = [stamps_and_paths(saved, "/mocap/dana/wrist")]
                return live_last_ns in seen[0][0]

            assert wait_until(has_the_last_sample, timeout_s=30.0, poll_s=0.2)
            live, live_paths = seen[0]
    recorded, _ = stamps_and_paths(tmp_path / "a.rrd", "/mocap/dana/wrist")
    assert len(recorded) == n and recorded[-1] == last_ns
    assert len(live) == 30  # 1 s of samples at 30 Hz
    assert set(live) <= set(recorded)
    # What no view of the blueprint shows stays out of the live stream, not out of the file.
    assert "bridge/received" in entity_paths(tmp_path / "a.rrd")
    assert not any(path.startswith("bridge/") for path in live_paths), live_paths


def test_a_stop_without_budget_left_keeps_the_whole_uncompacted_recording(
    router: str, tmp_path: Path
) -> None:
    # The stop budget spent before the compaction (a SIGKILL would follow): the file is
    # complete (the bridge logs bridge.not_compacted naming `kobo compact`), nothing
    # half-written is left beside it.
    record = tmp_path / "late.rrd"
    config = BridgeConfig(record_path=str(record), stop_budget_s=1e-3)
    with running(BridgeService(config), router) as bridge, client_bus(router, "tx") as bus:
        assert wait_for_subscriber(bus, bus.keys.wrist("erin"))
        pose = m.WristPose(subject="erin", stamp_s=NOW_S, position_m=(0.0, 0.1, 0.2))
        bus.publish(bus.keys.wrist("erin").with_delivery(EVENT), pose)
        assert wait_until(lambda: bridge.processed >= 1, timeout_s=10.0)
    assert bridge.recorder is not None and bridge.recorder.compacted is None
    assert "mocap/erin/wrist" in entity_paths(record)
    assert not record.with_name(record.name + ".compacting").exists()
    assert not partial_path(record).exists()
