"""`kobo router`: loopback by default, a loud warning beyond it without the secure profile."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from kobo.cli.router import endpoint_host, exposed_endpoints, is_loopback_endpoint, is_secure
from kobo.cli.secure import init_profile
from kobo.common.bus import BusConfig, read_zenoh_file, zenoh_settings
from kobo.common.testing import wait_until

KOBO = str(Path(sys.executable).parent / "kobo")


def test_endpoint_hosts_and_loopback() -> None:
    assert endpoint_host("tcp/[::1]:7447#iface=lo") == "::1"
    assert endpoint_host("tls/robot.lab:7447") == "robot.lab"
    for local in ("tcp/127.0.0.1:7447", "tls/localhost:7447", "tcp/[::1]:1", "tcp/127.8.0.1:2"):
        assert is_loopback_endpoint(local), local
    for exposed in ("tcp/0.0.0.0:7447", "tcp/[::]:7447", "tls/192.0.2.1:7447", "tls/robot.lab:1"):
        assert not is_loopback_endpoint(exposed), exposed


def test_only_the_secure_profile_silences_the_warning(tmp_path: Path) -> None:
    wide = ("tcp/0.0.0.0:7447",)
    plain = zenoh_settings(BusConfig(mode="router", listen=wide))
    assert exposed_endpoints(plain) == ["tcp/0.0.0.0:7447"]
    profile = init_profile(tmp_path / "p")
    secure = zenoh_settings(
        BusConfig(
            mode="router", listen=("tls/0.0.0.0:7447",), zenoh_config=str(profile.router_config)
        )
    )
    assert is_secure(secure) and exposed_endpoints(secure) == []
    # TLS alone is not the profile: without the ACL anyone with a certificate may command
    tree = read_zenoh_file(str(profile.router_config))
    tree["access_control"]["enabled"] = False
    assert not is_secure({**tree, "listen": {"endpoints": ["tls/0.0.0.0:7447"]}})
    # plain TCP beside TLS is not the profile either
    assert not is_secure({**secure, "listen": {"endpoints": ["tls/0.0.0.0:1", "tcp/0.0.0.0:2"]}})


def test_a_router_beyond_loopback_warns_on_stderr(tmp_path: Path) -> None:
    ready = tmp_path / "ready.json"
    proc = subprocess.Popen(
        [KOBO, "router", "--listen", "tcp/0.0.0.0:0", "--ready-file", str(ready)],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert wait_until(ready.exists, timeout_s=60.0)
        assert json.loads(ready.read_text())["listen"] == ["tcp/0.0.0.0:0"]
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    assert "WARNING: this router listens beyond loopback (tcp/0.0.0.0:0)" in err
