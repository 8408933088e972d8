"""The secure profile: derived ACL, and what it lets each principal do on a real TLS router."""

from __future__ import annotations

import json
import stat
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import json5
import pytest

from kobo.cli.secure import (
    SecureProfile,
    SecureProfileError,
    acl,
    client_names,
    init_profile,
    publishers,
)
from kobo.common import messages as m
from kobo.common.bus import Bus, BusConfig, BusError, open_session
from kobo.common.keys import SIM_COMMAND, TOPICS, Keys
from kobo.common.net import free_port

ZEROS = (0.0,) * 7


def joint_state(stamp_s: float) -> m.JointState:
    return m.JointState(sim_time_s=0.0, stamp_s=stamp_s, position_rad=ZEROS, velocity_rad_s=ZEROS)


STATUS = m.SimStatus(
    sim_time_s=0.0,
    real_time_factor=1.0,
    mode="idle",
    commands_accepted=0,
    commands_rejected=0,
    targets_clipped=0,
    watchdog_brakes=0,
)

pytest.importorskip("cryptography")


@pytest.fixture(scope="module")
def profile(tmp_path_factory: pytest.TempPathFactory) -> SecureProfile:
    return init_profile(tmp_path_factory.mktemp("secure") / "profile")


def test_every_producer_of_keys_py_names_a_principal() -> None:
    for spec in TOPICS:
        publishers(spec)  # raises for a producer word nobody maps
    assert publishers(SIM_COMMAND) == {"skills", "adaptation", "learner"}


def test_the_acl_denies_by_default_and_only_commanders_put_the_command_keys() -> None:
    block = acl()
    assert block["enabled"] is True and block["default_permission"] == "deny"
    rules = {r["id"]: r for r in block["rules"]}
    command_keys = {"kobo/*/sim/command", "kobo/*/learner/input"}
    allowed = {
        policy["id"]
        for policy in block["policies"]
        for rule_id in policy["rules"]
        if rules[rule_id]["messages"] == ["put"]
        and "ingress" in rules[rule_id]["flows"]
        and command_keys & set(rules[rule_id]["key_exprs"])
    }
    # the colocated pair holds adaptation's rights: it runs adaptation
    commanders = {"skills", "adaptation", "learner", "operator", "teach"}
    assert allowed == commanders | {"perception+adaptation"}
    observer = next(p for p in block["policies"] if p["id"] == "observer")
    assert observer["rules"] == ["watch-in", "watch-out"]


def test_profile_files_have_absolute_paths_and_private_keys_stay_private(
    profile: SecureProfile,
) -> None:
    tree = json5.loads(profile.router_config.read_text())
    tls = tree["transport"]["link"]["tls"]
    for value in (*tls.values(), tree["transport"]["auth"]["usrpwd"]["dictionary_file"]):
        if isinstance(value, str):
            assert Path(value).is_absolute() and Path(value).exists()
    assert tree["listen"]["endpoints"] == ["tls/127.0.0.1:7447"]
    for name in client_names():
        client = json5.loads(profile.client_config(name).read_text())
        assert client["transport"]["auth"]["usrpwd"]["user"] == name
        key = Path(client["transport"]["link"]["tls"]["connect_private_key"])
        assert stat.S_IMODE(key.stat().st_mode) == 0o600
    assert stat.S_IMODE((profile.root / "users.txt").stat().st_mode) == 0o600
    assert json.loads((profile.root / "acl.json5").read_text())["access_control"] == acl()


def test_an_existing_profile_is_not_overwritten(profile: SecureProfile) -> None:
    with pytest.raises(SecureProfileError, match="exists already"):
        init_profile(profile.root)
    with pytest.raises(SecureProfileError, match="not a secure profile"):
        SecureProfile.open(profile.root / "clients")


@contextmanager
def tls_router(profile: SecureProfile) -> Iterator[str]:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    config = BusConfig(mode="router", listen=(endpoint,), zenoh_config=str(profile.router_config))
    with open_session(config):
        yield endpoint


@contextmanager
def client(profile: SecureProfile, endpoint: str, name: str) -> Iterator[Bus]:
    config = BusConfig(
        connect=(endpoint,),
        zenoh_config=str(profile.client_config(name)),
        connect_timeout_s=5.0,
    )
    with open_session(config) as session:
        bus = Bus(session, service=name, keys=Keys("lab"))
        try:
            yield bus
        finally:
            bus.close()


def test_each_principal_does_what_the_acl_allows_and_nothing_else(
    profile: SecureProfile, tmp_path: Path
) -> None:
    with (
        tls_router(profile) as endpoint,
        client(profile, endpoint, "sim") as sim,
        client(profile, endpoint, "observer") as observer,
        client(profile, endpoint, "operator") as operator,
    ):
        commands: list[str] = []
        got = threading.Condition()

        def on_command(message: object, _key: str) -> None:
            with got:
                commands.append(type(message).__name__)
                got.notify_all()

        sim.subscribe(sim.keys.sim_command, on_command)
        sim.serve(sim.keys.sim_status, lambda _req: STATUS)
        sim.declare_alive()
        states = observer.latest(observer.keys.sim_joint_state)
        assert observer.wait_for_services({"sim"}, 5.0) == {"sim"}
        assert sim.wait_for_subscriber(sim.keys.sim_joint_state, 5.0)
        sim.publish(sim.keys.sim_joint_state, joint_state(0.0))
        assert states.wait(5.0) is not None  # the observer watches
        assert operator.wait_for_subscriber(operator.keys.sim_command, 5.0)
        observer.publish(observer.keys.sim_command, m.SimStop())  # dropped by the router
        operator.publish(operator.keys.sim_command, m.SimStop())
        with got:
            assert got.wait_for(lambda: commands, 5.0)
        assert operator.query(operator.keys.sim_status, m.SimStatusRequest()) is not None
        with pytest.raises(BusError):
            observer.query(observer.keys.sim_status, m.SimReset(), timeout_s=1.0)
        # the operator's command was behind the observer's on the same path: had the
        # observer's passed, it would have arrived first
        assert commands == ["SimStop"]
        # the observer's joint state never reaches anyone: only the sim may put it
        stamps: list[float] = []

        def on_state(state: m.JointState, _key: str) -> None:
            with got:
                stamps.append(state.stamp_s)
                got.notify_all()

        operator.subscribe(operator.keys.sim_joint_state, on_state)
        # the operator's subscription reaches the router (and, from it, the sim and the
        # observer) some time after subscribe() returns: the sim repeats until it is heard
        deadline = time.monotonic() + 5.0
        while not stamps and time.monotonic() < deadline:
            sim.publish(sim.keys.sim_joint_state, joint_state(1.0))
            with got:
                got.wait_for(lambda: bool(stamps), 0.1)
        assert stamps, "the operator never heard the sim"
        observer.publish(observer.keys.sim_joint_state, joint_state(99.0))
        sim.publish(sim.keys.sim_joint_state, joint_state(2.0))
        with got:
            assert got.wait_for(lambda: 2.0 in stamps, 5.0)
        time.sleep(0.3)  # the observer's sample travels another path: give it time to arrive
        assert 99.0 not in stamps
