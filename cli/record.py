"""``kobo record`` / ``kobo replay``: the whole bus to an MCAP file and back (rosbag2-style).

File layout (any MCAP tool lists it, e.g. ``mcap info``): one channel per key and message
type (``topic`` = the full zenoh key ``kobo/<cell>/...``, ``message_encoding`` =
``msgpack``), the channel's schema named by the message tag (``wrist_pose@1``) with the
type's JSON Schema as data (encoding ``jsonschema``), every sample as one message with
``log_time`` = reception time (ns, wall clock) and the sender in the channel metadata.
Samples whose payload is not a Kobo message are kept under the schema ``unknown``. A metadata
record ``kobo`` holds the cell and the key expression.

Replay republishes each payload unchanged on its key (moved to the replay's cell), with the
original spacing of ``log_time`` divided by ``--speed``; ``--keys`` filters, ``--loop``
repeats. Records are read sequentially (no index needed), so a file cut short by a crash
replays up to its last whole chunk, and the tool then says where it stopped.

Threads: the recorder's subscription callback only queues (bounded; overflow counted) and
one writer thread owns the file.
"""

from __future__ import annotations

import contextlib
import json
import queue
import signal
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import IO, Any, get_args

import click
import msgspec
import structlog

from kobo.common import messages as m
from kobo.common.bus import Bus, key_matches, open_session
from kobo.common.errors import KoboError
from kobo.common.flags import bus_config_from, bus_flags
from kobo.common.keys import EVERYTHING, ROOT, TOPICS, Keys, Topic, TopicSpec
from kobo.common.persist import keep_earlier

__all__ = [
    "McapFormatError",
    "McapRecorder",
    "Recorded",
    "read_mcap",
    "record",
    "replay",
    "replay_file",
]

_log = structlog.get_logger(__name__)
ENCODING = "msgpack"
UNKNOWN = "unknown"
_QUEUE_SAMPLES = 100_000  # ~10 min of the busiest cell's backlog before samples are dropped


class McapFormatError(KoboError, ValueError):
    """An MCAP file that is truncated or corrupt; ``offset`` is where reading stopped."""

    def __init__(self, path: Path | str, offset: int, messages: int, detail: str) -> None:
        super().__init__(
            f"{path}: truncated or corrupt at byte {offset} after {messages} messages ({detail})"
        )
        self.offset = offset
        self.messages = messages


class _Tag(msgspec.Struct):
    type: str = ""


_tag_decoder = msgspec.msgpack.Decoder(_Tag)
_TYPES: dict[str, Any] = {t.__struct_config__.tag: t for t in get_args(m.Message)}


def tag_of(payload: bytes) -> str:
    """The message tag of a Kobo payload, ``unknown`` for anything else."""
    try:
        tag = _tag_decoder.decode(payload).type
    except (msgspec.DecodeError, msgspec.ValidationError):
        return UNKNOWN
    return tag if tag in _TYPES else UNKNOWN


def _schema_of(tag: str) -> bytes:
    if tag == UNKNOWN:
        return b""
    return json.dumps(msgspec.json.schema(_TYPES[tag])).encode()


def key_expression(keys: Keys, expr: str | None) -> str:
    """``--keys`` as a zenoh key expression: relative ones are below ``kobo/<cell>/``."""
    if not expr:
        return keys.everything.key
    return expr if expr.startswith(f"{ROOT}/") else f"{keys.prefix}/{expr.lstrip('/')}"


def _pattern(keys: Keys, expr: str) -> Topic[Any]:
    return Topic(key=key_expression(keys, expr), spec=EVERYTHING)


# --- recording -------------------------------------------------------------------------------
@dataclass
class McapRecorder:
    """Writes every sample below a key expression to an MCAP file until :meth:`close`."""

    path: Path
    cell: str = "lab"
    expr: str = ""
    chunk_size: int = 1 << 20  # bytes per compressed chunk (what a crash can lose at most)
    counts: dict[str, int] = field(default_factory=dict)  # per key
    dropped: int = 0
    kept: Path | None = field(init=False, default=None)  # where an earlier file was moved

    def __post_init__(self) -> None:
        from mcap.writer import Writer

        self.path.parent.mkdir(parents=True, exist_ok=True)
        # A recorder restarted under `kobo up --mcap` keeps the session it recorded before.
        self.kept = keep_earlier(self.path)
        if self.kept is not None:
            _log.info("record.kept_earlier", path=str(self.path), moved_to=str(self.kept))
        self._file: IO[bytes] = self.path.open("xb")
        self._writer = Writer(self._file, chunk_size=self.chunk_size)
        self._writer.start(profile="", library="kobo")
        keys = Keys(self.cell)
        self.key_expr = key_expression(keys, self.expr)
        self._writer.add_metadata("kobo", {"cell": self.cell, "keys": self.key_expr})
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str], int] = {}
        self._queue: queue.Queue[tuple[str, bytes, str, int] | None] = queue.Queue(_QUEUE_SAMPLES)
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._drain, name="mcap-writer", daemon=True)
        self._thread.start()
        self._closed = False

    def attach(self, bus: Bus) -> None:
        """Record what ``bus`` receives below the key expression."""
        bus.subscribe_raw_from(Topic(key=self.key_expr, spec=EVERYTHING), self.on_sample)

    def on_sample(self, key: str, payload: bytes, sender: str = "") -> None:
        try:
            self._queue.put_nowait((key, payload, sender, time.time_ns()))
        except queue.Full:
            with self._lock:
                self.dropped += 1

    def _drain(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            key, payload, sender, stamp_ns = item
            tag = tag_of(payload)
            channel = self._channels.get((key, tag))
            if channel is None:
                schema = self._schemas.get(tag)
                if schema is None:
                    schema = self._writer.register_schema(tag, "jsonschema", _schema_of(tag))
                    self._schemas[tag] = schema
                channel = self._writer.register_channel(
                    key, ENCODING, schema, metadata={"sender": sender}
                )
                self._channels[(key, tag)] = channel
            self._writer.add_message(channel, stamp_ns, payload, stamp_ns)
            with self._lock:
                self.counts[key] = self.counts.get(key, 0) + 1

    def close(self) -> None:
        """Write what is queued, then the summary and index, and close the file."""
        if self._closed:
            return
        self._closed = True
        self._queue.put(None)
        self._thread.join()
        self._writer.finish()  # type: ignore[no-untyped-call]
        self._file.close()
        if self.dropped:
            _log.warning("record.dropped", path=str(self.path), dropped=self.dropped)


# --- reading ---------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class Recorded:
    """One recorded sample."""

    key: str
    tag: str
    log_time_ns: int
    payload: bytes


def read_mcap(
    path: Path | str, on_error: Callable[[McapFormatError], None] | None = None
) -> Iterator[Recorded]:
    """The messages of ``path`` in file order, read without the index.

    A truncated or corrupt file yields what comes before the damage, then raises
    :class:`McapFormatError` (or hands it to ``on_error`` and ends).
    """
    from mcap.records import Channel, Chunk, Message, Schema
    from mcap.stream_reader import StreamReader, breakup_chunk

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    count = 0
    with open(path, "rb") as f:
        offset = 0
        try:
            reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
            records = reader.records
            while True:
                offset = f.tell()
                record = next(records, None)
                if record is None:
                    return
                inner = (
                    breakup_chunk(record, validate_crc=True)
                    if isinstance(record, Chunk)
                    else [record]
                )
                for r in inner:
                    if isinstance(r, Schema):
                        schemas[r.id] = r.name
                    elif isinstance(r, Channel):
                        channels[r.id] = (r.topic, schemas.get(r.schema_id, UNKNOWN))
                    elif isinstance(r, Message):
                        key, tag = channels[r.channel_id]
                        count += 1
                        yield Recorded(key, tag, r.log_time, bytes(r.data))
        except McapFormatError:
            raise
        except Exception as exc:  # every failure of the mcap reader means a damaged file
            error = McapFormatError(path, offset, count, f"{type(exc).__name__}: {exc}".strip())
            if on_error is None:
                raise error from exc
            on_error(error)


def _delivery_topic(key: str, cell_prefix: str) -> Topic[Any]:
    """The topic of ``key`` with its declared delivery, blocking (a replay must not drop)."""
    path = key.removeprefix(cell_prefix + "/")
    spec: TopicSpec[Any] = EVERYTHING
    for candidate in TOPICS:
        if candidate is not EVERYTHING and _matches(candidate.path, path):
            spec = candidate
            break
    return Topic(key=key, spec=spec, override=replace(spec.delivery, block=True))


def _matches(declared: str, path: str) -> bool:
    a, b = declared.split("/"), path.split("/")
    return len(a) == len(b) and all(x == y or x == "{subject}" for x, y in zip(a, b, strict=True))


def _keep(expr: str) -> Callable[[str], bool]:
    key_matches(expr, expr)  # a malformed expression fails here, once
    return lambda key: key_matches(expr, key)


def _moved(key: str, cell: str) -> str:
    parts = key.split("/", 2)
    if len(parts) == 3 and parts[0] == ROOT:
        return f"{ROOT}/{cell}/{parts[2]}"
    return key


def replay_file(
    bus: Bus,
    path: Path | str,
    *,
    speed: float = 1.0,
    expr: str | None = None,
    stop: threading.Event | None = None,
    on_error: Callable[[McapFormatError], None] | None = None,
    timed: bool = True,
    after: Callable[[Recorded], None] | None = None,
    wait_subscriber_s: float = 1.0,
) -> dict[str, int]:
    """Republish the recorded samples of ``path`` with their original spacing.

    Keys are moved to ``bus.keys.cell``; ``expr`` (relative to ``kobo/<cell>/`` or
    absolute) filters them. ``timed=False`` sends as fast as ``after(sample)`` (called
    after each publish) lets it: lockstep replays for deterministic tests. Returns the
    count of samples sent per key.
    """
    if speed <= 0:
        raise ValueError(f"speed {speed} must be positive")
    keys = bus.keys
    keep = _keep(key_expression(keys, expr)) if expr else None
    topics: dict[str, Topic[Any]] = {}
    sent: dict[str, int] = {}
    start_wall = first_ns = None
    for item in read_mcap(path, on_error):
        key = _moved(item.key, keys.cell)
        if keep is not None and not keep(key):
            continue
        if first_ns is None or start_wall is None:
            # Routes from a fresh session take a moment: the first samples must not go
            # nowhere (one wait, on the first key: the routes of a session form together).
            bus.wait_for_subscriber(_delivery_topic(key, keys.prefix), wait_subscriber_s, stop)
            first_ns, start_wall = item.log_time_ns, time.monotonic()
        due = start_wall + (item.log_time_ns - first_ns) / 1e9 / speed
        delay = due - time.monotonic() if timed else 0.0
        if delay > 0:
            if stop is not None:
                if stop.wait(delay):
                    break
            else:
                time.sleep(delay)
        elif stop is not None and stop.is_set():
            break
        topic = topics.get(key)
        if topic is None:
            topic = topics[key] = _delivery_topic(key, keys.prefix)
        bus.publish_raw(topic, item.payload)
        sent[key] = sent.get(key, 0) + 1
        if after is not None:
            after(item)
    return sent


def summary(path: Path | str) -> dict[str, dict[str, int]]:
    """Messages per key and tag of an MCAP file, read with the plain mcap reader."""
    from mcap.reader import make_reader

    out: dict[str, dict[str, int]] = {}
    with open(path, "rb") as f:
        for schema, channel, _message in make_reader(f).iter_messages():
            tags = out.setdefault(channel.topic, {})
            name = schema.name if schema is not None else UNKNOWN
            tags[name] = tags.get(name, 0) + 1
    return out


# --- commands --------------------------------------------------------------------------------
@click.command()
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--keys", "expr", default=None, help="Key expression [default: kobo/<cell>/**].")
@click.option("--duration", type=click.FloatRange(min=0.0, min_open=True), default=None)
@bus_flags
def record(out: Path, expr: str | None, duration: float | None, **kwargs: Any) -> None:
    """Record every sample on the bus (kobo/<cell>/**) into OUT.mcap until Ctrl-C."""
    from kobo.common.logs import configure_logging

    configure_logging(kwargs.pop("log_format"), kwargs.pop("log_level"), service="record")
    config = bus_config_from(kwargs)
    stop = threading.Event()
    _check_keys(Keys(config.cell), expr)
    try:
        recorder = McapRecorder(out, config.cell, expr or "")
    except OSError as exc:
        raise click.ClickException(f"{out}: {exc.strerror or exc}") from exc
    try:
        with _stop_on_signals(stop), open_session(config) as session:
            bus = Bus(session, service="record", keys=Keys(config.cell))
            recorder.attach(bus)
            bus.declare_alive()  # `kobo up` / `kobo status` see it
            _log.info("record.started", path=str(out), keys=recorder.key_expr)
            stop.wait(duration)
            bus.close()
    finally:
        recorder.close()
    total = sum(recorder.counts.values())
    click.echo(f"wrote {out}: {total} messages on {len(recorder.counts)} keys", err=True)


@click.command("replay")
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--speed", type=click.FloatRange(min=0.0, min_open=True), default=1.0)
@click.option("--keys", "expr", default=None, help="Replay only these keys (key expression).")
@click.option("--loop", is_flag=True, help="Start again at the end.")
@bus_flags
def replay(file: Path, speed: float, expr: str | None, loop: bool, **kwargs: Any) -> None:
    """Republish a recording (FILE.mcap) with its original timing."""
    from kobo.common.logs import configure_logging

    configure_logging(kwargs.pop("log_format"), kwargs.pop("log_level"), service="replay")
    config = bus_config_from(kwargs)
    stop = threading.Event()
    _check_keys(Keys(config.cell), expr)
    errors: list[McapFormatError] = []
    total: dict[str, int] = {}
    with _stop_on_signals(stop), open_session(config) as session:
        bus = Bus(session, service="replay", keys=Keys(config.cell))
        while not stop.is_set():
            sent = replay_file(bus, file, speed=speed, expr=expr, stop=stop, on_error=errors.append)
            for key, n in sent.items():
                total[key] = total.get(key, 0) + n
            if not loop or errors or not sent:
                break
        bus.close()
    click.echo(f"replayed {sum(total.values())} messages on {len(total)} keys", err=True)
    if errors:
        raise click.ClickException(str(errors[0]))


def _check_keys(keys: Keys, expr: str | None) -> None:
    try:
        full = key_expression(keys, expr)
        key_matches(full, full)
    except ValueError as exc:
        raise click.UsageError(f"--keys: {str(exc).split(': ')[0]}") from exc


@contextlib.contextmanager
def _stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGINT / SIGTERM set ``stop`` (so the file is finished) while the command runs."""
    if threading.current_thread() is not threading.main_thread():
        yield  # embedded: the caller stops us
        return

    def handler(_signum: int, _frame: object) -> None:
        stop.set()

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
