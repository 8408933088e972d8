"""The spawned rerun web viewer: bound to 127.0.0.1, analytics off, stopped on close, dies
with its parent (issue 11: an orphan kept the ports), leftovers found by their pid file."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import tempfile
import urllib.request
from pathlib import Path

import pytest

from kobo.common.testing import wait_until
from kobo.services.bridge.viewer import (
    LiveViewer,
    ViewerError,
    _start_ticks,
    free_port,
    leftover,
    private_env,
    stop_leftover,
    web_url,
)


def listening_addresses(port: int) -> set[str]:
    """Local IPv4 addresses with a socket in LISTEN state on ``port`` (from /proc)."""
    found = set()
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if state == "0A" and int(hex_port, 16) == port:
            found.add(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
    return found


def test_private_env_disables_analytics(tmp_path: Path) -> None:
    env = private_env(tmp_path)
    assert env["XDG_CONFIG_HOME"] == str(tmp_path)
    config = json.loads((tmp_path / "rerun" / "analytics.json").read_text())
    assert config["analytics_enabled"] is False


def test_web_viewer_is_served_on_loopback_only() -> None:
    viewer = LiveViewer(web_port=free_port(), grpc_port=free_port())
    viewer.start(timeout_s=20.0)
    try:
        assert viewer.url == web_url("127.0.0.1", viewer.web_port, viewer.grpc_url)
        with urllib.request.urlopen(f"http://127.0.0.1:{viewer.web_port}/", timeout=5) as page:
            assert page.status == 200
        assert listening_addresses(viewer.web_port) == {"127.0.0.1"}
        assert listening_addresses(viewer.grpc_port) == {"127.0.0.1"}
    finally:
        viewer.close()
    assert listening_addresses(viewer.web_port) == set()


def test_taken_port_is_a_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(ViewerError, match=f"web viewer port 127.0.0.1:{port} is not free"):
            LiveViewer(web_port=port, grpc_port=free_port(), port_wait_s=0.0).start()


def running_pid(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for a reaper does not: it holds no ports)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


PARENT = """
import sys, time
from pathlib import Path
from kobo.services.bridge.viewer import LiveViewer
viewer = LiveViewer(web_port={web}, grpc_port={grpc}, pid_file=Path({pid_file!r}))
viewer.start(timeout_s=30.0)
print(viewer.pid, flush=True)
time.sleep(600)
"""


def test_the_viewer_dies_with_its_parent_and_its_ports_come_back(tmp_path: Path) -> None:
    web, grpc = free_port(), free_port()
    pid_file = tmp_path / "viewer.pid"
    code = PARENT.format(web=web, grpc=grpc, pid_file=str(pid_file))
    with subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True
    ) as parent:
        try:
            assert parent.stdout is not None
            viewer_pid = int(parent.stdout.readline())
            assert leftover(pid_file) == viewer_pid
            parent.kill()  # kill -9: the parent says nothing to its child
            parent.wait(timeout=10)
            assert wait_until(lambda: not running_pid(viewer_pid), timeout_s=10.0)
        finally:
            if parent.poll() is None:
                parent.kill()
                parent.wait()
    assert leftover(pid_file) is None
    # A restarted bridge gets the same ports back.
    again = LiveViewer(web_port=web, grpc_port=grpc, pid_file=pid_file)
    again.start(timeout_s=20.0)
    try:
        assert leftover(pid_file) == again.pid
    finally:
        again.close()
    assert not pid_file.exists()


def test_a_leftover_viewer_is_stopped_by_the_next_one(tmp_path: Path) -> None:
    # An orphan from a bridge that ran without a parent-death signal (an older version).
    web, grpc = free_port(), free_port()
    pid_file = tmp_path / "viewer.pid"
    orphan = LiveViewer(web_port=web, grpc_port=grpc)
    command = orphan.command()
    with tempfile.TemporaryDirectory() as home:
        process = subprocess.Popen(
            command,
            env=private_env(Path(home)),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        try:
            assert wait_until(lambda: listening_addresses(grpc) != set(), timeout_s=20.0)
            pid_file.write_text(f"{process.pid} {_start_ticks(process.pid)}\n")
            successor = LiveViewer(web_port=web, grpc_port=grpc, pid_file=pid_file)
            successor.start(timeout_s=20.0)
            try:
                assert process.wait(timeout=10) != 0  # killed
                assert leftover(pid_file) == successor.pid != process.pid
            finally:
                successor.close()
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()
    assert stop_leftover(pid_file) is None  # nothing left, nothing to say


def test_a_recycled_pid_is_not_taken_for_the_viewer(tmp_path: Path) -> None:
    pid_file = tmp_path / "viewer.pid"
    pid_file.write_text(f"{os.getpid()} 1\n")  # not our start time
    assert leftover(pid_file) is None
    assert stop_leftover(pid_file) is None and not pid_file.exists()
    pid_file.write_text("{garbage")
    assert leftover(pid_file) is None
