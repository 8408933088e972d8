"""The console refuses requests without its token, with a foreign Origin, or a foreign Host."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from kobo.common import messages as m
from kobo.common.net import free_port
from kobo.common.testing import client_bus, wait_alive, wait_until
from kobo.services.learner.console.app import ConsoleHub, bind, create_app

TOKEN = "s3cret-token"
INPUT = {"kind": "dont_know", "episode": 0, "step": 0}


class Console(httpx.Client):
    arrived: threading.Event
    port: int
    origin: str


@pytest.fixture
def console(router: str) -> Iterator[tuple[Console, list[m.TeacherInput]]]:
    """The console app on a real socket (uvicorn on a thread), with its token and port."""
    import uvicorn

    received: list[m.TeacherInput] = []
    arrived = threading.Event()

    def on_input(message: m.TeacherInput, _key: str) -> None:
        received.append(message)
        arrived.set()

    with client_bus(router, service="teach") as bus, client_bus(router, "learner") as learner:
        learner.subscribe(learner.keys.learner_input, on_input)
        assert bus.wait_for_subscriber(bus.keys.learner_input, 5.0)
        sock = bind(0)
        port = sock.getsockname()[1]
        app = create_app(ConsoleHub(bus), "A", token=TOKEN, port=port)
        server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
        thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
        thread.start()
        base = f"http://127.0.0.1:{port}"
        try:
            assert wait_until(lambda: server.started, timeout_s=10.0)
            with Console(base_url=base, timeout=5.0) as client:
                client.arrived, client.port, client.origin = arrived, port, base
                yield client, received
        finally:
            server.should_exit = True
            thread.join(timeout=10.0)
            sock.close()


def test_without_the_token_nothing_is_served(
    console: tuple[Console, list[m.TeacherInput]],
) -> None:
    client, _ = console
    assert client.get("/").status_code == 401
    assert client.get("/api/state").status_code == 401
    assert client.get("/?token=wrong").status_code == 401
    assert client.post("/api/input", json=INPUT).status_code == 401
    assert client.get("/api/state", headers={"X-Kobo-Token": TOKEN}).status_code == 200


def test_the_url_token_becomes_a_cookie_that_the_page_then_carries(
    console: tuple[Console, list[m.TeacherInput]],
) -> None:
    client, received = console
    page = client.get(f"/?token={TOKEN}")
    assert page.status_code == 200 and "text/html" in page.headers["content-type"]
    cookie = page.headers["set-cookie"]
    assert "HttpOnly" in cookie and "SameSite=Strict" in cookie
    # what the page's fetch sends: same origin, the cookie, no token of its own
    sent = client.post("/api/input", json=INPUT, headers={"Origin": client.origin})
    assert sent.status_code == 200
    assert client.arrived.wait(5.0)
    assert [r.kind for r in received] == ["dont_know"]


def test_a_cross_origin_post_fails_even_with_the_cookie(
    console: tuple[Console, list[m.TeacherInput]],
) -> None:
    client, received = console
    assert client.get(f"/?token={TOKEN}").status_code == 200  # the cookie is set
    for headers in (
        {"Origin": "http://evil.example"},
        {"Origin": "http://127.0.0.1:9090"},  # another local port (the Rerun viewer)
        {"Origin": "null"},
        {"Sec-Fetch-Site": "cross-site"},
    ):
        refused = client.post("/api/input", json=INPUT, headers=headers)
        assert refused.status_code == 403, headers
    # a good one afterwards arrives, and is the only one
    assert (
        client.post("/api/input", json=INPUT, headers={"Origin": client.origin}).status_code == 200
    )
    assert client.arrived.wait(5.0)
    assert len(received) == 1


def test_dns_rebinding_fails_on_the_host_header(
    console: tuple[Console, list[m.TeacherInput]],
) -> None:
    client, _ = console
    auth = {"X-Kobo-Token": TOKEN}
    port = client.port
    for host in (f"evil.example:{port}", "evil.example", "127.0.0.1:1", f"10.0.0.5:{port}"):
        assert client.get("/api/state", headers={**auth, "Host": host}).status_code == 403
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}"):
        assert client.get("/api/state", headers={**auth, "Host": host}).status_code == 200


def test_kobo_teach_is_alive_only_once_its_port_accepts(router: str, tmp_path: Path) -> None:
    port = free_port()
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN)
    kobo = str(Path(sys.executable).parent / "kobo")
    command = [kobo, "teach", "--connect", router, "--port", str(port), "--token-file"]
    proc = subprocess.Popen([*command, str(token_file)], stderr=subprocess.DEVNULL)
    try:
        with client_bus(router, service="watch") as bus:
            assert wait_alive(bus, "teach", timeout_s=30.0)
            # no retry: the token means the socket listens
            with socket.create_connection(("127.0.0.1", port), timeout=2.0):
                pass
    finally:
        proc.terminate()
        proc.wait(timeout=15)


def test_a_taken_console_port_is_one_line(router: str, tmp_path: Path) -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        kobo = str(Path(sys.executable).parent / "kobo")
        result = subprocess.run(
            [kobo, "teach", "--connect", router, "--port", str(port)],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert result.returncode != 0
    assert f"console cannot listen on 127.0.0.1:{port}" in result.stderr
    assert "Traceback" not in result.stderr
