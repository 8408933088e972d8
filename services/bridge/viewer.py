"""Spawning the installed ``rerun`` CLI: a web viewer bound to 127.0.0.1, or a native one.

The SDK's serve helpers (``serve_web_viewer``, ``serve_grpc``) bind 0.0.0.0, so the bridge
instead spawns the CLI that ships with rerun-sdk::

    rerun --serve-web --bind 127.0.0.1 --port <grpc_port> --web-viewer-port <web_port>

which hosts the web viewer over HTTP and a gRPC proxy that the SDK streams to
(``rerun+http://127.0.0.1:<grpc_port>/proxy``). With a URL or file argument the CLI serves
only the web viewer for that source.

Analytics: the 0.41 CLI has no switch other than its config file (``rerun analytics
disable`` writes ``<config dir>/rerun/analytics.json`` for the whole user account). So every
process spawned here gets its own ``XDG_CONFIG_HOME`` holding an ``analytics.json`` with
``analytics_enabled: false``: the user's own settings are left alone, and a config the CLI
cannot parse leaves analytics off too (it fails to initialise them).

The viewer dies with its parent. The CLI is started through util-linux's ``setpriv
--pdeathsig KILL`` (a well-kept tool of every Debian system; ``setpriv`` execs the CLI, so
the pid is the viewer's): the kernel kills the viewer when the thread that spawned it ends
-- a ``kill -9`` of the bridge included -- so no orphan keeps the ports. (PR_SET_PDEATHSIG
follows the spawning *thread*: the bridge starts its viewer from ``start()``, on the
thread that runs the service for its whole life.) As a second line, a ``pid_file``
records the viewer's pid and start time: a new viewer first stops a leftover one named
there (:func:`stop_leftover`), waits for its ports to be free, and ``kobo down`` checks
the same file. Without ``setpriv`` (not Linux) the viewer is spawned as before.

This module does not import rerun; it only locates the ``rerun_cli`` package's binary.

Errors: :class:`ViewerError` (binary missing, port taken, server not up in time).
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
import urllib.parse
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from kobo.common.errors import KoboError
from kobo.common.net import free_port

__all__ = [
    "LiveViewer",
    "ViewerError",
    "free_port",
    "grpc_url",
    "leftover",
    "private_env",
    "rerun_binary",
    "stop_leftover",
    "web_url",
]


class ViewerError(KoboError, RuntimeError):
    """The rerun viewer process could not be started (message is one line)."""


def rerun_binary() -> Path:
    """The ``rerun`` executable bundled with the installed rerun-sdk."""
    spec = importlib.util.find_spec("rerun_cli")  # located, not imported
    if spec is None or spec.origin is None:
        raise ViewerError("rerun-sdk is not installed (no rerun_cli package)")
    binary = Path(spec.origin).parent / "rerun"
    if not binary.is_file():
        raise ViewerError(f"rerun binary not found at {binary}")
    return binary


def grpc_url(host: str, grpc_port: int) -> str:
    """The SDK/viewer URL of a gRPC proxy."""
    return f"rerun+http://{host}:{grpc_port}/proxy"


def web_url(host: str, web_port: int, source: str | None = None) -> str:
    """The browser URL of a web viewer, optionally pointed at ``source`` (gRPC URL)."""
    base = f"http://{host}:{web_port}/"
    return base if source is None else base + "?url=" + urllib.parse.quote(source, safe="")


def private_env(config_home: Path) -> dict[str, str]:
    """The environment for a spawned CLI: a private config dir with analytics disabled."""
    rerun_dir = config_home / "rerun"
    rerun_dir.mkdir(parents=True, exist_ok=True)
    config = {
        "analytics_enabled": False,
        "analytics_id": "kobo-analytics-disabled",
        "metadata": {},
        "config_file_path": str(rerun_dir / "analytics.json"),
        "data_dir_path": str(config_home / "analytics-data"),
    }
    (rerun_dir / "analytics.json").write_text(json.dumps(config), encoding="utf-8")
    env = dict(os.environ)
    env["XDG_CONFIG_HOME"] = str(config_home)
    return env


def _port_open(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


def _check_free(host: str, port: int, what: str, wait_s: float = 0.0) -> None:
    """Raise unless ``host:port`` can be bound, retrying for ``wait_s`` (a viewer that was
    just killed releases its ports a moment later)."""
    deadline = time.monotonic() + wait_s
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the viewer binds
            try:
                probe.bind((host, port))
                return
            except OSError as exc:
                if time.monotonic() >= deadline:
                    raise ViewerError(f"{what} {host}:{port} is not free: {exc.strerror}") from exc
        time.sleep(0.1)  # polling a port another process is releasing


def _start_ticks(pid: int) -> int | None:
    """The start time of process ``pid`` in clock ticks since boot (None: no such process)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # Fields 3 (state) and 22 (start time); the command name (field 2) may hold spaces, so
    # split after its ')'. A zombie holds no ports and is not running: None.
    fields = stat.rsplit(")", 1)[1].split()
    return None if fields[0] in ("Z", "X") else int(fields[19])


def leftover(pid_file: Path) -> int | None:
    """The pid of a viewer recorded in ``pid_file`` that is still running, else None.

    The file holds ``<pid> <start ticks>`` (the pid first, as ``kobo down`` reads every
    ``*.pid`` of a run dir). The recorded start time must match, so a recycled pid is never
    taken for the viewer.
    """
    try:
        pid_text, ticks_text = pid_file.read_text(encoding="utf-8").split()[:2]
        pid, ticks = int(pid_text), int(ticks_text)
    except (OSError, ValueError):
        return None
    return pid if _start_ticks(pid) == ticks else None


def stop_leftover(pid_file: Path, timeout_s: float = 5.0) -> int | None:
    """Kill the viewer recorded in ``pid_file`` if it still runs; remove the file.

    Returns the pid that was stopped (None when nothing was left).
    """
    pid = leftover(pid_file)
    if pid is not None:
        try:
            os.killpg(pid, signal.SIGKILL)  # its own process group (start_new_session)
        except ProcessLookupError:
            pass
        except PermissionError:
            os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + timeout_s
        while leftover(pid_file) is not None and time.monotonic() < deadline:
            time.sleep(0.05)  # waiting for the kernel to reap a killed process
    pid_file.unlink(missing_ok=True)
    return pid


def _write_pid_file(pid_file: Path, pid: int, ports: list[int]) -> None:
    from kobo.common.persist import atomic_write_bytes

    ports_text = " ".join(str(p) for p in ports)
    atomic_write_bytes(pid_file, f"{pid} {_start_ticks(pid)} ports {ports_text}\n".encode())


def _with_parent_death_signal(cmd: list[str]) -> list[str]:
    setpriv = shutil.which("setpriv")
    return cmd if setpriv is None else [setpriv, "--pdeathsig", "KILL", "--", *cmd]


class LiveViewer:
    """A ``rerun --serve-web`` child process bound to ``host`` (127.0.0.1 by default).

    Without ``sources`` it hosts the gRPC proxy on ``grpc_port`` that an SDK streams to;
    with ``.rrd`` files it serves them on ``grpc_port``; with gRPC URLs (a running
    bridge's proxy) it hosts only the web viewer, pointed at them.
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        web_port: int = 9090,
        grpc_port: int = 9876,
        sources: Sequence[str] = (),
        server_memory_limit: str = "256MiB",
        newest_first: bool = True,
        pid_file: Path | None = None,
        port_wait_s: float = 3.0,
    ) -> None:
        self.host = host
        self.web_port = web_port
        self.grpc_port = grpc_port
        self.sources = tuple(sources)
        self.server_memory_limit = server_memory_limit
        self.newest_first = newest_first
        self.pid_file = pid_file
        # A viewer killed a moment ago (its parent's death) releases its ports only once
        # its last thread is gone: a restarted bridge waits that long for them.
        self.port_wait_s = port_wait_s
        self._process: subprocess.Popen[bytes] | None = None
        self._config_home: Path | None = None
        self._stderr: IO[bytes] | None = None

    @property
    def serves_proxy(self) -> bool:
        """True when this process hosts a gRPC server on ``grpc_port``: the proxy an SDK
        streams to (no sources) or the server of the given files. Only URL sources are
        shown directly by the web viewer."""
        return not any("://" in source for source in self.sources)

    @property
    def grpc_url(self) -> str:
        return grpc_url(self.host, self.grpc_port)

    @property
    def url(self) -> str:
        """What to open in a browser."""
        if self.serves_proxy:
            return web_url(self.host, self.web_port, self.grpc_url)
        return web_url(
            self.host, self.web_port, self.sources[0] if len(self.sources) == 1 else None
        )

    def command(self) -> list[str]:
        cmd = [
            str(rerun_binary()),
            "--serve-web",
            "--bind",
            self.host,
            "--web-viewer-port",
            str(self.web_port),
            "--port",
            str(self.grpc_port),
            "--server-memory-limit",
            self.server_memory_limit,
        ]
        if self.newest_first and self.serves_proxy:
            # A viewer opened late gets the present first, then the history: it is live at
            # once instead of replaying minutes of buffered stream.
            cmd.append("--newest-first")
        return [*cmd, *self.sources]

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    def start(self, timeout_s: float = 15.0) -> None:
        """Spawn the CLI and wait until its servers accept connections.

        A leftover viewer named in ``pid_file`` is stopped first, and the ports get a few
        seconds to be released.
        """
        wait_s = self.port_wait_s
        if self.pid_file is not None and stop_leftover(self.pid_file) is not None:
            wait_s = max(wait_s, 5.0)
        _check_free(self.host, self.web_port, "web viewer port", wait_s)
        ports = [self.web_port]
        if self.serves_proxy:
            _check_free(self.host, self.grpc_port, "gRPC port", wait_s)
            ports.append(self.grpc_port)
        self._config_home = Path(tempfile.mkdtemp(prefix="kobo-rerun-"))
        # The child's output file lives as long as the child; closed in close().
        self._stderr = (self._config_home / "rerun.log").open("wb")
        try:
            self._process = subprocess.Popen(
                _with_parent_death_signal(self.command()),
                stdin=subprocess.DEVNULL,
                stdout=self._stderr,
                stderr=self._stderr,
                env=private_env(self._config_home),
                start_new_session=True,  # its own process group: stopped as a whole
            )
        except OSError as exc:
            self.close()
            raise ViewerError(f"cannot start the rerun viewer: {exc}") from exc
        deadline = time.monotonic() + timeout_s
        while not all(_port_open(self.host, port) for port in ports):
            if self._process.poll() is not None:
                tail = self._log_tail()
                self.close()
                raise ViewerError(f"rerun viewer exited at start: {tail}")
            if time.monotonic() >= deadline:
                self.close()
                raise ViewerError(f"rerun viewer not serving on {ports} after {timeout_s} s")
            time.sleep(0.05)  # readiness poll of a child process, not test synchronisation
        if self.pid_file is not None:
            try:
                _write_pid_file(self.pid_file, self._process.pid, ports)
            except OSError as exc:
                self.close()
                raise ViewerError(f"{self.pid_file}: cannot write the viewer pid: {exc}") from exc

    def wait(self) -> int:
        """Block until the viewer exits; its exit code."""
        if self._process is None:
            return 0
        return self._process.wait()

    def _log_tail(self) -> str:
        if self._stderr is None:
            return ""
        self._stderr.flush()
        text = Path(self._stderr.name).read_text(encoding="utf-8", errors="replace")
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        return lines[-1] if lines else "(no output)"

    def close(self, timeout_s: float = 5.0) -> None:
        """Stop the viewer's process group (SIGTERM, then SIGKILL) and clean up."""
        process, self._process = self._process, None
        if process is not None and process.poll() is None:
            try:
                os.killpg(process.pid, signal.SIGTERM)
                process.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(process.pid, signal.SIGKILL)
                process.wait(timeout=timeout_s)
            except ProcessLookupError:
                pass
        if process is not None and self.pid_file is not None:
            self.pid_file.unlink(missing_ok=True)
        if self._stderr is not None:
            self._stderr.close()
            self._stderr = None
        if self._config_home is not None:
            shutil.rmtree(self._config_home, ignore_errors=True)
            self._config_home = None
