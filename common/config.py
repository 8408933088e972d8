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

__all__ = ["ConfigError", "load_config", "parse_override", "to_toml_dict"]

T = TypeVar("T")


class ConfigError(KoboError, ValueError):
    """A configuration file or override that cannot be used (message is one line)."""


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


def to_toml_dict(config: msgspec.Struct) -> dict[str, Any]:
    """The config as plain builtins (for printing or writing an example file)."""
    result: dict[str, Any] = msgspec.to_builtins(config)
    return result
