"""Typed config: defaults < file < overrides, and one-line errors naming what is wrong."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import msgspec
import pytest

from kobo.common.config import ConfigError, load_config, parse_override


class Watchdog(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    stale_after_s: Annotated[float, msgspec.Meta(gt=0)] = 0.5


class Example(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    publish_rate_hz: Annotated[float, msgspec.Meta(gt=0)] = 200.0
    name: str = "sim"
    watchdog: Watchdog = msgspec.field(default_factory=Watchdog)


def test_defaults_file_and_overrides_merge_in_priority_order(tmp_path: Path) -> None:
    path = tmp_path / "kobo.toml"
    path.write_text('[sim]\npublish_rate_hz = 150\nname = "from-file"\n')
    config = load_config(Example, path, ["name=cli", "watchdog.stale_after_s=0.25"], section="sim")
    assert config == Example(
        publish_rate_hz=150.0, name="cli", watchdog=Watchdog(stale_after_s=0.25)
    )


def test_override_values_parse_as_toml_or_fall_back_to_text() -> None:
    assert parse_override("a.b=3") == (["a", "b"], 3)
    assert parse_override("flag=true") == (["flag"], True)
    assert parse_override("path=runs/x.rrd") == (["path"], "runs/x.rrd")


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["publish_rate_hz=-1"], "publish_rate_hz"),
        (["no_such_field=1"], "no_such_field"),
        (["publish_rate_hz"], "key=value"),
    ],
)
def test_bad_overrides_name_the_field(overrides: list[str], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        load_config(Example, None, overrides)
    assert "\n" not in str(info.value)


def test_bad_files_name_the_file(tmp_path: Path) -> None:
    broken = tmp_path / "broken.toml"
    broken.write_text("publish_rate_hz = [unclosed\n")
    with pytest.raises(ConfigError, match=r"broken\.toml: invalid TOML"):
        load_config(Example, broken)
    with pytest.raises(ConfigError, match=r"missing\.toml: no such config file"):
        load_config(Example, tmp_path / "missing.toml")
