"""The only wrapper around zenoh: sessions, typed publish/subscribe, liveliness, queries.

Topology (embedded default): one session in *router* mode listens on
``tcp/127.0.0.1:7447`` with multicast scouting off; every service is a *client* of it.
(zenoh 1.10 does not relay between two peer-mode sessions through a router.)

Backpressure is a visible choice per subscription:

- :meth:`Bus.subscribe` -- a callback on zenoh's thread; keep it short.
- :meth:`Bus.latest` / :meth:`Bus.latest_per_key` -- newest wins; overwritten messages are
  counted as dropped (mocap, joint state, predictions).
- :meth:`Bus.queue` -- FIFO, bounded; when full the new message is dropped and counted
  (demonstrations, teacher input).

Every received payload passes one validation boundary (:func:`decode_sample`, limits in
:mod:`kobo.common.limits`): a key whose chunks do not match ``CHUNK_PATTERN``, a payload over
``MAX_PAYLOAD_BYTES``, bytes that do not decode (``RecursionError`` and ``MemoryError``
included), or a message outside its type's declared limits is counted in :attr:`Bus.stats`,
logged (at most once a second per subscription) with the key, and dropped before any
callback sees it. Exceptions raised in callbacks are caught, counted and logged: zenoh would
swallow them silently. The counters keep at most ``BusStats.max_keys`` keys each, so that
an outside client inventing keys cannot grow them without bound.

Every call takes a :class:`~kobo.common.keys.Topic` (or
:class:`~kobo.common.keys.Queryable`) from :class:`~kobo.common.keys.Keys`: the message type
and the delivery (reliability, congestion control, express, priority) come from its
declaration, and mypy checks what is published against it. A topic's type may be a union of
tagged Structs (e.g. ``SimCommand``); a callback receives whichever member arrived.

Errors: :class:`BusError` (no router reachable, query failed or timed out).
"""

from __future__ import annotations

import collections
import json
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar, cast

import json5
import msgspec
import structlog
import zenoh

from kobo.common.config import ConfigError
from kobo.common.errors import KoboError
from kobo.common.keys import Delivery, Keys, Queryable, Topic
from kobo.common.limits import MAX_PAYLOAD_BYTES, valid_key
from kobo.common.messages import decode, encode

__all__ = [
    "DEFAULT_ENDPOINT",
    "Bus",
    "BusConfig",
    "BusError",
    "BusStats",
    "Latest",
    "LatestPerKey",
    "MalformedError",
    "MessageQueue",
    "decode_sample",
    "key_matches",
    "open_session",
    "read_zenoh_file",
    "sender_of",
    "zenoh_config",
    "zenoh_settings",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
T = TypeVar("T")
S = TypeVar("S", bound=msgspec.Struct)
R = TypeVar("R", bound=msgspec.Struct)
Mode = Literal["client", "peer", "router"]
_log = structlog.get_logger(__name__)


def key_matches(expression: str, key: str) -> bool:
    """Whether the zenoh key expression ``expression`` (``*``, ``**``) matches ``key``.

    Raises ValueError for a malformed expression.
    """
    try:
        return bool(zenoh.KeyExpr(expression).intersects(zenoh.KeyExpr(key)))
    except zenoh.ZError as exc:
        raise ValueError(f"bad key expression {expression!r}: {exc}") from exc


def sender_of(sample: zenoh.Sample) -> str:
    """The ``service`` of the Bus that published ``sample`` ("" when it did not say)."""
    attachment = sample.attachment
    if attachment is None:
        return ""
    try:
        return attachment.to_bytes().decode("utf-8", errors="replace")[:64]
    except Exception:  # a foreign publisher's attachment: the sender is unknown
        return ""


class BusError(KoboError, RuntimeError):
    """The bus could not do what was asked (no router, failed or timed-out query)."""


class MalformedError(KoboError, ValueError):
    """A received payload failed the validation boundary (one line: what and why)."""


def decode_sample(key: str, payload: bytes, message_type: Any) -> Any:
    """The message in ``payload`` received on ``key``, or :class:`MalformedError`.

    The one validation boundary of everything received: the key's chunks, the payload
    size, the decode (depth errors and allocation failures included) and the limits every
    message type declares (:mod:`kobo.common.limits`).
    """
    if not valid_key(key):
        raise MalformedError(f"key {key[:80]!r} has a chunk that is not CHUNK_PATTERN")
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MalformedError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        return decode(payload, message_type)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError) as exc:
        raise MalformedError(str(exc)[:300]) from exc
    except RecursionError as exc:
        raise MalformedError("payload nested too deeply") from exc
    except MemoryError as exc:
        raise MalformedError("payload needs more memory than there is") from exc


class BusConfig(msgspec.Struct, frozen=True, kw_only=True):
    """How a process joins the bus.

    ``mode``, ``connect``, ``listen`` and ``lease_ms`` left unset (None / empty) come from
    the ``zenoh_config`` file when it has them, else from Kobo's defaults (client mode,
    ``DEFAULT_ENDPOINT``, a 2 s lease); set, they win over the file.
    """

    mode: Mode | None = None  # default: the file's, else "client"
    connect: tuple[str, ...] = ()  # routers to connect to (client/peer); default: DEFAULT_ENDPOINT
    listen: tuple[str, ...] = ()  # endpoints to listen on (router/peer)
    cell: str = "lab"
    lease_ms: int | None = None  # how fast a hung peer's tokens vanish; default 2000
    connect_timeout_s: float = 10.0  # keep retrying the router this long at start
    zenoh_config: str | None = None  # a zenoh JSON5 config file merged over Kobo's defaults


# Kobo's zenoh settings (under a user's --zenoh-config file): no multicast scouting (the
# embedded router is the rendezvous), no scouting delay, a lease short enough that a hung
# process's liveliness token goes within ~2 s, and no message larger than the bus accepts
# (zenoh drops it at the receiving end of each link: the router never forwards it, and a
# service never buffers it; measured with zenoh 1.10).
_DEFAULTS: dict[str, Any] = {
    "mode": "client",
    "scouting": {"multicast": {"enabled": False}, "delay": 0},
    "transport": {
        "link": {"tx": {"lease": 2000}, "rx": {"max_message_size": MAX_PAYLOAD_BYTES}},
    },
}


_MESH_RETRY: dict[str, Any] = {
    "exit_on_failure": False,
    "retry": {"period_init_ms": 250, "period_max_ms": 1000},
}


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, tables recursively, ``over`` winning."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def read_zenoh_file(path: str) -> dict[str, Any]:
    """The zenoh JSON5 config file at ``path`` as a tree; one-line ConfigError if unusable."""
    try:
        tree = json5.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read ({exc.strerror})") from exc
    except ValueError as exc:
        raise ConfigError(f"{path}: invalid JSON5: {exc}") from exc
    if not isinstance(tree, dict):
        raise ConfigError(f"{path}: a zenoh config must be an object")
    return tree


def zenoh_settings(config: BusConfig) -> dict[str, Any]:
    """The whole zenoh configuration tree: Kobo's defaults < the file < ``config``'s fields."""
    tree = (
        _merge(_DEFAULTS, read_zenoh_file(config.zenoh_config))
        if config.zenoh_config
        else _DEFAULTS
    )
    explicit: dict[str, Any] = {}
    if config.mode is not None:
        explicit["mode"] = config.mode
    if config.lease_ms is not None:
        explicit["transport"] = {"link": {"tx": {"lease": config.lease_ms}}}
    if config.connect:
        explicit["connect"] = {"endpoints": list(config.connect)}
    if config.listen:
        explicit["listen"] = {"endpoints": list(config.listen)}
    tree = _merge(tree, explicit)
    mode = tree["mode"]
    endpoints = tree.get("connect", {}).get("endpoints")
    if mode != "router" and not endpoints:
        tree = _merge(tree, {"connect": {"endpoints": [DEFAULT_ENDPOINT]}})
    if mode != "router":
        # Fail fast so that open_session retries with our own timeout and logging.
        tree = _merge(tree, {"connect": {"timeout_ms": 500, "exit_on_failure": True}})
    if mode == "router" and not tree.get("listen", {}).get("endpoints"):
        tree = _merge(tree, {"listen": {"endpoints": [DEFAULT_ENDPOINT]}})
    if mode == "router" and endpoints:
        # Meshed routers: a partner that went away is tried again within a second (zenoh's
        # default backs off to 4 s); the file may still say otherwise.
        tree = _merge({"connect": _MESH_RETRY}, tree)
    return tree


def zenoh_config(config: BusConfig) -> zenoh.Config:
    """A zenoh.Config for ``config`` (see :func:`zenoh_settings`); ConfigError if refused."""
    settings = zenoh_settings(config)
    try:
        return zenoh.Config.from_json5(json.dumps(settings))
    except zenoh.ZError as exc:
        where = config.zenoh_config or "the bus settings"
        raise ConfigError(f"{where}: zenoh refused the configuration: {exc}") from exc


@contextmanager
def open_session(config: BusConfig) -> Iterator[zenoh.Session]:
    """Open a session, retrying until a router answers; always closed on exit."""
    settings = zenoh_settings(config)
    zconfig = zenoh_config(config)
    mode = settings["mode"]
    deadline = time.monotonic() + config.connect_timeout_s
    delay_s = 0.05
    while True:
        try:
            session = zenoh.open(zconfig)
            break
        except zenoh.ZError as exc:
            # A listener that cannot bind will not bind later: only connecting is retried.
            if mode == "router" or time.monotonic() >= deadline:
                side = "listen" if mode == "router" else "connect"
                where = ", ".join(settings.get(side, {}).get("endpoints", []))
                if mode == "router":
                    raise BusError(f"cannot open a {mode} session on {where}: {exc}") from exc
                raise BusError(
                    f"no router answered at {where} within {config.connect_timeout_s:g} s"
                ) from exc
            _log.debug("bus.retry", error=str(exc), delay_s=delay_s)
            time.sleep(delay_s)
            delay_s = min(delay_s * 2, 1.0)
    try:
        yield session
    finally:
        session.close()  # type: ignore[no-untyped-call]  # zenoh's stub lacks annotations


_PRIORITY = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
}


def _qos(delivery: Delivery) -> dict[str, Any]:
    """zenoh publisher options for a declared delivery."""
    return {
        "reliability": zenoh.Reliability.RELIABLE
        if delivery.reliable
        else zenoh.Reliability.BEST_EFFORT,
        "congestion_control": zenoh.CongestionControl.BLOCK
        if delivery.block
        else zenoh.CongestionControl.DROP,
        "express": delivery.express,
        "priority": _PRIORITY[delivery.priority],
    }


OTHER_KEYS = "<other keys>"


class KeyCounter(collections.Counter[str]):
    """A Counter of at most ``max_keys`` keys; counts of further keys go to ``OTHER_KEYS``."""

    def __init__(self, max_keys: int = 1024) -> None:
        super().__init__()
        self.max_keys = max_keys

    def __setitem__(self, key: str, value: int) -> None:
        if key not in self and len(self) >= self.max_keys:
            value += self.get(OTHER_KEYS, 0)  # a new key's count starts from 0
            key = OTHER_KEYS
        super().__setitem__(key, value)


@dataclass
class BusStats:
    """Counters per key expression (each bounded, see :class:`KeyCounter`)."""

    received: collections.Counter[str] = field(default_factory=KeyCounter)
    malformed: collections.Counter[str] = field(default_factory=KeyCounter)
    callback_errors: collections.Counter[str] = field(default_factory=KeyCounter)
    dropped: collections.Counter[str] = field(default_factory=KeyCounter)
    published: collections.Counter[str] = field(default_factory=KeyCounter)

    def total_malformed(self) -> int:
        return sum(self.malformed.values())


class Latest(Generic[T]):
    """Newest-wins slot. ``wait`` returns a message newer than the last one it returned."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._value: T | None = None
        self._key = ""
        self._seq = 0
        self._taken = 0
        self.dropped = 0

    def _put(self, value: T, key: str) -> None:
        with self._cond:
            if self._seq > self._taken:
                self.dropped += 1
            self._value, self._key = value, key
            self._seq += 1
            self._cond.notify_all()

    def get(self) -> T | None:
        """The newest message so far (None before the first)."""
        with self._cond:
            return self._value

    def wait(self, timeout_s: float) -> T | None:
        """Block until a message newer than the last returned one arrives, or time out."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._seq > self._taken, timeout=timeout_s):
                return None
            self._taken = self._seq
            return self._value

    @property
    def count(self) -> int:
        with self._cond:
            return self._seq


class LatestPerKey(Generic[T]):
    """Newest wins per key (e.g. one slot per subject on ``mocap/*/wrist``)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._fresh: dict[str, T] = {}
        self.dropped = 0

    def _put(self, value: T, key: str) -> None:
        with self._cond:
            if key in self._fresh:
                self.dropped += 1
            self._fresh[key] = value
            self._cond.notify_all()

    def take(self, timeout_s: float) -> dict[str, T]:
        """All keys updated since the last take (newest message each), waiting if none."""
        with self._cond:
            self._cond.wait_for(lambda: bool(self._fresh), timeout=timeout_s)
            fresh, self._fresh = self._fresh, {}
            return fresh


class MessageQueue(Generic[T]):
    """Bounded FIFO; a message arriving when full is dropped and counted."""

    def __init__(self, maxsize: int) -> None:
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self._cond = threading.Condition()
        self._items: collections.deque[tuple[T, str]] = collections.deque()
        self._maxsize = maxsize
        self.dropped = 0

    def _put(self, value: T, key: str) -> None:
        with self._cond:
            if len(self._items) >= self._maxsize:
                self.dropped += 1
                return
            self._items.append((value, key))
            self._cond.notify()

    def get(self, timeout_s: float) -> tuple[T, str] | None:
        with self._cond:
            if not self._cond.wait_for(lambda: bool(self._items), timeout=timeout_s):
                return None
            return self._items.popleft()

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class Bus:
    """A zenoh session seen through Kobo's message types and key builder."""

    def __init__(self, session: zenoh.Session, *, service: str, keys: Keys | None = None) -> None:
        self.session = session
        self.service = service
        self.keys = keys or Keys()
        self.stats = BusStats()
        self._log = _log.bind(service=service)
        self._publishers: dict[tuple[str, Delivery], zenoh.Publisher] = {}
        self._lock = threading.Lock()
        self._declared: list[Any] = []  # keeps subscribers/queryables/tokens alive
        self._last_warning: dict[str, float] = {}
        # Every sample names its sender (zenoh attachment), so a receiver that must know who
        # sent a message (the sim executes only the control holder's commands) can ask.
        self._sender = service.encode()

    # --- publishing -------------------------------------------------------------------------
    def publish(self, topic: Topic[S], message: S) -> None:
        """Encode ``message`` and put it on ``topic`` with the topic's declared delivery."""
        self._publisher(topic).put(encode(message), attachment=self._sender)
        self.stats.published[topic.key] += 1

    def publish_raw(self, topic: Topic[Any], payload: bytes) -> None:
        """Put raw bytes (for tools and tests that must send what a codec would refuse)."""
        self._publisher(topic).put(payload, attachment=self._sender)
        self.stats.published[topic.key] += 1

    def wait_for_subscriber(
        self, topic: Topic[Any], timeout_s: float, stop: threading.Event | None = None
    ) -> bool:
        """True once some subscriber matches ``topic`` (zenoh's matching status).

        A route to a fresh session takes a moment to form; waiting for the match keeps the
        first messages published on ``topic`` from going nowhere.
        """
        publisher = self.session.declare_publisher(topic.key)
        try:
            deadline = time.monotonic() + timeout_s
            while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
                status = publisher.matching_status
                # zenoh's stub says bool; at run time it is a MatchingStatus with .matching
                if bool(getattr(status, "matching", status)):
                    return True
                time.sleep(0.005)
            return False
        finally:
            publisher.undeclare()  # type: ignore[no-untyped-call]

    def _publisher(self, topic: Topic[Any]) -> zenoh.Publisher:
        if topic.is_pattern:
            raise ValueError(f"cannot publish on the pattern {topic.key!r}")
        with self._lock:
            publisher = self._publishers.get((topic.key, topic.delivery))
            if publisher is None:
                publisher = self.session.declare_publisher(topic.key, **_qos(topic.delivery))
                self._publishers[(topic.key, topic.delivery)] = publisher
            return publisher

    # --- subscribing ------------------------------------------------------------------------
    def _warn(self, event: str, key: str, per: str | None = None, **fields: Any) -> None:
        """Log ``event`` at most once a second per ``per`` (the subscription: bounded)."""
        now = time.monotonic()
        slot = event + (key if per is None else per)
        if now - self._last_warning.get(slot, -1e9) >= 1.0:
            self._last_warning[slot] = now
            self._log.warning(event, key=key[:200], **fields)

    def _handler(
        self,
        subscription: str,
        message_type: Any,
        on_message: Callable[..., None],
        on_malformed: Callable[[str, Exception], None] | None = None,
        with_source: bool = False,
    ) -> Callable[[zenoh.Sample], None]:
        def handle(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                message = decode_sample(key, sample.payload.to_bytes(), message_type)
            except MalformedError as exc:
                self.stats.malformed[key] += 1
                self._warn(
                    "bus.malformed",
                    key,
                    per=subscription,
                    error=str(exc),
                    count=self.stats.total_malformed(),
                )
                if on_malformed is not None:
                    try:
                        on_malformed(key, exc)
                    except Exception:
                        self.stats.callback_errors[key] += 1
                        self._log.exception("bus.malformed_callback_failed", key=key)
                return
            self.stats.received[key] += 1
            try:
                if with_source:
                    on_message(message, key, sender_of(sample))
                else:
                    on_message(message, key)
            except Exception as exc:
                self.stats.callback_errors[key] += 1
                self._log.exception("bus.callback_failed", key=key, error=str(exc))

        return handle

    def subscribe(
        self,
        topic: Topic[T],
        on_message: Callable[[T, str], None],
        *,
        on_malformed: Callable[[str, Exception], None] | None = None,
    ) -> None:
        """Call ``on_message(message, key)`` on zenoh's thread for each valid message.

        A payload that does not decode is counted and logged; ``on_malformed(key, error)``
        is told too, for services that answer bad input (e.g. with an error message).
        """
        handler = self._handler(topic.key, topic.message_type, on_message, on_malformed)
        self._declared.append(self.session.declare_subscriber(topic.key, handler))

    def subscribe_from(
        self,
        topic: Topic[T],
        on_message: Callable[[T, str, str], None],
        *,
        on_malformed: Callable[[str, Exception], None] | None = None,
    ) -> None:
        """Like :meth:`subscribe`, and tell the sender: ``on_message(message, key, sender)``.

        ``sender`` is the publishing Bus's ``service`` ("" for a publisher that is not a Bus).
        """
        handler = self._handler(
            topic.key, topic.message_type, on_message, on_malformed, with_source=True
        )
        self._declared.append(self.session.declare_subscriber(topic.key, handler))

    def latest(self, topic: Topic[T]) -> Latest[T]:
        """Newest-wins slot of ``topic``."""
        slot: Latest[T] = Latest()
        self.subscribe(topic, slot._put)
        return slot

    def latest_per_key(self, topic: Topic[T]) -> LatestPerKey[T]:
        """Newest wins per key (``topic`` is usually a pattern, e.g. every subject's wrist)."""
        slots: LatestPerKey[T] = LatestPerKey()
        self.subscribe(topic, slots._put)
        return slots

    def queue(self, topic: Topic[T], maxsize: int = 1000) -> MessageQueue[T]:
        """Bounded FIFO of ``topic``; a message arriving when full is dropped and counted."""
        fifo: MessageQueue[T] = MessageQueue(maxsize)
        self.subscribe(topic, fifo._put)
        return fifo

    # --- queries ----------------------------------------------------------------------------
    def serve(self, queryable: Queryable[T, R], handler: Callable[[T], R]) -> None:
        """Answer queries on ``queryable``; bad requests get an error reply, never a crash."""
        key = queryable.key
        request_type = queryable.spec.request

        def handle(query: zenoh.Query) -> None:
            payload = query.payload
            try:
                data = payload.to_bytes() if payload is not None else b""
                request = decode_sample(key, data, request_type)
                reply = handler(request)
            except (MalformedError, ValueError) as exc:
                self.stats.malformed[key] += 1
                self._warn("bus.bad_query", key, error=str(exc))
                query.reply_err(f"bad request: {exc}".encode())
                return
            except Exception as exc:
                self.stats.callback_errors[key] += 1
                self._log.exception("bus.query_failed", key=key)
                query.reply_err(f"failed: {exc}".encode())
                return
            query.reply(key, encode(reply))

        self._declared.append(self.session.declare_queryable(key, handle))

    def query(self, queryable: Queryable[S, R], request: S, *, timeout_s: float = 2.0) -> R:
        """Ask ``queryable`` and decode the first answer."""
        key = queryable.key
        started = time.monotonic()
        replies = self.session.get(key, payload=encode(request), timeout=timeout_s)
        for reply in replies:
            if reply.ok is not None:
                try:
                    data = reply.ok.payload.to_bytes()
                    return cast(R, decode_sample(key, data, queryable.spec.reply))
                except MalformedError as exc:
                    raise BusError(f"{key}: malformed reply: {exc}") from exc
            if reply.err is not None:
                raise BusError(f"{key}: {reply.err.payload.to_string()}")
        if time.monotonic() - started < timeout_s:
            raise BusError(f"{key}: no queryable answered")  # zenoh found none to ask
        raise BusError(f"{key}: no answer within {timeout_s} s")

    # --- liveliness -------------------------------------------------------------------------
    def declare_alive(self) -> zenoh.LivelinessToken:
        """Declare ``kobo/<cell>/@alive/<service>`` for as long as the session lives."""
        token = self.session.liveliness().declare_token(self.keys.alive(self.service))
        self._declared.append(token)
        return token

    def watch_alive(self, on_change: Callable[[str, bool], None]) -> None:
        """``on_change(service, alive)`` for every token of the cell, current ones first."""

        def handle(sample: zenoh.Sample) -> None:
            try:
                name = str(sample.key_expr).rsplit("/", 1)[-1]
                on_change(name, sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                self._log.exception("bus.alive_callback_failed")

        subscriber = self.session.liveliness().declare_subscriber(
            self.keys.alive_any, handle, history=True
        )
        self._declared.append(subscriber)

    def wait_for_services(
        self,
        names: set[str],
        timeout_s: float,
        abort: Callable[[], str | None] | None = None,
    ) -> set[str]:
        """Wait until every service in ``names`` holds a token; returns those seen.

        ``abort()`` is polled while waiting: a non-empty answer (e.g. "sim exited") ends the
        wait with :class:`BusError` carrying it.
        """
        seen: set[str] = set()
        changed = threading.Condition()

        def on_change(name: str, alive: bool) -> None:
            with changed:
                (seen.add if alive else seen.discard)(name)
                changed.notify_all()

        self.watch_alive(on_change)
        deadline = time.monotonic() + timeout_s
        with changed:
            while not names <= seen:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                changed.wait(min(remaining, 0.05))
                reason = abort() if abort is not None else None
                if reason:
                    raise BusError(reason)
            return set(seen)

    def subscribe_raw(self, topic: Topic[Any], on_payload: Callable[[str, bytes], None]) -> None:
        """``on_payload(key, payload)`` for every sample, undecoded (counters, recorders)."""
        key = topic.key

        def handle(sample: zenoh.Sample) -> None:
            key_seen = str(sample.key_expr)
            try:
                on_payload(key_seen, sample.payload.to_bytes())
            except Exception:
                self.stats.callback_errors[key_seen] += 1
                self._log.exception("bus.callback_failed", key=key_seen)

        self._declared.append(self.session.declare_subscriber(key, handle))

    def subscribe_raw_from(
        self, topic: Topic[Any], on_payload: Callable[[str, bytes, str], None]
    ) -> None:
        """``on_payload(key, payload, sender)`` for every sample, undecoded (recorders)."""

        def handle(sample: zenoh.Sample) -> None:
            key_seen = str(sample.key_expr)
            try:
                on_payload(key_seen, sample.payload.to_bytes(), sender_of(sample))
            except Exception:
                self.stats.callback_errors[key_seen] += 1
                self._log.exception("bus.callback_failed", key=key_seen)

        self._declared.append(self.session.declare_subscriber(topic.key, handle))

    def alive_services(self, timeout_s: float = 1.0) -> list[str]:
        """Names of the services whose tokens are alive now."""
        names = []
        for reply in self.session.liveliness().get(self.keys.alive_any, timeout=timeout_s):
            if reply.ok is not None:
                names.append(str(reply.ok.key_expr).rsplit("/", 1)[-1])
        return sorted(set(names))

    def close(self) -> None:
        """Undeclare everything this bus declared (the session is closed by its owner)."""
        for entity in reversed(self._declared):
            with suppress(zenoh.ZError):  # the session may already be closed
                entity.undeclare()
        self._declared.clear()
        with self._lock:
            for publisher in self._publishers.values():
                with suppress(zenoh.ZError):
                    publisher.undeclare()  # type: ignore[no-untyped-call]
            self._publishers.clear()
