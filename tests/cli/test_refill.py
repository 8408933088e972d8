"""The demo's refill driver: named skills through the adaptation service, PlanResult."""

from __future__ import annotations

from kobo.cli.refill import RefillDriver
from kobo.common.testing import client_bus, running, wait_for_subscriber, wait_until
from kobo.services.adaptation.config import AdaptationConfig
from kobo.services.adaptation.service import AdaptationService
from kobo.services.sim.config import SimConfig
from kobo.services.sim.service import SimService


def test_refills_advance_on_plan_results(router: str) -> None:
    sim = SimService(SimConfig())
    adaptation = AdaptationService(AdaptationConfig(mode="combined"))
    with running(sim, router), running(adaptation, router), client_bus(router) as bus:
        assert wait_for_subscriber(bus, bus.keys.adaptation_plan)
        driver = RefillDriver(bus, seed=0)
        driver.start()
        try:
            assert wait_until(lambda: driver.plans_finished >= 2, 60.0)
        finally:
            driver.stop()
    assert driver.plans_failed == 0
    done = [r for r in adaptation.results if r.outcome == "done"]
    assert [r.skill for r in done[:2]] == ["F->E", "E->F"]
