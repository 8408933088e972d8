"""``kobo teach``: FastAPI app relaying the learner to browsers and teacher input back.

The console is a bus client. It subscribes to the learner's proposal, decision, feedback
window, episode and input-error keys and relays each message as JSON (msgspec builtins,
with its ``type`` tag) to every open browser over server-sent events (``GET /events``).
The page posts teacher input to ``POST /api/input``; the console validates the body and
publishes a :class:`~kobo.common.messages.TeacherInput` on ``learner/input``. It binds to
127.0.0.1 only.

Security (a page on any other site, or a rebinding DNS name, must not teach the robot):

- **Host**: every request must name the console as ``127.0.0.1``, ``localhost`` or
  ``[::1]`` (with its port, when it serves one): a DNS-rebinding page reaches the socket
  under its own name and is refused (403).
- **Origin**: a request that carries ``Origin`` (every POST a browser sends does) must come
  from the console itself; ``Sec-Fetch-Site: cross-site`` is refused too (403).
- **Token**: with a token set (``kobo teach`` and ``kobo up`` always set one and print it in
  the console URL, ``/?token=...``), every request must carry it: the ``X-Kobo-Token``
  header, the ``token`` query parameter, or the cookie that opening the URL sets
  (``HttpOnly``, ``SameSite=Strict``), so the page itself needs no change (401 otherwise).

:func:`serve` binds its port first and declares its liveliness only then.
"""

from __future__ import annotations

import asyncio
import json
import secrets
import socket
import threading
from collections.abc import AsyncIterator
from importlib import resources
from typing import Annotated, Any

import msgspec
import structlog
from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import HTMLResponse, PlainTextResponse, Response, StreamingResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from kobo.common import messages as m
from kobo.common.bus import Bus, BusConfig, open_session
from kobo.common.errors import KoboError
from kobo.common.keys import Keys

__all__ = [
    "LOOPBACK_NAMES",
    "ConsoleError",
    "ConsoleHub",
    "InputBody",
    "bind",
    "console_url",
    "create_app",
    "serve",
]

_log = structlog.get_logger(__name__)
HOST = "127.0.0.1"
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
TOKEN_HEADER = "x-kobo-token"


class ConsoleError(KoboError, RuntimeError):
    """The console cannot serve (its port is taken, its token file unreadable)."""


# A browser that stops reading (tab in the background, flaky Wi-Fi) must not make the
# console buffer without bound: keep the newest frames, drop the oldest.
SSE_QUEUE_FRAMES = 256


def _offer(q: asyncio.Queue[str], frame: str) -> None:
    """Put ``frame`` on ``q``, dropping the oldest frame when it is full (event-loop thread)."""
    if q.full():
        q.get_nowait()
    q.put_nowait(frame)


Count = Annotated[int, msgspec.Meta(ge=0)]


class InputBody(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """What the page posts (JSON): the fields of a :class:`~kobo.common.messages.TeacherInput`
    a person sets, checked where they enter."""

    kind: m.TeacherInputKind
    episode: Count
    step: Count
    action: int = -1
    feedback: Annotated[int, msgspec.Meta(ge=-1, le=1)] = 0
    state: int = -1
    teacher: Annotated[str, msgspec.Meta(max_length=64)] = "console"


class ConsoleHub:
    """Bus side of the console: keeps the latest messages and fans them out to browsers."""

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self._lock = threading.Lock()
        self._clients: list[tuple[asyncio.AbstractEventLoop, asyncio.Queue[str]]] = []
        self.latest: dict[str, dict[str, Any]] = {}
        keys = bus.keys
        bus.subscribe(keys.learner_proposal, self._relay("proposal"))
        bus.subscribe(keys.learner_decision, self._relay("decision"))
        bus.subscribe(keys.learner_feedback_window, self._relay("feedback_window"))
        bus.subscribe(keys.learner_episode, self._relay("episode"))
        bus.subscribe(keys.learner_input_error, self._relay("input_error"))
        bus.subscribe(keys.sim_control, self._relay("control"))  # who commands the robot
        bus.subscribe(keys.demo_request_any, self._relay("demo_request"))  # "show me"

    def _relay(self, kind: str) -> Any:
        def on_message(message: msgspec.Struct, _key: str) -> None:
            data = msgspec.to_builtins(message)
            with self._lock:
                self.latest[kind] = data
                clients = list(self._clients)
            text = f"event: {kind}\ndata: {json.dumps(data)}\n\n"
            for loop, q in clients:
                loop.call_soon_threadsafe(_offer, q, text)

        return on_message

    def attach(self) -> asyncio.Queue[str]:
        """A queue of SSE frames for a new browser, primed with the latest state."""
        q: asyncio.Queue[str] = asyncio.Queue(maxsize=SSE_QUEUE_FRAMES)
        with self._lock:
            self._clients.append((asyncio.get_running_loop(), q))
            for kind in ("episode", "decision", "proposal", "feedback_window", "control"):
                if kind in self.latest:
                    q.put_nowait(f"event: {kind}\ndata: {json.dumps(self.latest[kind])}\n\n")
        return q

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """The latest message of each kind (proposal, decision, ...) as JSON builtins."""
        with self._lock:
            return dict(self.latest)

    def detach(self, q: asyncio.Queue[str]) -> None:
        with self._lock:
            self._clients = [(loop, c) for loop, c in self._clients if c is not q]

    def send(self, body: InputBody) -> m.TeacherInput:
        message = m.TeacherInput(**msgspec.structs.asdict(body))
        self.bus.publish(self.bus.keys.learner_input, message)
        return message


def _page() -> str:
    return (
        resources.files("kobo.services.learner.console").joinpath("index.html").read_text("utf-8")
    )


def _split_host(value: str) -> tuple[str, str]:
    """``host[:port]`` -> (host, port); IPv6 stays bracketed (``[::1]:8765``)."""
    if value.startswith("["):
        host, _, rest = value.partition("]")
        return host + "]", rest.removeprefix(":")
    host, _, port = value.partition(":")
    return host, port


class _Guard:
    """Host, Origin and token checks on every request (see the module docstring).

    A plain ASGI middleware (not Starlette's BaseHTTPMiddleware): the event stream passes
    through untouched, and its disconnects still reach the endpoint.
    """

    def __init__(self, app: ASGIApp, *, token: str | None, port: int | None) -> None:
        self.app = app
        self.token = token
        self.port = port
        self.cookie = f"kobo_console_{port}" if port is not None else "kobo_console"

    def _ours(self, host_port: str) -> bool:
        host, port = _split_host(host_port.lower())
        return host in LOOPBACK_NAMES and (self.port is None or port == str(self.port))

    def _refusal(self, request: Request) -> Response | None:
        if not self._ours(request.headers.get("host", "")):
            return PlainTextResponse("forbidden: unknown Host", status_code=403)
        origin = request.headers.get("origin")
        if origin is not None and not (
            origin.startswith("http://") and self._ours(origin.removeprefix("http://"))
        ):
            return PlainTextResponse("forbidden: foreign Origin", status_code=403)
        if request.headers.get("sec-fetch-site") == "cross-site":
            return PlainTextResponse("forbidden: cross-site request", status_code=403)
        if self.token is None:
            return None
        offered = (
            request.headers.get(TOKEN_HEADER)
            or request.query_params.get("token")
            or request.cookies.get(self.cookie)
            or ""
        )
        if not secrets.compare_digest(offered.encode(), self.token.encode()):
            return PlainTextResponse(
                "unauthorized: open the console URL that `kobo up` (or `kobo teach`) printed",
                status_code=401,
            )
        return None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        request = Request(scope)
        refusal = self._refusal(request)
        if refusal is not None:
            await refusal(scope, receive, send)
            return
        if self.token is None or request.cookies.get(self.cookie) == self.token:
            await self.app(scope, receive, send)
            return
        cookie = f"{self.cookie}={self.token}; HttpOnly; SameSite=Strict; Path=/".encode("latin-1")

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message["headers"], (b"set-cookie", cookie)]}
            await send(message)

        await self.app(scope, receive, send_with_cookie)


def create_app(
    hub: ConsoleHub, mode: str = "A", *, token: str | None = None, port: int | None = None
) -> FastAPI:
    """The FastAPI app of the console; ``mode`` is the initial fig. 4.5 mode.

    ``token``: required on every request when set (None: no token, for tests in-process).
    ``port``: the port the Host and Origin headers must name (None: any port).
    """
    if mode not in ("A", "B", "AB"):
        raise ValueError(f"mode {mode!r} must be A, B or AB")
    app = FastAPI(title="Kobo teacher console", docs_url=None, redoc_url=None)
    app.add_middleware(_Guard, token=token, port=port)
    page = _page().replace("__INITIAL_MODE__", mode)

    @app.get("/", response_class=HTMLResponse)
    def index() -> str:
        return page

    @app.get("/events")
    async def events(request: Request) -> StreamingResponse:
        q = hub.attach()

        async def stream() -> AsyncIterator[str]:
            try:
                yield ": connected\n\n"
                while not await request.is_disconnected():
                    try:
                        yield await asyncio.wait_for(q.get(), timeout=1.0)
                    except TimeoutError:
                        yield ": keep-alive\n\n"
            finally:
                hub.detach(q)

        return StreamingResponse(
            stream(), media_type="text/event-stream", headers={"Cache-Control": "no-cache"}
        )

    @app.post("/api/input")
    async def post_input(request: Request) -> dict[str, Any]:
        try:
            body = msgspec.json.decode(await request.body(), type=InputBody)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            raise HTTPException(status_code=422, detail=str(exc)) from exc
        if body.kind == "suggest" and body.action < 0:
            raise HTTPException(status_code=422, detail="suggest needs an action id")
        message = hub.send(body)
        return {"ok": True, "sent": msgspec.to_builtins(message)}

    @app.get("/api/state")
    def state() -> dict[str, Any]:
        return hub.snapshot()

    return app


def bind(port: int) -> socket.socket:
    """A listening socket on 127.0.0.1:``port``; ConsoleError (one line) if it is taken."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((HOST, port))
        sock.listen(128)
    except OSError as exc:
        sock.close()
        raise ConsoleError(f"console cannot listen on {HOST}:{port}: {exc.strerror}") from exc
    return sock


def console_url(port: int, token: str | None) -> str:
    """What to open in a browser (the token in the query: the page keeps it in a cookie)."""
    return f"http://{HOST}:{port}/" + (f"?token={token}" if token else "")


def serve(bus_config: BusConfig, port: int = 8765, mode: str = "A", token: str = "") -> int:
    """Run the console until interrupted; returns an exit code.

    The port is bound before the liveliness token is declared: a console whose token is up
    accepts connections. An empty ``token`` makes a new one (logged in the URL).
    """
    import uvicorn

    token = token or secrets.token_urlsafe(24)
    sock = bind(port)
    try:
        with open_session(bus_config) as session:
            bus = Bus(session, service="teach", keys=Keys(bus_config.cell))
            try:
                hub = ConsoleHub(bus)
                app = create_app(hub, mode, token=token, port=port)
                server = uvicorn.Server(
                    uvicorn.Config(
                        app, log_level="warning", timeout_graceful_shutdown=2, lifespan="off"
                    )
                )
                bus.declare_alive()
                _log.info("teach.ready", url=console_url(port, token), mode=mode)
                server.run(sockets=[sock])
            finally:
                bus.close()
    finally:
        sock.close()
    return 0
