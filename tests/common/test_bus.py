"""The bus over a real in-process router: typed delivery, bad payloads, liveliness, queries."""

from __future__ import annotations

import threading
from typing import Any

import msgspec
import numpy as np
import pytest

from kobo.common.bus import Bus, BusConfig, BusError, open_session
from kobo.common.keys import EVENT, Topic
from kobo.common.messages import (
    JointTarget,
    JointTrajectory,
    LibraryRequest,
    LibrarySummary,
    NDArray,
    WristPose,
    decode,
    encode,
)
from kobo.common.service import ServiceBase
from kobo.common.testing import client_bus, running, wait_alive, wait_for_subscriber, wait_until


def reliable_wrist(bus: Bus) -> Topic[WristPose]:
    """alice's wrist, blocking instead of dropping (these tests count every sample)."""
    return bus.keys.wrist("alice").with_delivery(EVENT)


def pose(seq: int) -> WristPose:
    return WristPose(subject="alice", stamp_s=seq * 0.01, position_m=(0.1, 0.2, 0.3), seq=seq)


def test_typed_messages_arrive_in_order(router: str) -> None:
    with client_bus(router, "rx") as rx, client_bus(router, "tx") as tx:
        queue = rx.queue(rx.keys.wrist("alice"))
        wait_for_route(tx, rx.keys.wrist("alice"))
        for seq in range(50):
            tx.publish(reliable_wrist(tx), pose(seq))
        got = [queue.get(5.0) for _ in range(50)]
        assert [item[0].seq for item in got if item is not None] == list(range(50))


def test_garbage_and_wrong_types_are_counted_and_dropped(router: str) -> None:
    with client_bus(router, "rx") as rx, client_bus(router, "tx") as tx:
        key = rx.keys.sim_command
        queue = rx.queue(key)
        wait_for_route(tx, key)
        tx.publish_raw(key, b"\x00\xffnot msgpack")
        tx.publish(key, pose(1))  # valid msgpack, wrong tag
        tx.publish(key, JointTarget(position_rad=(0.0,) * 7))
        item = queue.get(5.0)
        assert item is not None and isinstance(item[0], JointTarget)
        assert wait_until(lambda: rx.stats.malformed[key.key] == 2)
        assert rx.stats.received[key.key] == 1


def test_a_raising_callback_does_not_stop_delivery(router: str) -> None:
    seen: list[int] = []
    done = threading.Event()

    def flaky(message: WristPose, _key: str) -> None:
        if message.seq == 0:
            raise RuntimeError("boom")
        seen.append(message.seq)
        done.set()

    with client_bus(router, "rx") as rx, client_bus(router, "tx") as tx:
        rx.subscribe(rx.keys.wrist("alice"), flaky)
        wait_for_route(tx, rx.keys.wrist("alice"))
        tx.publish(reliable_wrist(tx), pose(0))
        tx.publish(reliable_wrist(tx), pose(1))
        assert done.wait(5.0)
        assert seen == [1]
        assert rx.stats.callback_errors[rx.keys.wrist("alice").key] == 1


class Library(ServiceBase):
    name = "library"

    def start(self, bus: Bus) -> None:
        bus.serve(bus.keys.skills_library, self.summary)

    def summary(self, _request: LibraryRequest) -> LibrarySummary:
        return LibrarySummary(components=3, demonstrations=12)


def test_liveliness_and_queries(router: str) -> None:
    with client_bus(router, "observer") as observer:
        with running(Library(), router):
            assert wait_alive(observer, "library")
            # a liveliness query may be answered before the router has the token
            assert wait_until(lambda: "library" in observer.alive_services())
            reply = observer.query(observer.keys.skills_library, LibraryRequest())
            assert reply.components == 3
            with pytest.raises(BusError, match="bad request"):
                observer.query(observer.keys.skills_library, pose(0))
        assert wait_until(lambda: "library" not in observer.alive_services())


def test_latest_keeps_only_the_newest(router: str) -> None:
    with client_bus(router, "rx") as rx, client_bus(router, "tx") as tx:
        slot = rx.latest(rx.keys.wrist("alice"))
        wait_for_route(tx, rx.keys.wrist("alice"))
        for seq in range(20):
            tx.publish(reliable_wrist(tx), pose(seq))
        assert wait_until(lambda: slot.count == 20)
        newest = slot.wait(1.0)
        assert newest is not None and newest.seq == 19
        assert slot.dropped == 19
        assert slot.wait(0.05) is None


def wait_for_route(bus: Bus, topic: Topic[Any]) -> None:
    assert wait_for_subscriber(bus, topic)


def test_messages_round_trip_with_arrays() -> None:
    q = np.arange(21.0).reshape(3, 7)
    msg = JointTrajectory(times_s=NDArray.of([0.0, 0.1, 0.2]), positions_rad=NDArray.of(q))
    back = decode(encode(msg), JointTrajectory)
    np.testing.assert_array_equal(back.positions_rad.to_numpy(), q)
    with pytest.raises(msgspec.ValidationError):
        decode(encode(msg), WristPose)


def test_a_second_router_on_a_taken_endpoint_is_refused(router: str) -> None:
    taken = BusConfig(mode="router", listen=(router,), connect=())
    with pytest.raises(BusError, match="cannot open a router session"), open_session(taken):
        pass


def test_subscribers_can_answer_malformed_input(router: str) -> None:
    told: list[str] = []
    answered = threading.Event()

    def on_malformed(key: str, error: Exception) -> None:
        told.append(f"{key}: {type(error).__name__}")
        answered.set()

    with client_bus(router, "rx") as rx, client_bus(router, "tx") as tx:
        key = rx.keys.learner_input
        rx.subscribe(key, lambda _m, _k: None, on_malformed=on_malformed)
        wait_for_route(tx, key)
        tx.publish_raw(key, b"\xc1")
        assert answered.wait(5.0)
        assert told == [f"{key}: MalformedError"]
        assert rx.stats.malformed[key.key] == 1


def test_hostile_keys_are_counted_logged_once_and_reach_no_callback(router: str) -> None:
    got: list[str] = []
    with client_bus(router, "rx") as rx, client_bus(router, "tx") as tx:
        rx.subscribe(rx.keys.wrist_any, lambda _m, key: got.append(key))
        wait_for_route(tx, rx.keys.wrist("alice"))
        bad = ["a b", "x" * 300, "-x", "a%b"]
        for subject in bad:
            tx.session.put(f"kobo/lab/mocap/{subject}/wrist", encode(pose(0)))
        tx.publish(reliable_wrist(tx), pose(1))
        assert wait_until(lambda: got == [rx.keys.wrist("alice").key])
        assert wait_until(lambda: rx.stats.total_malformed() == len(bad))
        assert sum(rx.stats.received.values()) == 1
        assert len(rx._last_warning) == 1  # rate-limited per subscription, not per key
