"""The spawned rerun web viewer: bound to 127.0.0.1, analytics off, stopped on close."""

from __future__ import annotations

import json
import socket
import urllib.request
from pathlib import Path

import pytest

from kobo.services.bridge.viewer import LiveViewer, ViewerError, free_port, private_env, web_url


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
            LiveViewer(web_port=port, grpc_port=free_port()).start()
