"""Integration over a real in-process router: an injected stream arrives complete and in order."""

from __future__ import annotations

import numpy as np

from kobo.common import messages as m
from kobo.common.testing import client_bus, running, wait_alive, wait_until
from kobo.services.mocap.config import InjectConfig
from kobo.services.mocap.injector import stream_samples
from kobo.services.mocap.service import InjectorService
from kobo.services.mocap.sources import scenario_stream


def test_injected_stream_delivers_every_sample_in_order(router: str) -> None:
    stream = scenario_stream("pickplace", "carol", 1, 1.0)  # 150 samples
    # Blocking publication: best-effort (the default) may drop a sample when the loaded
    # machine congests the link, and this test is about pacing and order, not about that.
    config = InjectConfig(
        subject="carol", speed=5.0, wait_subscriber_s=5.0, block_on_congestion=True
    )
    service = InjectorService(config, stream_samples(stream))
    with client_bus(router) as bus:
        fifo = bus.queue(bus.keys.wrist("carol"), maxsize=10_000)
        newest = bus.latest(bus.keys.wrist_any)
        with running(service, router):
            assert wait_alive(bus, "inject-carol")
            assert service.finished.wait(20.0)
            received: list[m.WristPose] = []
            while len(received) < len(stream):
                item = fifo.get(timeout_s=5.0)
                assert item is not None, f"only {len(received)} of {len(stream)} arrived"
                received.append(item[0])
            # newest wins: the slot ends on the final sample (its callback may run after
            # the FIFO's, so wait for it)
            last = len(stream) - 1
            assert wait_until(lambda: (p := newest.get()) is not None and p.seq == last)
    assert [p.seq for p in received] == list(range(len(stream)))
    np.testing.assert_allclose([p.position_m for p in received], stream.positions_m)
    assert all(p.subject == "carol" and p.orientation_wxyz is None for p in received)
    stamps = np.array([p.stamp_s for p in received])
    assert np.all(np.diff(stamps) > 0)
    # stamps follow the schedule: the stream's spacing divided by the speed
    np.testing.assert_allclose(np.median(np.diff(stamps)), (1 / 150.0) / 5.0, rtol=0.01)
    assert service.stats.emitted == len(stream)
