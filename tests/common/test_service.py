"""Operations: a service without a router, or with a bad flag, says so in one line."""

from __future__ import annotations

import structlog
from click.testing import CliRunner

from kobo.common.bus import BusConfig
from kobo.common.net import free_endpoint
from kobo.common.service import ServiceBase, run_service
from kobo.services.sim.cli import sim


class Idle(ServiceBase):
    name = "idle"


def test_no_router_is_one_error_line_and_exit_code_1() -> None:
    config = BusConfig(connect=(free_endpoint(),), connect_timeout_s=0.3)
    with structlog.testing.capture_logs() as logs:
        code = run_service(Idle(), config)
    assert code == 1
    assert [(e["event"], e["log_level"]) for e in logs] == [("service.no_bus", "error")]
    assert "no router answered at tcp/127.0.0.1:" in logs[0]["error"]
    assert "\n" not in logs[0]["error"]


def test_a_bogus_log_level_is_a_one_line_usage_error() -> None:
    result = CliRunner().invoke(sim, ["--log-level", "bogus"])
    assert result.exit_code == 2 and result.exception is not None
    errors = [line for line in result.output.splitlines() if line.startswith("Error")]
    assert errors == [
        "Error: Invalid value for '--log-level': 'bogus' is not one of "
        "'debug', 'info', 'warning', 'error', 'critical'."
    ]
    assert "Traceback" not in result.output
