"""``kobo teach``: FastAPI app relaying the learner to browsers and teacher input back.

The console is a bus client. It subscribes to the learner's proposal, decision, feedback
window, episode and input-error keys and relays each message as JSON (msgspec builtins,
with its ``type`` tag) to every open browser over server-sent events (``GET /events``).
The page posts teacher input to ``POST /api/input``; the console validates the body and
publishes a :class:`~kobo.common.messages.TeacherInput` on ``learner/input``. It binds to
127.0.0.1 only.
"""

from __future__ import annotations

import asyncio
import json
import threading
from collections.abc import AsyncIterator
from importlib import resources
from typing import Annotated, Any

import msgspec
import structlog
from fastapi import FastAPI, HTTPException, Request
from fastapi.responses import HTMLResponse, StreamingResponse

from kobo.common import messages as m
from kobo.common.bus import Bus, BusConfig, open_session
from kobo.common.keys import Keys

__all__ = ["ConsoleHub", "InputBody", "create_app", "serve"]

_log = structlog.get_logger(__name__)
HOST = "127.0.0.1"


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


def create_app(hub: ConsoleHub, mode: str = "A") -> FastAPI:
    """The FastAPI app of the console; ``mode`` is the initial fig. 4.5 mode."""
    if mode not in ("A", "B", "AB"):
        raise ValueError(f"mode {mode!r} must be A, B or AB")
    app = FastAPI(title="Kobo teacher console", docs_url=None, redoc_url=None)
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


def serve(bus_config: BusConfig, port: int = 8765, mode: str = "A") -> int:
    """Run the console until interrupted; returns an exit code."""
    import uvicorn

    with open_session(bus_config) as session:
        bus = Bus(session, service="teach", keys=Keys(bus_config.cell))
        try:
            hub = ConsoleHub(bus)
            bus.declare_alive()
            app = create_app(hub, mode)
            _log.info("teach.ready", url=f"http://{HOST}:{port}/", mode=mode)
            uvicorn.run(app, host=HOST, port=port, log_level="warning", timeout_graceful_shutdown=2)
        finally:
            bus.close()
    return 0
