"""``--zenoh-config FILE``: a zenoh JSON5 file merged over Kobo's defaults, flags winning."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from kobo.common.bus import BusConfig, open_session, zenoh_config, zenoh_settings
from kobo.common.config import ConfigError
from kobo.common.net import free_endpoint
from kobo.common.testing import client_bus
from kobo.services.sim.cli import sim


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "zenoh.json5"
    path.write_text(text)
    return path


def test_the_file_overrides_kobo_defaults_and_flags_override_the_file(tmp_path: Path) -> None:
    path = _write(
        tmp_path,
        """{ // JSON5: comments and trailing commas
          mode: "peer",
          transport: { link: { tx: { lease: 1234 } } },
          connect: { endpoints: ["tcp/127.0.0.1:7999"] },
        }""",
    )
    from_file = zenoh_config(BusConfig(zenoh_config=str(path)))

    def get(key: str) -> object:
        return json.loads(from_file.get_json(key))

    assert get("transport/link/tx/lease") == 1234
    assert get("mode") == "peer"
    assert get("connect/endpoints") == ["tcp/127.0.0.1:7999"]
    assert get("scouting/multicast/enabled") is False  # Kobo's default kept
    flagged = zenoh_settings(
        BusConfig(zenoh_config=str(path), mode="client", connect=("tcp/127.0.0.1:7001",))
    )
    assert flagged["mode"] == "client"
    assert flagged["connect"]["endpoints"] == ["tcp/127.0.0.1:7001"]
    assert flagged["transport"]["link"]["tx"]["lease"] == 1234


def test_a_setting_from_the_file_reaches_the_session(tmp_path: Path) -> None:
    path = _write(tmp_path, '{ id: "c0ffee42", transport: { link: { tx: { lease: 1500 } } } }')
    endpoint = free_endpoint()
    config = BusConfig(mode="router", listen=(endpoint,), zenoh_config=str(path))
    with open_session(config) as session:
        assert str(session.zid()) == "c0ffee42"
        with client_bus(endpoint) as bus:  # and it routes as usual
            assert bus.session.info.routers_zid() == [session.zid()]


def test_a_router_listens_where_its_file_says(tmp_path: Path) -> None:
    endpoint = free_endpoint()
    path = _write(tmp_path, f'{{ listen: {{ endpoints: ["{endpoint}"] }} }}')
    kobo = Path(sys.executable).with_name("kobo")
    router = subprocess.Popen([str(kobo), "router", "--zenoh-config", str(path)])
    try:
        config = BusConfig(connect=(endpoint,), connect_timeout_s=20.0)
        with open_session(config) as session:
            assert len(session.info.routers_zid()) == 1
    finally:
        router.terminate()
        router.wait(10.0)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("{ mode: ", "invalid JSON5"),
        ("[1, 2]", "must be an object"),
        ('{ mode: "bogus" }', "zenoh refused the configuration"),
    ],
)
def test_a_bad_file_is_one_line_naming_it(tmp_path: Path, text: str, fragment: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        zenoh_config(BusConfig(zenoh_config=str(path)))
    assert str(path) in str(info.value) and fragment in str(info.value)
    result = CliRunner().invoke(sim, ["--zenoh-config", str(path)])
    assert result.exit_code == 2 and fragment in result.output
    assert "Traceback" not in result.output
