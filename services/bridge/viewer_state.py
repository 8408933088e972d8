"""Reading a running web viewer's state: what the page's viewer handle reports (pure).

The viewer page that ``rerun --serve-web`` hosts keeps its ``WebHandle`` as
``window._handle``; ``viewer_state()`` returns the Viewer Control API's ``GetStateResponse``,
protobuf-encoded. Kobo has no generated protobuf code for it (the ``.proto`` is not shipped
with rerun-sdk), so this module reads the wire format directly and picks out two things
whose layout is stable across 0.41's state message:

- timelines: ``{1: {1: name, 2: kind}, 3: {1: min, 2: max}}`` -- :func:`newest_times` gives
  the newest time per timeline the viewer holds (ns since the epoch, or since sim start);
- views: ``{1: uuid, 2: class, 3: name, ...}`` -- :func:`view_names` gives the names of the
  views the active blueprint shows.

The benchmark ``bridge_viewer_lag.py`` uses the first to measure how far behind live a
viewer is; the browser test uses the second to check that the blueprint arrived.
:data:`STATE_JS` is the page function that returns the state (base64) and the page's clock.
"""

from __future__ import annotations

import re

__all__ = ["STATE_JS", "newest_times", "view_names"]

STATE_JS = """() => {
  const bytes = window._handle.viewer_state();
  let text = '';
  for (let i = 0; i < bytes.length; i += 8192) {
    text += String.fromCharCode.apply(null, bytes.subarray(i, i + 8192));
  }
  return [Date.now() / 1000, btoa(text)];
}"""

_UUID = re.compile(rb"^[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}$")


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = buf[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


def _fields(buf: bytes) -> list[tuple[int, int | bytes]] | None:
    """The (field number, value) pairs of a protobuf message; None if ``buf`` is not one."""
    out: list[tuple[int, int | bytes]] = []
    i = 0
    try:
        while i < len(buf):
            tag, i = _varint(buf, i)
            number, wire = tag >> 3, tag & 7
            if number == 0:
                return None
            if wire == 0:
                value, i = _varint(buf, i)
                out.append((number, value))
            elif wire == 2:
                size, i = _varint(buf, i)
                if i + size > len(buf):
                    return None
                out.append((number, buf[i : i + size]))
                i += size
            elif wire == 1:
                i += 8
            elif wire == 5:
                i += 4
            else:
                return None
    except IndexError:
        return None
    return out if i == len(buf) else None


def newest_times(state: bytes) -> dict[str, int]:
    """Newest time per timeline name in a viewer state: ``{name: max}`` (ns or sequence).

    A timeline entry is a message ``{1: {1: name, 2: type}, 3: {1: min, 2: max}}``.
    """
    found: dict[str, int] = {}

    def walk(buf: bytes, depth: int) -> None:
        fields = _fields(buf)
        if fields is None or depth > 8:
            return
        by_number: dict[int, list[int | bytes]] = {}
        for number, value in fields:
            by_number.setdefault(number, []).append(value)
        name_msg, range_msg = by_number.get(1, [None])[0], by_number.get(3, [None])[0]
        if isinstance(name_msg, bytes) and isinstance(range_msg, bytes):
            inner, bounds = _fields(name_msg), _fields(range_msg)
            if inner and bounds and isinstance(inner[0][1], bytes):
                values = dict(bounds)
                if inner[0][0] == 1 and isinstance(values.get(2), int):
                    name = inner[0][1].decode("utf-8", "replace")
                    found[name] = max(found.get(name, 0), int(values[2]))
        for _, value in fields:
            if isinstance(value, bytes):
                walk(value, depth + 1)

    walk(state, 0)
    return found


def view_names(state: bytes) -> set[str]:
    """Names of the views in a viewer state (messages ``{1: uuid, 2: class, 3: name}``)."""
    found: set[str] = set()

    def walk(buf: bytes, depth: int) -> None:
        fields = _fields(buf)
        if fields is None or depth > 8:
            return
        values = dict(fields)
        uuid, kind, name = values.get(1), values.get(2), values.get(3)
        is_view = isinstance(uuid, bytes) and _UUID.match(uuid) and isinstance(kind, bytes)
        if is_view and isinstance(name, bytes):
            found.add(name.decode("utf-8", "replace"))
        for _, value in fields:
            if isinstance(value, bytes):
                walk(value, depth + 1)

    walk(state, 0)
    return found
