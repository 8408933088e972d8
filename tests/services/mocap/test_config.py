"""`kobo inject` configuration: a misspelt key is an error, not a silent default."""

from __future__ import annotations

import pytest

from kobo.common.config import ConfigError, load_config
from kobo.services.mocap.config import InjectConfig


def test_overrides_set_fields() -> None:
    config = load_config(InjectConfig, overrides=["speed=2", "subject=bob"])
    assert config.speed == 2.0 and config.subject == "bob"


def test_an_unknown_key_is_refused_with_its_name() -> None:
    with pytest.raises(ConfigError, match="sped"):
        load_config(InjectConfig, overrides=["sped=2"])
