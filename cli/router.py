"""``kobo router``: the embedded zenoh router (no external zenohd is needed).

Several hosts mesh on zenoh's own routing: ``--connect ENDPOINT`` links this router to
another stack's router (retried every second while that one is away, so a host rejoins by
itself when its peer comes back). A router that listens beyond loopback without the secure
profile (TLS, user/password, access control) says so loudly on stderr and in its log: every
process that reaches it could move the robot.

``--ready-file FILE`` writes ``{"zid": ..., "listen": [...], "pid": ...}`` once the router
has bound its endpoints, so that ``kobo up`` knows its own router is the one that answers.
"""

from __future__ import annotations

import ipaddress
import json
import os
import signal
import threading
from collections.abc import Iterable
from pathlib import Path
from types import FrameType
from typing import Any

import click
import structlog

from kobo.common.bus import DEFAULT_ENDPOINT, BusConfig, BusError, open_session, zenoh_settings
from kobo.common.config import ConfigError
from kobo.common.logs import LogFormat, configure_logging
from kobo.common.persist import atomic_write_text

__all__ = [
    "endpoint_host",
    "exposed_endpoints",
    "is_loopback_endpoint",
    "is_secure",
    "router",
    "serve_router",
]


def endpoint_host(endpoint: str) -> str:
    """The host part of a zenoh endpoint (``tcp/[::1]:7447#iface=lo`` -> ``::1``)."""
    address = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    host = address.rpartition(":")[0] if ":" in address else address
    return host.strip("[]")


def is_loopback_endpoint(endpoint: str) -> bool:
    """True when ``endpoint`` can only be reached from this machine."""
    if endpoint.startswith("unixsock-stream/"):
        return True
    host = endpoint_host(endpoint)
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name other than localhost: whoever resolves it reaches it


def is_secure(settings: dict[str, Any]) -> bool:
    """True when a router's settings hold the secure profile: TLS only, users, an ACL."""
    transport = settings.get("transport", {})
    protocols = transport.get("link", {}).get("protocols")
    endpoints = settings.get("listen", {}).get("endpoints", [])
    tls_only = protocols is not None and set(protocols) <= {"tls", "quic"}
    return bool(
        tls_only
        and all(str(e).split("/", 1)[0] in ("tls", "quic") for e in endpoints)
        and transport.get("auth", {}).get("usrpwd", {}).get("dictionary_file")
        and settings.get("access_control", {}).get("enabled") is True
        and settings.get("access_control", {}).get("default_permission", "deny") == "deny"
    )


def exposed_endpoints(settings: dict[str, Any]) -> list[str]:
    """The listen endpoints beyond loopback when the settings are not the secure profile."""
    endpoints: Iterable[Any] = settings.get("listen", {}).get("endpoints", [])
    if is_secure(settings):
        return []
    return [str(e) for e in endpoints if not is_loopback_endpoint(str(e))]


def router_config(
    listen: tuple[str, ...], connect: tuple[str, ...], zenoh_config: str | None
) -> BusConfig:
    return BusConfig(mode="router", listen=listen, connect=connect, zenoh_config=zenoh_config)


def serve_router(
    listen: tuple[str, ...],
    stop: threading.Event,
    zenoh_config: str | None = None,
    connect: tuple[str, ...] = (),
    ready_file: Path | None = None,
) -> None:
    """Listen on ``listen`` (default: the zenoh config's, else DEFAULT_ENDPOINT) until stop."""
    log = structlog.get_logger(__name__)
    config = router_config(listen, connect, zenoh_config)
    settings = zenoh_settings(config)
    exposed = exposed_endpoints(settings)
    if exposed:
        message = (
            f"WARNING: this router listens beyond loopback ({', '.join(exposed)}) without the "
            "secure profile: anyone who reaches it can move the robot, write the skill library "
            "and teach the learner. Use `kobo secure init DIR` and `--secure DIR`."
        )
        click.echo(message, err=True)
        log.warning("router.exposed", endpoints=exposed, secure=False)
    with open_session(config) as session:
        endpoints = settings["listen"]["endpoints"]
        if ready_file is not None:
            atomic_write_text(
                ready_file,
                json.dumps(
                    {"zid": str(session.info.zid()), "listen": endpoints, "pid": os.getpid()}
                ),
            )
        log.info(
            "router.ready",
            listen=endpoints,
            connect=settings.get("connect", {}).get("endpoints", []),
            secure=is_secure(settings),
        )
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
    "--connect",
    "-e",
    multiple=True,
    help="Another router to mesh with (repeatable), e.g. tls/robot.local:7447.",
)
@click.option(
    "--zenoh-config",
    type=click.Path(exists=True, dir_okay=False),
    default=None,
    help="A zenoh JSON5 config merged over Kobo's defaults (flags still win).",
)
@click.option(
    "--ready-file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the router's id and endpoints here once it listens.",
)
@click.option("--log-format", type=click.Choice(["console", "json"]), default="console")
def router(
    listen: tuple[str, ...],
    connect: tuple[str, ...],
    zenoh_config: str | None,
    ready_file: Path | None,
    log_format: LogFormat,
) -> None:
    """Run a zenoh router (multicast scouting off) until SIGTERM/SIGINT."""
    configure_logging(log_format, service="router")
    stop = threading.Event()

    def on_signal(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        zenoh_settings(router_config(listen, connect, zenoh_config))
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from exc
    try:
        serve_router(listen, stop, zenoh_config, connect, ready_file)
    except BusError as exc:
        raise click.ClickException(str(exc)) from exc
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from exc
