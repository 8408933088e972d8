"""The test helpers keep the Service contract that run_service keeps."""

from __future__ import annotations

import pytest

from kobo.common.bus import Bus
from kobo.common.service import ServiceBase
from kobo.common.testing import running


class FailsToStart(ServiceBase):
    name = "fails"

    def __init__(self) -> None:
        self.closed = 0

    def start(self, bus: Bus) -> None:
        bus.subscribe(bus.keys.sim_events, lambda _m, _k: None)
        raise RuntimeError("no state file")

    def close(self) -> None:
        self.closed += 1


def test_running_closes_a_service_whose_start_failed(router: str) -> None:
    service = FailsToStart()
    with pytest.raises(RuntimeError, match="no state file"), running(service, router):
        pass
    assert service.closed == 1
