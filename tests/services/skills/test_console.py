"""The teacher console relays "I don't know this one -- show me" (the page shows it)."""

from __future__ import annotations

from pathlib import Path

from kobo.common import messages as m
from kobo.common.testing import client_bus, wait_for_subscriber, wait_until
from kobo.services.learner.console.app import ConsoleHub


def test_the_console_relays_demonstration_requests(router: str) -> None:
    page = (Path(__file__).parents[3] / "services/learner/console/index.html").read_text()
    assert "I don't know this one \\u2014 show me" in page and '"demo_request"' in page
    with client_bus(router, "console") as console_bus, client_bus(router) as bus:
        hub = ConsoleHub(console_bus)
        assert wait_for_subscriber(bus, bus.keys.demo_request("alice"))
        bus.publish(
            bus.keys.demo_request("alice"),
            m.DemonstrationRequest(
                subject="alice", stamp_s=1.0, motion_start_s=0.2, motion_end_s=0.9
            ),
        )
        assert wait_until(lambda: "demo_request" in hub.latest, timeout_s=5.0)
        assert hub.latest["demo_request"]["subject"] == "alice"
