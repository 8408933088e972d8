"""``kobo router``: the embedded zenoh router (no external zenohd is needed)."""

from __future__ import annotations

import signal
import threading
from types import FrameType

import click
import structlog

from kobo.common.bus import DEFAULT_ENDPOINT, BusConfig, open_session
from kobo.common.logs import LogFormat, configure_logging


def serve_router(listen: tuple[str, ...], stop: threading.Event) -> None:
    """Listen on ``listen`` until ``stop`` is set."""
    log = structlog.get_logger(__name__)
    with open_session(BusConfig(mode="router", listen=listen, connect=())):
        log.info("router.ready", listen=list(listen))
        stop.wait()
    log.info("router.stopped")


@click.command()
@click.option(
    "--listen",
    "-l",
    multiple=True,
    default=(DEFAULT_ENDPOINT,),
    show_default=True,
    help="Endpoint to listen on (repeatable).",
)
@click.option("--log-format", type=click.Choice(["console", "json"]), default="console")
def router(listen: tuple[str, ...], log_format: LogFormat) -> None:
    """Run a zenoh router (multicast scouting off) until SIGTERM/SIGINT."""
    configure_logging(log_format, service="router")
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    serve_router(listen, stop)
