"""Messages per second the Rerun bridge sustains, against the raw decode cost as baseline.

Streams (the load the bridge must keep up with): wrist poses of 3 subjects at 150 Hz each,
interleaved with joint states at 200 Hz -- 650 messages per second of stream time.

Rows, each on the same encoded messages, one thread, BLAS pinned to one thread:

- ``decode`` (baseline): ``msgspec`` decoding with the :data:`Message` union, what the Bus
  does on zenoh's thread for every payload;
- ``decode + map``: plus :class:`RerunMapper` (decimation, trails, archetype building);
- ``decode + map + log``: plus :class:`Recorder` writing to an ``.rrd`` file one ``log``
  call per entry (the bridge before batching), with the default decimation (joint state at
  50 Hz, trails at 15 Hz) and without any (every joint state and trail logged);
- ``decode + map + columns``: the bridge's default, rows gathered per entity and sent with
  ``send_columns`` every ``batch_period_s``.

``headroom`` is sustained rate / 650 msg/s; ``core at load`` the fraction of one core the
bridge needs for the real streams.

A second table runs the whole service end to end: the same streams published at their real
rates through an in-process zenoh router to a running :class:`BridgeService` recording to a
file. Its baseline is what was published: delivered should equal it with nothing dropped;
it also gives the largest backlog in the bridge's queue and how long after the last
publish the bridge had taken everything off its queue.

    .venv/bin/python benchmarks/bridge_throughput.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
from threadpoolctl import threadpool_limits

from kobo.common import messages as m
from kobo.common.keys import Keys, Topic
from kobo.common.logs import configure_logging
from kobo.common.testing import (
    client_bus,
    in_process_router,
    running,
    wait_for_subscriber,
    wait_until,
)
from kobo.services.bridge.config import BridgeConfig, MappingConfig
from kobo.services.bridge.mapping import RerunMapper
from kobo.services.bridge.recording import Recorder, entity_paths
from kobo.services.bridge.service import BridgeService

SUBJECTS = ("alice", "bob", "carol")
WRIST_HZ = 150.0
JOINT_HZ = 200.0
LOAD_MSG_S = len(SUBJECTS) * WRIST_HZ + JOINT_HZ
T0_S = 1_800_000_000.0


def stream(duration_s: float) -> list[tuple[bytes, str]]:
    """Encoded (payload, key) pairs of ``duration_s`` seconds of the load, in time order."""
    return [(payload, topic.key) for _, payload, topic in timed_stream(duration_s)]


def timed_stream(duration_s: float) -> list[tuple[float, bytes, Topic[Any]]]:
    """(due time from start, payload, topic) of ``duration_s`` seconds of the load."""
    keys = Keys()
    timed: list[tuple[float, bytes, Topic[Any]]] = []
    for k, subject in enumerate(SUBJECTS):
        for i in range(int(duration_s * WRIST_HZ)):
            t = i / WRIST_HZ
            pose = m.WristPose(
                subject=subject,
                stamp_s=T0_S + t,
                position_m=(0.3 + 0.1 * k, 0.2 * t % 0.5, 0.1),
                seq=i,
            )
            timed.append((t, m.encode(pose), keys.wrist(subject)))
    for i in range(int(duration_s * JOINT_HZ)):
        t = i / JOINT_HZ
        state = m.JointState(
            sim_time_s=t,
            stamp_s=T0_S + t,
            position_rad=tuple(0.1 * j + 0.01 * t for j in range(7)),
            velocity_rad_s=(0.01,) * 7,
            acceleration_rad_s2=(0.0,) * 7,
            ee_position_m=(0.4, 0.0, 0.5 + 0.01 * t),
            mode="task",
        )
        timed.append((t, m.encode(state), keys.sim_joint_state))
    timed.sort(key=lambda item: item[0])
    return timed


def end_to_end(duration_s: float, folder: Path) -> dict[str, float]:
    """Publish the streams at real rate through a router; what the bridge made of them."""
    timed = timed_stream(duration_s)
    keys = Keys()
    record = folder / "e2e.rrd"
    max_backlog = 0
    service = BridgeService(BridgeConfig(record_path=str(record)))
    with (
        in_process_router() as endpoint,
        client_bus(endpoint, "bench") as bus,
        running(service, endpoint) as bridge,
    ):
        assert wait_for_subscriber(bus, keys.sim_joint_state, timeout_s=10.0)
        queue = bridge._queue
        assert queue is not None
        start_s = time.perf_counter()
        for due_s, payload, key in timed:
            delay_s = start_s + due_s - time.perf_counter()
            if delay_s > 0:
                time.sleep(delay_s)  # pacing the publisher at the streams' real rate
            bus.publish_raw(key, payload)
            max_backlog = max(max_backlog, len(queue))
        published_s = time.perf_counter()
        wait_until(lambda: bridge.processed >= len(timed), timeout_s=30.0)
        drained_s = time.perf_counter()
        dropped, processed = queue.dropped, bridge.processed
    found = entity_paths(record)
    assert "mocap/alice/wrist" in found and "robot/joint_state/q1" in found
    return {
        "published": float(len(timed)),
        "delivered": float(processed),
        "dropped": float(dropped),
        "max_backlog": float(max_backlog),
        "late_s": drained_s - published_s,
        "rate_msg_s": len(timed) / (published_s - start_s),
    }


def rate(run: Callable[[], None], n: int, repeats: int) -> float:
    """Best-of-``repeats`` messages per second of ``run`` (which handles ``n`` messages)."""
    best_s = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        best_s = min(best_s, time.perf_counter() - start)
    return n / best_s


TARGET_HEADROOM = 2.0  # the default path sustains at least twice the load on one core


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 s of streams, 2 repeats")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    configure_logging(level="warning")
    duration_s, repeats = (2.0, 2) if args.quick else (10.0, 3)
    payloads = stream(duration_s)
    n = len(payloads)
    decoder = msgspec.msgpack.Decoder(m.Message)
    now_s = T0_S

    def decode_only() -> None:
        for payload, _ in payloads:
            decoder.decode(payload)

    def decode_map(config: MappingConfig) -> Callable[[], None]:
        def run() -> None:
            mapper = RerunMapper(config)
            for payload, key in payloads:
                mapper.map(decoder.decode(payload), key, now_s)

        return run

    frames_logged: dict[str, int] = {}
    sizes: dict[str, int] = {}

    def decode_map_log(
        config: MappingConfig, name: str, folder: Path, batch_period_s: float = 0.0
    ) -> Callable[[], None]:
        def run() -> None:
            mapper = RerunMapper(config)
            path = folder / f"{name}.rrd"
            path.unlink(missing_ok=True)  # (a Recorder would keep the previous repeat's file)
            recorder = Recorder("kobo-bench", record_path=path, batch_period_s=batch_period_s)
            for payload, key in payloads:
                frame = mapper.map(decoder.decode(payload), key, now_s)
                if frame is not None:
                    recorder.apply(frame)
            recorder.close()  # the flush is part of the cost
            frames_logged[name] = recorder.frames
            sizes[name] = path.stat().st_size

        return run

    default = MappingConfig()
    full = MappingConfig(joint_state_rate_hz=0.0, trail_rate_hz=0.0)
    rows: list[tuple[str, float, Any]] = []
    with threadpool_limits(1), tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows.append(("decode (baseline)", rate(decode_only, n, repeats), None))
        rows.append(("decode + map (default)", rate(decode_map(default), n, repeats), None))
        rows.append(("decode + map (no decimation)", rate(decode_map(full), n, repeats), None))
        log_default = decode_map_log(default, "default", folder)
        rows.append(("decode + map + log (default)", rate(log_default, n, repeats), "default"))
        log_full = decode_map_log(full, "full", folder)
        rows.append(("decode + map + log (no decimation)", rate(log_full, n, repeats), "full"))
        batched = decode_map_log(default, "batched", folder, BridgeConfig().batch_period_s)
        rows.append(("decode + map + columns (default)", rate(batched, n, repeats), "batched"))

    baseline = rows[0][1]
    with tempfile.TemporaryDirectory() as tmp:
        e2e = end_to_end(duration_s, Path(tmp))
    default_rate = dict((name, msg_s) for name, msg_s, _ in rows)[
        "decode + map + columns (default)"
    ]
    ok = default_rate / LOAD_MSG_S >= TARGET_HEADROOM and e2e["dropped"] == 0
    verdict = "PASS" if ok else "FAIL"
    if args.json:
        figures = {
            "load_msg_s": LOAD_MSG_S,
            "paths": {
                name: {"msg_s": msg_s, "headroom": msg_s / LOAD_MSG_S} for name, msg_s, _ in rows
            },
            "end_to_end": e2e,
            "target": {"headroom": TARGET_HEADROOM, "dropped": 0},
            "verdict": verdict,
        }
        print(json.dumps(figures, indent=2))
        return 0 if ok else 1
    print(
        f"bridge throughput: {n} messages = {duration_s:g} s of {len(SUBJECTS)} wrist streams "
        f"x {WRIST_HZ:g} Hz + joint state {JOINT_HZ:g} Hz (load {LOAD_MSG_S:g} msg/s), "
        f"best of {repeats}"
    )
    header = (
        f"{'path':<36} {'msg/s':>10} {'us/msg':>8} {'x decode':>9} {'headroom':>9} "
        f"{'core at load':>13} {'frames':>7} {'rrd KiB/s':>10}"
    )
    print(header)
    print("-" * len(header))
    for name, msg_s, variant in rows:
        frames = f"{frames_logged[variant]}" if variant else "-"
        size = f"{sizes[variant] / 1024 / duration_s:.0f}" if variant else "-"
        print(
            f"{name:<36} {msg_s:>10.0f} {1e6 / msg_s:>8.1f} {baseline / msg_s:>9.1f} "
            f"{msg_s / LOAD_MSG_S:>9.1f} {LOAD_MSG_S / msg_s:>13.1%} {frames:>7} {size:>10}"
        )

    print()
    print(f"end to end through a router, {duration_s:g} s at {e2e['rate_msg_s']:.0f} msg/s:")
    header = (
        f"{'published':>10} {'delivered':>10} {'queue dropped':>14} {'max backlog':>12} "
        f"{'written after last publish':>27}"
    )
    print(header)
    print("-" * len(header))
    print(
        f"{e2e['published']:>10.0f} {e2e['delivered']:>10.0f} {e2e['dropped']:>14.0f} "
        f"{e2e['max_backlog']:>12.0f} {e2e['late_s'] * 1e3:>24.1f} ms"
    )
    print(
        f"target: default path headroom >= {TARGET_HEADROOM:g}x the load and nothing dropped "
        f"end to end -> {verdict}"
    )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
