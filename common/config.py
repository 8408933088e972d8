"""Typed configuration: a TOML file plus ``key.path=value`` overrides, into a msgspec Struct.

Every service defines its config as a frozen msgspec Struct with defaults, ``Meta``
constraints and units in field names. :func:`load_config` merges, in increasing priority,
the Struct defaults, the file (optionally one table of it), and overrides such as
``--set publish_rate_hz=200`` or ``--set watchdog.stale_after_s=0.3``. Override values
are parsed as TOML (``3``, ``0.5``, ``true``, ``["a", "b"]``) and fall back to a plain string.
Any problem raises :class:`ConfigError` with one line naming the file, key and reason.
"""

from __future__ import annotations

import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import msgspec

from kobo.common.errors import KoboError
from kobo.common.persist import atomic_write_bytes

__all__ = ["Config", "ConfigError", "load_config", "parse_override", "to_toml_dict", "write_config"]

T = TypeVar("T")


class ConfigError(KoboError, ValueError):
    """A configuration file or override that cannot be used (message is one line)."""


class Config(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every typed config: frozen, keyword-only, unknown fields refused, and every
    field checked against its annotation (``Meta`` constraints, literals) also when the
    config is built in Python, not only when it is loaded (msgspec checks on decode only).

    Subclasses that add ``__post_init__`` checks call ``super().__post_init__()`` first.
    """

    def __post_init__(self) -> None:
        for info in msgspec.structs.fields(type(self)):
            try:
                msgspec.convert(getattr(self, info.name), info.type)
            except msgspec.ValidationError as exc:
                raise ConfigError(f"{type(self).__name__}.{info.name}: {exc}") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """``"a.b=1.5"`` -> ``(["a", "b"], 1.5)``."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"override {text!r} must look like key=value")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def _set_path(tree: dict[str, Any], path: list[str], value: Any) -> None:
    node = tree
    for part in path[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise ConfigError(f"override {'.'.join(path)}: {part!r} is not a table")
        node = child
    node[path[-1]] = value


def load_config(
    config_type: type[T],
    path: Path | str | None = None,
    overrides: Iterable[str] = (),
    *,
    section: str | None = None,
    base: Mapping[str, Any] | None = None,
) -> T:
    """Build a ``config_type`` from defaults, a TOML file, and overrides (highest wins)."""
    tree: dict[str, Any] = dict(base or {})
    source = "defaults"
    if path is not None:
        source = str(path)
        try:
            document = tomllib.loads(Path(path).read_text(encoding="utf-8"))
        except FileNotFoundError as exc:
            raise ConfigError(f"{path}: no such config file") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path}: invalid TOML: {exc}") from exc
        if section is not None:
            table = document.get(section, {})
            if not isinstance(table, dict):
                raise ConfigError(f"{path}: [{section}] must be a table")
            document = table
        tree.update(document)
    for override in overrides:
        key_path, value = parse_override(override)
        _set_path(tree, key_path, value)
        source = f"{source} + --set"
    try:
        return msgspec.convert(tree, config_type, strict=False)
    except msgspec.ValidationError as exc:
        raise ConfigError(f"{source}: {exc}") from exc


def write_config(path: Path | str, config: msgspec.Struct, section: str) -> Path:
    """Write ``config`` as the table ``[section]`` of a TOML file, atomically.

    The file is what ``--config FILE`` reads back: tools that start services (``kobo
    demo``) build typed configs and hand them over this way, so a renamed field fails
    where the config is built, not in a child process at run time.
    """
    target = Path(path)
    atomic_write_bytes(target, msgspec.toml.encode({section: config}))
    return target


def to_toml_dict(config: msgspec.Struct) -> dict[str, Any]:
    """The config as plain builtins (for printing or writing an example file)."""
    result: dict[str, Any] = msgspec.to_builtins(config)
    return result
