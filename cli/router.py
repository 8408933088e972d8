"""``kobo router``: the embedded zenoh router (no external zenohd is needed)."""

from __future__ import annotations

import signal
import threading
from types import FrameType

import click
import structlog

from kobo.common.bus import DEFAULT_ENDPOINT, BusConfig, BusError, open_session, zenoh_settings
from kobo.common.config import ConfigError
from kobo.common.logs import LogFormat, configure_logging

__all__ = ["router", "serve_router"]


def serve_router(
    listen: tuple[str, ...], stop: threading.Event, zenoh_config: str | None = None
) -> None:
    """Listen on ``listen`` (default: the zenoh config's, else DEFAULT_ENDPOINT) until stop."""
    log = structlog.get_logger(__name__)
    config = BusConfig(mode="router", listen=listen, zenoh_config=zenoh_config)
    with open_session(config):
        log.info("router.ready", listen=zenoh_settings(config)["listen"]["endpoints"])
        stop.wait()
    log.info("router.stopped")


@click.command()
@click.option(
    "--listen",
    "-l",
    multiple=True,
    help=f"Endpoint to listen on (repeatable) [default: {DEFAULT_ENDPOINT}].",
)
@click.option(
    "--zenoh-config",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="A zenoh JSON5 config merged over Kobo's defaults (flags still win).",
)
@click.option("--log-format", type=click.Choice(["console", "json"]), default="console")
def router(listen: tuple[str, ...], zenoh_config: str | None, log_format: LogFormat) -> None:
    """Run a zenoh router (multicast scouting off) until SIGTERM/SIGINT."""
    configure_logging(log_format, service="router")
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        zenoh_settings(BusConfig(mode="router", listen=listen, zenoh_config=zenoh_config))
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        serve_router(listen, stop, zenoh_config)
    except BusError as exc:
        raise click.ClickException(str(exc)) from exc
