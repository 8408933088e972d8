"""Flags shared by every service command (zenoh-python's example flags plus config).

Usage::

    @click.command()
    @service_options
    def sim(options: ServiceOptions) -> None:
        config = options.load(SimConfig, section="sim")
        raise SystemExit(run_service(SimService(config), options.bus))

``--config FILE`` is a TOML file; ``--set key=value`` overrides one field (repeatable).
Configuration errors are reported as one line naming the file/key.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import click

from kobo.common.bus import DEFAULT_ENDPOINT, BusConfig
from kobo.common.config import ConfigError, load_config
from kobo.common.logs import LogFormat, configure_logging

__all__ = ["ServiceOptions", "bus_flags", "service_options"]

T = TypeVar("T")
F = TypeVar("F", bound=Callable[..., Any])


@dataclass(frozen=True)
class ServiceOptions:
    bus: BusConfig
    config_path: Path | None
    overrides: tuple[str, ...]
    log_format: LogFormat

    def load(self, config_type: type[T], section: str | None = None) -> T:
        """The service config from defaults, ``--config`` and ``--set`` (one-line errors)."""
        try:
            return load_config(config_type, self.config_path, self.overrides, section=section)
        except ConfigError as exc:
            raise click.UsageError(str(exc)) from exc


def bus_flags(func: F) -> F:
    """Only the bus flags, for tools that join the bus but have no service config."""
    decorators = [
        click.option(
            "--mode",
            type=click.Choice(["client", "peer", "router"]),
            default="client",
            show_default=True,
            help="zenoh session mode.",
        ),
        click.option(
            "--connect",
            "-e",
            multiple=True,
            help=f"Router endpoint to connect to (repeatable) [default: {DEFAULT_ENDPOINT}].",
        ),
        click.option("--listen", "-l", multiple=True, help="Endpoint to listen on (repeatable)."),
        click.option("--cell", default="lab", show_default=True, help="Key prefix kobo/<cell>."),
        click.option(
            "--log-format",
            type=click.Choice(["console", "json"]),
            default="console",
            show_default=True,
        ),
        click.option("--log-level", default="info", show_default=True),
    ]
    for decorator in reversed(decorators):
        func = decorator(func)
    return func


def bus_config_from(kwargs: dict[str, Any]) -> BusConfig:
    connect = tuple(kwargs.pop("connect") or (DEFAULT_ENDPOINT,))
    try:
        return BusConfig(
            mode=kwargs.pop("mode"),
            connect=connect,
            listen=tuple(kwargs.pop("listen")),
            cell=kwargs.pop("cell"),
        )
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc


def service_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """Add bus, config and logging flags; the command receives ``options: ServiceOptions``."""

    @bus_flags
    @click.option(
        "--config",
        "config_path",
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        help="TOML config file.",
    )
    @click.option("--set", "overrides", multiple=True, help="Override a config field: key=value.")
    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        log_format: LogFormat = kwargs.pop("log_format")
        configure_logging(log_format, kwargs.pop("log_level"))
        options = ServiceOptions(
            bus=bus_config_from(kwargs),
            config_path=kwargs.pop("config_path"),
            overrides=tuple(kwargs.pop("overrides")),
            log_format=log_format,
        )
        return func(*args, options=options, **kwargs)

    return wrapper
