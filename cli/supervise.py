"""``kobo up`` / ``kobo down`` / ``kobo status``: Kobo under supervisord.

supervisord (a well-kept supervisor; circus has been unmaintained for long stretches and
honcho never restarts anything) gives us, from one generated config file:

- start order by ``priority`` (router -> sim -> services -> injectors) and reverse stop;
- restart on crash (``autorestart``) with a growing delay while a program keeps failing
  to stay up ``startsecs`` (supervisord's BACKOFF state: +1 s per retry);
- stop of whole process groups (``stopasgroup``/``killasgroup``), SIGTERM first;
- one log file per service in ``<run-dir>/logs/``.

``kobo up`` never says "up" about something that is not: it refuses at once (one line) when
its router cannot listen (an endpoint in use, e.g. by another stack), waits for the router's
ready file and checks that the router its own session reaches is that one, and reports the
services whose liveliness tokens did not come. Everything it keeps lives under
``--run-dir``: ``supervisord.conf``, ``logs/``, the services' configs (``config/``) and
state (``state/``: goal models, skill library and its log, Q tables), the recording, the
console's token and ``stack.json`` (how to reach the stack). ``kobo status`` and
``kobo down`` find the stack from ``stack.json`` without flags: the default run dir, or else
the one stack registered as running in ``$KOBO_STATE_HOME`` (default
``~/.local/state/kobo``).

Deployment flags: ``--secure DIR`` (the profile of ``kobo secure init``: TLS on
``tls/127.0.0.1:7447``, each service with its own credentials), ``--connect-router
ENDPOINT`` (mesh this stack's router with another host's), ``--only`` (this host's
services), ``--colocate a,b`` (services in one process, :mod:`kobo.cli.colocate`).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import secrets
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import click
import msgspec

from kobo.cli.router import endpoint_host, is_loopback_endpoint
from kobo.cli.secure import (
    DEFAULT_SECURE_ENDPOINT,
    OBSERVER,
    SecureProfile,
    SecureProfileError,
    group_name,
    principal_for,
)
from kobo.common.bus import (
    DEFAULT_ENDPOINT,
    Bus,
    BusConfig,
    BusError,
    open_session,
    read_zenoh_file,
)
from kobo.common.config import ConfigError, write_config
from kobo.common.keys import Keys
from kobo.common.logs import configure_logging
from kobo.common.persist import atomic_write_text
from kobo.services.bridge.viewer import grpc_url, web_url
from kobo.services.graph import Node, nodes

__all__ = [
    "Stack",
    "down",
    "find_stack",
    "local_endpoint",
    "port_in_use",
    "render_config",
    "status",
    "up",
]

SCENARIOS = ("none", "salad", "pickplace")
DEFAULT_RUN_DIR = Path("runs/up")
CONSOLE_PORT = 8765


def viewer_pid_file(run_dir: Path) -> Path:
    """Where the bridge of ``kobo up`` keeps its viewer's pid (``kobo down`` reads it)."""
    return run_dir / "bridge-viewer.pid"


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
        "chmod=0700",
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


# --- where a stack is ----------------------------------------------------------------------------
class Stack(msgspec.Struct, frozen=True, kw_only=True):
    """What ``kobo up`` wrote to ``<run-dir>/stack.json``: how to reach the stack."""

    run_dir: str
    connect: str  # the endpoint this host's clients use
    listen: tuple[str, ...]
    cell: str
    secure: str = ""  # the secure profile directory ("" = none)
    zenoh_config: str = ""  # the user's --zenoh-config ("" = none)
    console_url: str = ""
    viewer_url: str = ""
    programs: tuple[str, ...] = ()

    def watch_config(self) -> str | None:
        """The zenoh config a tool that only watches uses (the observer under --secure)."""
        if self.secure:
            return str(SecureProfile(Path(self.secure)).client_config(OBSERVER))
        return self.zenoh_config or None


def _state_home() -> Path:
    env = os.environ.get("KOBO_STATE_HOME")
    if env:
        return Path(env)
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "kobo"


def _registry_entry(run_dir: Path) -> Path:
    digest = hashlib.sha1(str(run_dir.resolve()).encode()).hexdigest()[:16]
    return _state_home() / "stacks" / f"{digest}.json"


def _supervisord_alive(run_dir: Path) -> bool:
    pidfile = run_dir / "supervisord.pid"
    try:
        pid = int(pidfile.read_text().strip())
    except (OSError, ValueError):
        return False
    return _pid_alive(pid)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie is not running
        return Path(f"/proc/{pid}/stat").read_text().split(") ", 1)[1][0] != "Z"
    except (OSError, IndexError):
        return True


def _read_stack(run_dir: Path) -> Stack | None:
    try:
        return msgspec.json.decode((run_dir / "stack.json").read_bytes(), type=Stack)
    except (OSError, msgspec.DecodeError, msgspec.ValidationError):
        return None


def find_stack(run_dir: Path | None) -> tuple[Path, Stack | None]:
    """The run dir to act on: the one given, else the one running stack (the default run
    dir's or a registered one), else the default run dir if it holds a stack."""
    if run_dir is not None:
        return run_dir, _read_stack(run_dir)
    running: dict[Path, Path] = {}
    if _supervisord_alive(DEFAULT_RUN_DIR):
        running[DEFAULT_RUN_DIR.resolve()] = DEFAULT_RUN_DIR
    for entry in sorted((_state_home() / "stacks").glob("*.json")):
        try:
            candidate = Path(json.loads(entry.read_text())["run_dir"])
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if _supervisord_alive(candidate):
            running.setdefault(candidate.resolve(), candidate)
        else:
            with contextlib.suppress(OSError):
                entry.unlink()  # a stack that is gone: forget it
    if len(running) == 1:
        found = next(iter(running.values()))
        return found, _read_stack(found)
    if len(running) > 1:
        raise click.ClickException(
            "several stacks are up: "
            + ", ".join(str(p) for p in running.values())
            + "; choose one with --run-dir"
        )
    if (DEFAULT_RUN_DIR / "supervisord.conf").exists():
        return DEFAULT_RUN_DIR, _read_stack(DEFAULT_RUN_DIR)
    raise click.ClickException(
        f"no stack is up (nothing in {DEFAULT_RUN_DIR}, none registered); "
        "start one with `kobo up` or name it with --run-dir"
    )


# --- endpoints and ports -------------------------------------------------------------------------
def local_endpoint(listen: str) -> str:
    """The endpoint a process on this host connects to for a router listening on ``listen``."""
    proto, _, address = listen.partition("/")
    host = endpoint_host(listen)
    local = {"0.0.0.0": "127.0.0.1", "::": "::1"}.get(host)
    if local is None:
        return listen
    port = address.rpartition(":")[2]
    return f"{proto}/{'[::1]' if local == '::1' else local}:{port}"


def port_in_use(endpoint: str) -> str | None:
    """Why a router could not listen on ``endpoint`` now (None: it can, as far as we see).

    SO_REUSEADDR as zenoh sets it: a socket of a stack that just stopped (TIME_WAIT) does not
    count, a listener does.
    """
    proto = endpoint.partition("/")[0]
    if proto not in ("tcp", "tls", "quic", "udp"):
        return None
    address = endpoint.split("/", 1)[1].split("#", 1)[0].split("?", 1)[0]
    port_text = address.rpartition(":")[2]
    try:
        port = int(port_text)
    except ValueError:
        return f"{endpoint}: no port"
    if port == 0:
        return None
    host = endpoint_host(endpoint)
    kind = socket.SOCK_DGRAM if proto in ("udp", "quic") else socket.SOCK_STREAM
    try:
        infos = socket.getaddrinfo(host, port, type=kind)
    except socket.gaierror as exc:
        return f"{endpoint}: cannot resolve {host} ({exc.strerror})"
    family, _, _, _, sockaddr = infos[0]
    with socket.socket(family, kind) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind(sockaddr)
        except OSError as exc:
            return f"{endpoint}: {exc.strerror.lower() if exc.strerror else exc}"
    return None


# --- the stack's programs ------------------------------------------------------------------------
@dataclass
class _Plan:
    """Everything `kobo up` decided before it starts anything."""

    run_dir: Path
    listen: tuple[str, ...]
    connect: str
    cell: str
    profile: SecureProfile | None
    zenoh_config: Path | None
    programs: list[tuple[Node, list[str]]] = field(default_factory=list)
    expected: set[str] = field(default_factory=set)  # liveliness tokens to wait for

    def client_config(self, node_name: str) -> Path | None:
        if self.profile is not None:
            path = self.profile.client_config(principal_for(node_name))
            if not path.is_file():
                raise click.UsageError(
                    f"the secure profile {self.profile.root} has no credentials for "
                    f"{node_name!r}; run `kobo secure init {self.profile.root} --force "
                    f"--colocate {node_name.replace('+', ',')}`"
                )
            return path
        return self.zenoh_config


def _service_configs(run_dir: Path, library: Path | None, learn: Path | None) -> dict[str, Path]:
    """Typed configs that keep every service's state under ``run_dir/state``."""
    from kobo.services.learner.config import LearnerConfig
    from kobo.services.perception.config import PerceptionServiceConfig
    from kobo.services.skills.config import SkillsConfig

    state = (run_dir / "state").resolve()
    config_dir = run_dir / "config"
    skills = SkillsConfig(
        library_path=str((library or state / "skills" / "library.kobo").resolve()),
        demo_log_path=str(state / "skills" / "demonstrations.log"),
        learn_dir=str(learn.resolve()) if learn is not None else "",
    )
    return {
        "perception": write_config(
            config_dir / "perception.toml",
            PerceptionServiceConfig(state_dir=str(state / "perception")),
            "perception",
        ),
        "skills": write_config(config_dir / "skills.toml", skills, "skills"),
        "learner": write_config(
            config_dir / "learner.toml",
            LearnerConfig(state_path=str(state / "learner" / "{task}.npz")),
            "learner",
        ),
    }


def _groups(colocate: tuple[str, ...], chosen: list[Node]) -> list[list[Node]]:
    by_name = {n.name: n for n in chosen}
    groups: list[list[Node]] = []
    taken: set[str] = set()
    from kobo.cli.colocate import colocatable

    can = colocatable()
    for value in colocate:
        names = [n.strip() for n in value.split(",") if n.strip()]
        if len(set(names)) < 2:
            raise click.UsageError(f"--colocate {value!r}: name two or more services")
        for name in names:
            if name not in can:
                raise click.UsageError(
                    f"--colocate {value!r}: {name!r} cannot share a process "
                    f"(choose from {', '.join(sorted(can))})"
                )
            if name not in by_name:
                raise click.UsageError(f"--colocate {value!r}: {name!r} is not started here")
            if name in taken:
                raise click.UsageError(f"--colocate: {name!r} is in two groups")
            taken.add(name)
        groups.append([n for n in chosen if n.name in names])
    return groups


def _plan_programs(
    plan: _Plan,
    chosen: list[Node],
    groups: list[list[Node]],
    configs: dict[str, Path],
    bridge_flags: list[str],
    teach_flags: list[str],
    connect_router: tuple[str, ...],
) -> None:
    grouped = {n.name: g for g in groups for n in g}
    for node in chosen:
        if node.name == "router":
            command = [kobo_executable(), "router", "--log-format", "json"]
            for endpoint in plan.listen:
                command += ["--listen", endpoint]
            for endpoint in connect_router:
                command += ["--connect", endpoint]
            command += ["--ready-file", str((plan.run_dir / "router.ready").resolve())]
            router_config = (
                plan.profile.router_config if plan.profile is not None else plan.zenoh_config
            )
            if router_config is not None:
                command += ["--zenoh-config", str(router_config.resolve())]
            plan.programs.append((node, command))
            continue
        if node.name in grouped:
            group = grouped[node.name]
            if group[0] is not node:
                continue
            name = group_name(n.name for n in group)
            member = Node(
                name,
                ("colocate", *(n.name for n in group)),
                min(n.priority for n in group),
                group[0].module,
                stop_timeout_s=max(n.stop_timeout_s for n in group),
            )
            extra: list[str] = []
            for n in group:
                if n.name in configs:
                    extra += ["--config", f"{n.name}={configs[n.name].resolve()}"]
            plan.programs.append(
                (
                    member,
                    node_command(member, plan.connect, plan.cell, extra, plan.client_config(name)),
                )
            )
            plan.expected |= {n.name for n in group}
            continue
        extra = []
        if node.name in configs:
            extra = ["--config", str(configs[node.name].resolve())]
        if node.name == "bridge":
            extra = bridge_flags
        if node.name == "teach":
            extra = teach_flags
        command = node_command(node, plan.connect, plan.cell, extra, plan.client_config(node.name))
        plan.programs.append((node, command))
        plan.expected.add(node.name)


# --- waiting for the stack -----------------------------------------------------------------------
def _program_state(config_path: Path, name: str) -> str:
    out = _supervisorctl(config_path, "status", name).stdout.split()
    return out[1] if len(out) > 1 else "UNKNOWN"


def _last_error(log_path: Path) -> str:
    """The last line of a program's log that says why it stopped (one line)."""
    try:
        lines = [line.strip() for line in log_path.read_text(errors="replace").splitlines()]
    except OSError:
        return "no log"
    for line in reversed(lines):
        if line.startswith("Error:") or "cannot open" in line or "error" in line.lower():
            return line.removeprefix("Error: ")[:300]
    return lines[-1][:300] if lines else "no output"


def _wait_for_router(plan: _Plan, config_path: Path, timeout_s: float) -> str:
    """The router's zid once its ready file appears; ClickException if it exits first."""
    ready = plan.run_dir / "router.ready"
    deadline = time.monotonic() + timeout_s
    next_check = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        try:
            return str(json.loads(ready.read_text())["zid"])
        except (OSError, ValueError, KeyError):
            pass
        if time.monotonic() >= next_check:  # supervisorctl is a process: ask once a second
            next_check += 1.0
            if _program_state(config_path, "router") in ("BACKOFF", "FATAL", "EXITED"):
                reason = _last_error(plan.run_dir / "logs" / "router.log")
                listen = ", ".join(plan.listen)
                raise click.ClickException(f"router cannot listen on {listen}: {reason}")
        time.sleep(0.05)  # polling a file and supervisord, not synchronising threads
    raise click.ClickException(f"router did not come up within {timeout_s:.0f} s")


def wait_for_tokens(
    endpoint: str,
    cell: str,
    names: set[str],
    timeout_s: float,
    zenoh_config: Path | None = None,
    router_zid: str | None = None,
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
        if router_zid is not None:
            routers = [str(z) for z in session.info.routers_zid()]
            if router_zid not in routers:
                raise BusError(
                    f"another router answers at {endpoint} ({', '.join(routers)}), not ours"
                )
        bus = Bus(session, service="kobo-cli", keys=Keys(cell))
        seen = bus.wait_for_services(names, timeout_s)
        bus.close()
    return seen, time.monotonic() - started


def _shutdown(config_path: Path, run_dir: Path) -> None:
    _supervisorctl(config_path, "shutdown")
    deadline = time.monotonic() + 30.0
    while _supervisord_alive(run_dir) and time.monotonic() < deadline:
        time.sleep(0.1)


# --- the commands --------------------------------------------------------------------------------
_RUN_DIR = click.option(
    "--run-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help=f"Where the stack keeps everything [default: {DEFAULT_RUN_DIR}; status/down: "
    "the running stack].",
)


@click.command()
@click.option(
    "--listen",
    multiple=True,
    help=f"Router endpoint (repeatable) [default: {DEFAULT_ENDPOINT}; "
    f"with --secure {DEFAULT_SECURE_ENDPOINT}]. Beyond loopback only with --secure.",
)
@click.option("--cell", default="lab", show_default=True)
@click.option("--only", multiple=True, help="Start only these services (plus the router).")
@click.option("--inject", "scenario", type=click.Choice(SCENARIOS), default="none")
@click.option("--subject", default="alice", show_default=True, help="Injected subject name.")
@click.option("--seed", default=1, show_default=True, help="Scenario seed.")
@_RUN_DIR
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
    "--console-port",
    type=click.IntRange(1, 65535),
    default=CONSOLE_PORT,
    show_default=True,
    help="Teacher console port (on 127.0.0.1).",
)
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
@click.option(
    "--secure",
    "secure_dir",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Run on the secure profile of `kobo secure init DIR` (TLS, users, ACL).",
)
@click.option(
    "--connect-router",
    multiple=True,
    help="Mesh this stack's router with another host's (repeatable), e.g. tls/10.0.0.1:7447.",
)
@click.option(
    "--colocate",
    multiple=True,
    metavar="A,B",
    help="Run these services in one process, one session (repeatable groups).",
)
@click.option(
    "--library",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Skill library the skills service loads and keeps [default: <run-dir>/state/skills].",
)
@click.option(
    "--learn",
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    default=None,
    help="Directory of demonstration CSVs the skills service learns on start.",
)
@click.option("--foreground", is_flag=True, help="Keep supervisord in the foreground.")
@click.option("--wait-s", default=30.0, show_default=True, help="Wait this long for tokens.")
def up(
    listen: tuple[str, ...],
    cell: str,
    only: tuple[str, ...],
    scenario: str,
    subject: str,
    seed: int,
    run_dir: Path | None,
    record: Path | None,
    serve: bool,
    web_port: int,
    grpc_port: int,
    console_port: int,
    zenoh_config: Path | None,
    secure_dir: Path | None,
    connect_router: tuple[str, ...],
    colocate: tuple[str, ...],
    library: Path | None,
    learn: Path | None,
    foreground: bool,
    wait_s: float,
    mcap: Path | None = None,
) -> None:
    """Start the router and the services under supervisord (restart on crash)."""
    configure_logging("console", "info", service="up")
    run_dir = run_dir or DEFAULT_RUN_DIR
    config_path = run_dir / "supervisord.conf"
    if _supervisord_alive(run_dir):
        raise click.ClickException(f"already up (run dir {run_dir}); run `kobo down` first")
    profile: SecureProfile | None = None
    if secure_dir is not None:
        if zenoh_config is not None:
            raise click.UsageError(
                "--secure and --zenoh-config exclude each other: tune DIR/router.json5 and "
                "DIR/clients/*.json5 instead"
            )
        try:
            profile = SecureProfile.open(secure_dir)
        except SecureProfileError as exc:
            raise click.UsageError(str(exc)) from exc
    listen = listen or ((DEFAULT_SECURE_ENDPOINT,) if profile else (DEFAULT_ENDPOINT,))
    for endpoint in listen:
        if profile is not None and not endpoint.startswith(("tls/", "quic/")):
            raise click.UsageError(f"--listen {endpoint}: the secure profile listens on tls/")
    exposed = [e for e in listen if not is_loopback_endpoint(e)]
    if exposed and profile is None:
        click.echo(
            f"WARNING: the router will listen beyond loopback ({', '.join(exposed)}) without "
            "--secure: anyone who reaches it can move the robot. See deploy/README.md.",
            err=True,
        )
    try:
        chosen = nodes(only)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    if scenario != "none":
        chosen.append(injector_node(scenario, subject, seed))
    if mcap is not None:  # first after the router: it sees the services start
        chosen.append(Node("record", ("record", str(mcap.resolve())), 15, "kobo.cli.record"))
    groups = _groups(colocate, chosen)
    if zenoh_config is not None:
        try:
            read_zenoh_file(str(zenoh_config))
        except ConfigError as exc:
            raise click.UsageError(str(exc)) from exc
    has_router = any(n.name == "router" for n in chosen)
    for endpoint in listen if has_router else ():
        busy = port_in_use(endpoint)
        if busy is not None:
            raise click.ClickException(
                f"router cannot listen on {busy} (another stack? `kobo status`)"
            )
    has_teach = any(n.name == "teach" for n in chosen)
    if has_teach:
        busy = port_in_use(f"tcp/127.0.0.1:{console_port}")
        if busy is not None:
            raise click.ClickException(f"console cannot listen on {busy}; choose --console-port")
    (run_dir / "logs").mkdir(parents=True, exist_ok=True)
    with contextlib.suppress(FileNotFoundError):
        (run_dir / "router.ready").unlink()
    plan = _Plan(
        run_dir=run_dir,
        listen=listen,
        connect=local_endpoint(listen[0]),
        cell=cell,
        profile=profile,
        zenoh_config=zenoh_config,
    )
    bridge_flags = ["--record", str((record or run_dir / "kobo.rrd").resolve())]
    if serve:
        bridge_flags += ["--serve", "--web-port", str(web_port), "--grpc-port", str(grpc_port)]
        # The bridge keeps its viewer's pid here: `down` finds a leftover one among the
        # run dir's pid files, and a restarted bridge stops it before taking the ports.
        bridge_flags += ["--viewer-pid-file", str(viewer_pid_file(run_dir).resolve())]
    else:
        bridge_flags += ["--no-serve"]
    token = secrets.token_urlsafe(24)
    token_file = (run_dir / "console.token").resolve()
    if has_teach:
        atomic_write_text(token_file, token + "\n")
        os.chmod(token_file, 0o600)
    teach_flags = ["--port", str(console_port), "--token-file", str(token_file)]
    configs = _service_configs(run_dir, library, learn)
    _plan_programs(plan, chosen, groups, configs, bridge_flags, teach_flags, connect_router)
    config_path.write_text(render_config(run_dir, plan.programs, nodaemon=foreground))
    console_url = f"http://127.0.0.1:{console_port}/?token={token}" if has_teach else ""
    viewer_url = ""
    if serve and any(node.name == "bridge" for node in chosen):
        viewer_url = web_url("127.0.0.1", web_port, grpc_url("127.0.0.1", grpc_port))
    stack = Stack(
        run_dir=str(run_dir.resolve()),
        connect=plan.connect,
        listen=listen,
        cell=cell,
        secure=str(profile.root) if profile is not None else "",
        zenoh_config=str(zenoh_config.resolve()) if zenoh_config is not None else "",
        console_url=console_url,
        viewer_url=viewer_url,
        programs=tuple(node.name for node, _ in plan.programs),
    )
    atomic_write_text(run_dir / "stack.json", msgspec.json.encode(stack).decode() + "\n")
    entry = _registry_entry(run_dir)
    entry.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(entry, json.dumps({"run_dir": stack.run_dir}) + "\n")
    exe = Path(sys.executable).parent / "supervisord"
    if foreground:
        os.execv(str(exe), [str(exe), "-c", str(config_path)])
    subprocess.run([str(exe), "-c", str(config_path)], check=True)
    try:
        zid = _wait_for_router(plan, config_path, wait_s) if has_router else None
        seen, elapsed_s = wait_for_tokens(
            plan.connect, cell, plan.expected, wait_s, _watch_path(stack), zid
        )
    except (click.ClickException, BusError) as exc:
        _shutdown(config_path, run_dir)
        with contextlib.suppress(OSError):
            entry.unlink()
        message = exc.message if isinstance(exc, click.ClickException) else str(exc)
        raise click.ClickException(f"{message} (stopped; logs in {run_dir / 'logs'})") from exc
    for node, _ in plan.programs:
        members = node.name.split("+")
        up_now = node.name == "router" or all(m in seen for m in members)
        click.echo(f"{node.name:<24} {'up' if up_now else 'NOT UP'}")
    click.echo(f"logs: {run_dir / 'logs'}   ({elapsed_s:.1f} s)")
    if viewer_url:
        click.echo(f"viewer: {viewer_url}")
    if console_url:
        click.echo(f"console: {console_url}")
    if not plan.expected <= seen:
        raise click.ClickException(
            f"not up after {wait_s:.0f} s: {', '.join(sorted(plan.expected - seen))} "
            f"(see {run_dir / 'logs'})"
        )


def _watch_path(stack: Stack) -> Path | None:
    path = stack.watch_config()
    return Path(path) if path else None


def _leftovers(run_dir: Path, pids: dict[str, int]) -> list[tuple[str, int]]:
    """Processes of the stack still running: programs, and pid files left in ``run_dir``."""
    alive = [(name, pid) for name, pid in pids.items() if _pid_alive(pid)]
    for pidfile in sorted(run_dir.rglob("*.pid")):
        if pidfile.name == "supervisord.pid":
            continue
        try:
            pid = int(pidfile.read_text().split()[0])
        except (OSError, ValueError, IndexError):
            continue
        if _pid_alive(pid) and pid not in {p for _, p in alive}:
            alive.append((pidfile.stem, pid))
    return alive


def _program_pids(config_path: Path) -> dict[str, int]:
    pids: dict[str, int] = {}
    for line in _supervisorctl(config_path, "status").stdout.splitlines():
        parts = line.split()
        if len(parts) >= 4 and parts[1] == "RUNNING" and parts[2] == "pid":
            with contextlib.suppress(ValueError):
                pids[parts[0]] = int(parts[3].rstrip(","))
    return pids


@click.command()
@_RUN_DIR
def down(run_dir: Path | None) -> None:
    """Stop every service in reverse start order, then supervisord; check nothing is left."""
    configure_logging("console", "info", service="down")
    run_dir, _stack = find_stack(run_dir)
    config_path = run_dir / "supervisord.conf"
    if not config_path.exists():
        raise click.ClickException(f"nothing to stop: no {config_path}")
    pids = _program_pids(config_path)
    result = _supervisorctl(config_path, "shutdown")
    refused = "refused connection" in result.stdout + result.stderr
    if result.returncode != 0 and not refused and _supervisord_alive(run_dir):
        raise click.ClickException(f"supervisorctl shutdown failed: {result.stdout.strip()}")
    deadline = time.monotonic() + 30.0
    while _supervisord_alive(run_dir) and time.monotonic() < deadline:
        time.sleep(0.1)  # polling supervisord's exit, not synchronising threads
    if _supervisord_alive(run_dir):
        raise click.ClickException(f"supervisord still running (run dir {run_dir})")
    left = _leftovers(run_dir, pids)
    for _name, pid in left:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.kill(pid, signal.SIGKILL)
    with contextlib.suppress(OSError):
        _registry_entry(run_dir).unlink()
    if left:
        listed = ", ".join(f"{name} (pid {pid})" for name, pid in left)
        survivors = [f"{n} (pid {p})" for n, p in left if _wait_gone(p)]
        if survivors:
            raise click.ClickException(f"down, but still running: {', '.join(survivors)}")
        click.echo(f"down (left running after shutdown, killed: {listed})")
        raise SystemExit(1)
    click.echo("down")


def _wait_gone(pid: int, timeout_s: float = 5.0) -> bool:
    """True when ``pid`` is still running after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while _pid_alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    return _pid_alive(pid)


@click.command()
@click.option("--connect", default=None, help="Router endpoint [default: the stack's].")
@click.option("--cell", default=None, help="[default: the stack's, else lab]")
@_RUN_DIR
def status(connect: str | None, cell: str | None, run_dir: Path | None) -> None:
    """Live services (from liveliness tokens) and what supervisord thinks of them."""
    configure_logging("console", "info", service="status")
    stack: Stack | None = None
    if connect is None:
        run_dir, stack = find_stack(run_dir)
    elif run_dir is not None:
        stack = _read_stack(run_dir)
    endpoint = connect or (stack.connect if stack else DEFAULT_ENDPOINT)
    cell = cell or (stack.cell if stack else "lab")
    watch = stack.watch_config() if stack is not None and connect is None else None
    config = BusConfig(connect=(endpoint,), cell=cell, connect_timeout_s=2.0, zenoh_config=watch)
    try:
        with open_session(config) as s:
            bus = Bus(s, service="kobo-cli", keys=Keys(cell))
            live = bus.alive_services()
            bus.close()
    except BusError as exc:
        raise click.ClickException(f"no router at {endpoint}") from exc
    except ConfigError as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(f"router: {endpoint}" + ("  (secure)" if stack is not None and stack.secure else ""))
    click.echo("live: " + (", ".join(live) if live else "(none)"))
    if stack is not None and stack.console_url:
        click.echo(f"console: {stack.console_url}")
    if stack is not None and stack.viewer_url:
        click.echo(f"viewer: {stack.viewer_url}")
    if run_dir is not None and (run_dir / "supervisord.conf").exists():
        click.echo(_supervisorctl(run_dir / "supervisord.conf", "status").stdout.rstrip())
