"""``kobo up`` / ``kobo down`` / ``kobo status``: Kobo under supervisord.

supervisord (a well-kept supervisor; circus has been unmaintained for long stretches and
honcho never restarts anything) gives us, from one generated config file:

- start order by ``priority`` (router -> sim -> services -> injectors) and reverse stop;
- restart on crash (``autorestart``) with a growing delay while a program keeps failing
  to stay up ``startsecs`` (supervisord's BACKOFF state: +1 s per retry);
- stop of whole process groups (``stopasgroup``/``killasgroup``), SIGTERM first;
- one log file per service in ``<run-dir>/logs/``.

``kobo status`` reads the services' liveliness tokens from the bus, so it reports what is
actually up, not only what supervisord started.
"""

from __future__ import annotations

import math
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import click

from kobo.common.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    BusConfig,
    BusError,
    open_session,
    read_zenoh_file,
)
from kobo.common.config import ConfigError
from kobo.common.keys import Keys
from kobo.common.logs import configure_logging
from kobo.services.bridge.viewer import grpc_url, web_url
from kobo.services.graph import Node, nodes

__all__ = ["down", "render_config", "status", "up"]

SCENARIOS = ("none", "salad", "pickplace")


def kobo_executable() -> str:
    """The ``kobo`` script next to the running interpreter (the project's venv)."""
    candidate = Path(sys.executable).parent / "kobo"
    return str(candidate) if candidate.exists() else shutil.which("kobo") or "kobo"


def node_command(
    node: Node,
    endpoint: str,
    cell: str,
    extra: Sequence[str] = (),
    zenoh_config: Path | None = None,
) -> list[str]:
    """The command line that runs ``node`` against the router at ``endpoint``."""
    command = [kobo_executable(), *node.args]
    if node.connects:
        command += ["--connect", endpoint, "--cell", cell, "--log-format", "json"]
    else:
        command += ["--listen", endpoint, "--log-format", "json"]
    if zenoh_config is not None:
        command += ["--zenoh-config", str(zenoh_config.resolve())]
    return command + list(extra)


def injector_node(scenario: str, subject: str, seed: int) -> Node:
    args = ("inject", "--scenario", scenario, "--subject", subject, "--seed", str(seed), "--loop")
    return Node(f"inject-{subject}", args, 90, "kobo.services.mocap.service")


def _literal(value: object) -> str:
    """``value`` for a supervisord.conf value: ``%`` starts an expansion there."""
    return str(value).replace("%", "%%")


def render_config(
    run_dir: Path, programs: list[tuple[Node, list[str]]], *, nodaemon: bool = False
) -> str:
    """A complete supervisord.conf for ``programs`` (node, command line).

    supervisord splits ``command`` with :func:`shlex.split` after expanding ``%(...)s``,
    so arguments are shell-quoted and ``%`` doubled: paths with spaces or ``%`` survive.
    (A program's ``stdout_logfile`` is expanded twice by supervisord, hence doubled twice.)
    """
    run_dir = Path(_literal(run_dir.resolve()))
    lines = [
        "[unix_http_server]",
        f"file={run_dir / 'supervisor.sock'}",
        "",
        "[supervisord]",
        f"logfile={run_dir / 'logs' / 'supervisord.log'}",
        f"pidfile={run_dir / 'supervisord.pid'}",
        f"childlogdir={run_dir / 'logs'}",
        f"nodaemon={'true' if nodaemon else 'false'}",
        "loglevel=info",
        "",
        "[rpcinterface:supervisor]",
        "supervisor.rpcinterface_factory = supervisor.rpcinterface:make_main_rpcinterface",
        "",
        "[supervisorctl]",
        f"serverurl=unix://{run_dir / 'supervisor.sock'}",
        "",
    ]
    for node, command in programs:
        lines += [
            f"[program:{node.name}]",
            "command=" + _literal(shlex.join(command)),
            f"priority={node.priority}",
            "autostart=true",
            "autorestart=true",
            # Up for 3 s counts as started; a crash before that backs off (+1 s per retry).
            "startsecs=3",
            "startretries=10",
            "stopsignal=TERM",
            f"stopwaitsecs={math.ceil(node.stop_timeout_s)}",
            "stopasgroup=true",
            "killasgroup=true",
            "redirect_stderr=true",
            f"stdout_logfile={_literal(run_dir / 'logs' / (node.name + '.log'))}",
            "stdout_logfile_maxbytes=20MB",
            "stdout_logfile_backups=2",
            'environment=PYTHONUNBUFFERED="1"',
            "",
        ]
    return "\n".join(lines)


def _supervisorctl(config_path: Path, *args: str) -> subprocess.CompletedProcess[str]:
    exe = Path(sys.executable).parent / "supervisorctl"
    return subprocess.run(
        [str(exe), "-c", str(config_path), *args], capture_output=True, text=True, check=False
    )


def wait_for_tokens(
    endpoint: str, cell: str, names: set[str], timeout_s: float, zenoh_config: Path | None = None
) -> tuple[set[str], float]:
    """Connect to the router and wait until every name in ``names`` has a token."""
    started = time.monotonic()
    config = BusConfig(
        connect=(endpoint,),
        cell=cell,
        connect_timeout_s=timeout_s,
        zenoh_config=None if zenoh_config is None else str(zenoh_config),
    )
    with open_session(config) as session:
        bus = Bus(session, service="kobo-cli", keys=Keys(cell))
        seen = bus.wait_for_services(names, timeout_s)
        bus.close()
    return seen, time.monotonic() - started


@click.command()
@click.option("--listen", default=DEFAULT_ENDPOINT, show_default=True, help="Router endpoint.")
@click.option("--cell", default="lab", show_default=True)
@click.option("--only", multiple=True, help="Start only these services (plus the router).")
@click.option("--inject", "scenario", type=click.Choice(SCENARIOS), default="none")
@click.option("--subject", default="alice", show_default=True, help="Injected subject name.")
@click.option("--seed", default=1, show_default=True, help="Scenario seed.")
@click.option(
    "--run-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs/up"),
    show_default=True,
)
@click.option(
    "--record",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Bridge recording [default: <run-dir>/kobo.rrd].",
)
@click.option(
    "--serve/--no-serve",
    default=True,
    show_default=True,
    help="Bridge also serves the live Rerun web viewer on 127.0.0.1.",
)
@click.option("--web-port", default=9090, show_default=True, help="Web viewer port.")
@click.option("--grpc-port", default=9876, show_default=True, help="Viewer's gRPC port.")
@click.option(
    "--zenoh-config",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="A zenoh JSON5 config for the router and every service, merged over Kobo's defaults.",
)
@click.option(
    "--mcap",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Also record the whole bus into this MCAP file (kobo record).",
)
@click.option("--foreground", is_flag=True, help="Keep supervisord in the foreground.")
@click.option("--wait-s", default=30.0, show_default=True, help="Wait this long for tokens.")
def up(
    listen: str,
    cell: str,
    only: tuple[str, ...],
    scenario: str,
    subject: str,
    seed: int,
    run_dir: Path,
    record: Path | None,
    serve: bool,
    web_port: int,
    grpc_port: int,
    zenoh_config: Path | None,
    foreground: bool,
    wait_s: float,
    mcap: Path | None = None,
) -> None:
    """Start the router and the services under supervisord (restart on crash)."""
    configure_logging("console", "info", service="up")
    config_path = run_dir / "supervisord.conf"
    if (run_dir / "supervisord.pid").exists() and _supervisorctl(
        config_path, "pid"
    ).returncode == 0:
        raise click.ClickException(f"already up (run dir {run_dir}); run `kobo down` first")
    try:
        chosen = nodes(only)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    if scenario != "none":
        chosen.append(injector_node(scenario, subject, seed))
    if mcap is not None:  # first after the router: it sees the services start
        chosen.append(Node("record", ("record", str(mcap.resolve())), 15, "kobo.cli.record"))
    bridge_flags = ["--record", str((record or run_dir / "kobo.rrd").resolve())]
    if serve:
        bridge_flags += ["--serve", "--web-port", str(web_port), "--grpc-port", str(grpc_port)]
    else:
        bridge_flags += ["--no-serve"]
    if zenoh_config is not None:
        try:
            read_zenoh_file(str(zenoh_config))
        except ConfigError as exc:
            raise click.UsageError(str(exc)) from exc
    programs = [
        (
            node,
            node_command(
                node, listen, cell, bridge_flags if node.name == "bridge" else (), zenoh_config
            ),
        )
        for node in chosen
    ]
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    config_path.write_text(render_config(run_dir, programs, nodaemon=foreground))
    exe = Path(sys.executable).parent / "supervisord"
    if foreground:
        os.execv(str(exe), [str(exe), "-c", str(config_path)])
    subprocess.run([str(exe), "-c", str(config_path)], check=True)
    expected = {node.name for node in chosen if node.name != "router"}
    try:
        seen, elapsed_s = wait_for_tokens(listen, cell, expected, wait_s, zenoh_config)
    except BusError as exc:
        raise click.ClickException(f"router did not come up: {exc}") from exc
    for node in chosen:
        state = "up" if node.name in seen or node.name == "router" else "NOT UP"
        click.echo(f"{node.name:<16} {state}")
    click.echo(f"logs: {run_dir / 'logs'}   ({elapsed_s:.1f} s)")
    if serve and any(node.name == "bridge" for node in chosen):
        stream = grpc_url("127.0.0.1", grpc_port)
        click.echo(f"viewer: {web_url('127.0.0.1', web_port, stream)}")
    if not expected <= seen:
        raise click.ClickException(
            f"not up after {wait_s:.0f} s: {', '.join(sorted(expected - seen))} "
            f"(see {run_dir / 'logs'})"
        )


@click.command()
@click.option(
    "--run-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs/up"),
    show_default=True,
)
def down(run_dir: Path) -> None:
    """Stop every service in reverse start order, then supervisord."""
    configure_logging("console", "info", service="down")
    config_path = run_dir / "supervisord.conf"
    if not config_path.exists():
        raise click.ClickException(f"nothing to stop: no {config_path}")
    result = _supervisorctl(config_path, "shutdown")
    if result.returncode != 0 and "refused connection" not in result.stdout + result.stderr:
        raise click.ClickException(f"supervisorctl shutdown failed: {result.stdout.strip()}")
    pidfile = run_dir / "supervisord.pid"
    deadline = time.monotonic() + 30.0
    while pidfile.exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    click.echo("down" if not pidfile.exists() else "supervisord still running")


@click.command()
@click.option("--connect", default=DEFAULT_ENDPOINT, show_default=True)
@click.option("--cell", default="lab", show_default=True)
@click.option(
    "--run-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("runs/up"),
    show_default=True,
)
def status(connect: str, cell: str, run_dir: Path) -> None:
    """Live services (from liveliness tokens) and what supervisord thinks of them."""
    configure_logging("console", "info", service="status")
    try:
        with open_session(BusConfig(connect=(connect,), cell=cell, connect_timeout_s=2.0)) as s:
            bus = Bus(s, service="kobo-cli", keys=Keys(cell))
            live = bus.alive_services()
            bus.close()
    except BusError as exc:
        raise click.ClickException(f"no router at {connect}") from exc
    click.echo("live: " + (", ".join(live) if live else "(none)"))
    config_path = run_dir / "supervisord.conf"
    if config_path.exists():
        click.echo(_supervisorctl(config_path, "status").stdout.rstrip())
