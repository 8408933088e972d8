"""Flags shared by every service command (zenoh-python's example flags plus config).

``--mode/--connect/--listen/--cell`` and ``--zenoh-config FILE`` (a zenoh JSON5 file
merged over Kobo's defaults: TLS, authentication, transports, a lease ...; the flags win
over it) give the :class:`~kobo.common.bus.BusConfig`.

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

from kobo.common.bus import DEFAULT_ENDPOINT, BusConfig, zenoh_config
from kobo.common.config import ConfigError, load_config
from kobo.common.keys import Keys
from kobo.common.logs import LOG_LEVELS, LogFormat, configure_logging

__all__ = ["ServiceOptions", "bus_config_from", "bus_flags", "service_options"]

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
            default=None,
            help="zenoh session mode [default: the --zenoh-config file's, else client].",
        ),
        click.option(
            "--connect",
            "-e",
            multiple=True,
            help=f"Router endpoint to connect to (repeatable) [default: {DEFAULT_ENDPOINT}].",
        ),
        click.option("--listen", "-l", multiple=True, help="Endpoint to listen on (repeatable)."),
        click.option(
            "--zenoh-config",
            type=click.Path(exists=True, dir_okay=False),
            default=None,
            help="A zenoh JSON5 config merged over Kobo's defaults (flags still win).",
        ),
        click.option("--cell", default="lab", show_default=True, help="Key prefix kobo/<cell>."),
        click.option(
            "--log-format",
            type=click.Choice(["console", "json"]),
            default="console",
            show_default=True,
        ),
        click.option(
            "--log-level",
            type=click.Choice(LOG_LEVELS, case_sensitive=False),
            default="info",
            show_default=True,
        ),
    ]
    for decorator in reversed(decorators):
        func = decorator(func)
    return func


def bus_config_from(kwargs: dict[str, Any]) -> BusConfig:
    """The BusConfig of the bus flags (popped from ``kwargs``); one-line usage errors."""
    try:
        config = BusConfig(
            mode=kwargs.pop("mode"),
            connect=tuple(kwargs.pop("connect")),
            listen=tuple(kwargs.pop("listen")),
            cell=kwargs.pop("cell"),
            zenoh_config=kwargs.pop("zenoh_config"),
        )
        Keys(config.cell)
        zenoh_config(config)  # a bad --zenoh-config is a usage error now, not at connect time
    except (ConfigError, ValueError) as exc:
        raise click.UsageError(str(exc)) from exc
    return config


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
