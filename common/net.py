"""Local TCP ports and endpoints for routers, viewers and web consoles (no zenoh here)."""

from __future__ import annotations

import socket

__all__ = ["free_endpoint", "free_port"]


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that the OS just reported free (racy by nature: use at once)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((host, 0))
        return int(probe.getsockname()[1])


def free_endpoint(host: str = "127.0.0.1") -> str:
    """A zenoh TCP endpoint on a free port, e.g. ``tcp/127.0.0.1:40123``."""
    return f"tcp/{host}:{free_port(host)}"
