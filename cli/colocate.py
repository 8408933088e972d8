"""``kobo colocate NAME NAME ...``: several services in one process, sharing one session.

As a ROS 2 component container does, each service keeps its own config, thread, counters
and liveliness token, while messages between them take zenoh's session-local path (no router
hop, no socket). ``kobo up --colocate perception,adaptation`` starts the pair this way: the
prediction -> replan path is the one that the 15 ms wrist-to-plan budget depends on.

Each service is built as its graph node says (:attr:`kobo.services.graph.Node.service` and
``.config``), from the ``[<name>]`` table of the file given with ``--config NAME=FILE``
(defaults without one). Only services with a factory in the graph can be colocated.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

import click

from kobo.common.config import ConfigError, load_config
from kobo.common.errors import KoboError
from kobo.common.flags import bus_config_from, bus_flags
from kobo.common.logs import configure_logging
from kobo.common.service import Service, run_services
from kobo.services.graph import GRAPH, Node

__all__ = ["build_service", "colocatable", "colocate"]


def colocatable() -> dict[str, Node]:
    """The graph's nodes that can share a process (they have a service factory)."""
    return {n.name: n for n in GRAPH if n.service and n.config}


def _attribute(target: str) -> Any:
    module_name, _, attribute = target.partition(":")
    return getattr(importlib.import_module(module_name), attribute)


def build_service(node: Node, config_path: Path | None) -> Service:
    """The service of ``node`` with its config from ``config_path`` (section = node name)."""
    config_type = _attribute(node.config)
    config = load_config(config_type, config_path, (), section=node.name)
    service: Service = _attribute(node.service)(config)
    return service


def _config_paths(values: tuple[str, ...], names: tuple[str, ...]) -> dict[str, Path]:
    paths: dict[str, Path] = {}
    for value in values:
        name, sep, path = value.partition("=")
        if not sep or name not in names:
            raise click.UsageError(
                f"--config {value!r}: expected NAME=FILE with NAME one of {names}"
            )
        if not Path(path).is_file():
            raise click.UsageError(f"--config {value!r}: no such file {path}")
        paths[name] = Path(path)
    return paths


@click.command()
@click.argument("names", nargs=-1, required=True)
@bus_flags
@click.option(
    "--config",
    "configs",
    multiple=True,
    metavar="NAME=FILE",
    help="TOML config of one of the services (repeatable).",
)
def colocate(names: tuple[str, ...], configs: tuple[str, ...], **kwargs: Any) -> None:
    """Run the services NAMES in one process, each on its own thread, on one session."""
    configure_logging(kwargs.pop("log_format"), kwargs.pop("log_level"), service="+".join(names))
    bus = bus_config_from(kwargs)
    known = colocatable()
    unknown = [n for n in names if n not in known]
    if unknown:
        raise click.UsageError(
            f"cannot colocate {', '.join(unknown)}: choose from {', '.join(sorted(known))}"
        )
    if len(set(names)) != len(names):
        raise click.UsageError(f"a service is named twice: {' '.join(names)}")
    paths = _config_paths(configs, names)
    try:
        services = [build_service(known[n], paths.get(n)) for n in names]
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from exc
    except (KoboError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    raise SystemExit(run_services(services, bus))
