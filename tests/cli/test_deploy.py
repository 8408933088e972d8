"""deploy/README.md, followed: `kobo up --secure` on one host, and two meshed hosts.

The two hosts are network namespaces (``deploy/lab-netns.sh``) where root allows it, else
two stacks on separate loopback ports. Every observation is made from outside the stacks:
clients of their routers, as a person's tools would be.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import json5
import pytest
import zenoh

from kobo.cli.secure import SecureProfile, init_profile
from kobo.common import messages as m
from kobo.common.bus import Bus, BusConfig, BusError, open_session
from kobo.common.keys import Keys
from kobo.common.net import free_port
from kobo.common.testing import wait_until

pytest.importorskip("cryptography")

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
KOBO = str(BIN / "kobo")
WATCH = str(Path(__file__).with_name("bus_watch.py"))
pytestmark = pytest.mark.slow


def run(command: list[str], env: dict[str, str], timeout: float = 150.0) -> str:
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=timeout)
    assert result.returncode == 0, f"{' '.join(command)}:\n{result.stdout}\n{result.stderr}"
    return result.stdout


@pytest.fixture
def env(tmp_path: Path) -> dict[str, str]:
    # The stacks register in a state home of the test's own, and the run dirs are its own.
    return {**os.environ, "KOBO_STATE_HOME": str(tmp_path / "state")}


@contextmanager
def stack(args: list[str], run_dir: Path, env: dict[str, str], prefix: list[str]) -> Iterator[str]:
    """`kobo up ARGS` (under ``prefix``, e.g. ``ip netns exec NS``); yields its output."""
    up = [*prefix, KOBO, "up", *args, "--run-dir", str(run_dir), "--no-serve", "--wait-s", "90"]
    try:
        yield run(up, env)
    finally:
        subprocess.run(
            [*prefix, KOBO, "down", "--run-dir", str(run_dir)],
            capture_output=True,
            env=env,
            timeout=90,
        )


def client(profile: SecureProfile, endpoint: str, name: str) -> BusConfig:
    return BusConfig(
        connect=(endpoint,), zenoh_config=str(profile.client_config(name)), connect_timeout_s=5
    )


def raw_open(tree: dict[str, object]) -> zenoh.Session:
    """A plain zenoh client session (not Kobo's code), failing fast."""
    base = {"mode": "client", "scouting": {"multicast": {"enabled": False}}}
    config = {**base, **tree}
    config["connect"] = {**config["connect"], "timeout_ms": 1000, "exit_on_failure": True}  # type: ignore[dict-item]
    return zenoh.open(zenoh.Config.from_json5(json.dumps(config)))


def test_secure_stack_lets_each_client_do_what_its_principal_may(
    tmp_path: Path, env: dict[str, str]
) -> None:
    profile = init_profile(tmp_path / "profile")
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    args = ["--secure", str(profile.root), "--listen", endpoint, "--only", "sim"]
    with stack(args, tmp_path / "run", env, []) as printed:
        assert "sim" in printed and "NOT UP" not in printed
        # kobo status finds the stack without flags (from another directory) and watches
        # as the observer
        status = subprocess.run(
            [KOBO, "status"], capture_output=True, text=True, env=env, cwd=tmp_path, timeout=60
        )
        assert status.returncode == 0, status.stderr
        assert "live: sim" in status.stdout and "(secure)" in status.stdout

        # a plain TCP client, and TLS clients without or with wrong credentials, are refused
        observer = json5.loads(profile.client_config("observer").read_text())
        tls = observer["transport"]["link"]["tls"]
        wrong_password = json5.loads(profile.client_config("observer").read_text())
        wrong_password["transport"]["auth"]["usrpwd"]["password"] = "not-it"
        other_cert = json5.loads(profile.client_config("observer").read_text())
        other_cert["transport"]["link"]["tls"] = json5.loads(
            profile.client_config("sim").read_text()
        )["transport"]["link"]["tls"]
        refused = {
            "plain tcp": {"connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]}},
            "tls, no credentials": {
                "connect": {"endpoints": [endpoint]},
                "transport": {"link": {"tls": {"root_ca_certificate": tls["root_ca_certificate"]}}},
            },
            "tls, certificate but no password": {
                "connect": {"endpoints": [endpoint]},
                "transport": {"link": {"tls": tls}},
            },
            "tls, wrong password": {**wrong_password, "connect": {"endpoints": [endpoint]}},
        }
        for what, tree in refused.items():
            with pytest.raises(zenoh.ZError):
                raw_open(tree).close()
                pytest.fail(f"{what}: session opened")

        executed: list[m.ExecutedCommand] = []
        states: list[m.JointState] = []
        got = threading.Condition()

        def on_executed(message: m.ExecutedCommand, _key: str) -> None:
            with got:
                executed.append(message)
                got.notify_all()

        def on_state(message: m.JointState, _key: str) -> None:
            with got:
                states.append(message)
                got.notify_all()

        with (
            open_session(client(profile, endpoint, "observer")) as watching,
            open_session(client(profile, endpoint, "operator")) as commanding,
        ):
            # a valid password with another principal's certificate matches no subject:
            # the session opens, and sees nothing
            stranger = raw_open({**other_cert, "connect": {"endpoints": [endpoint]}})
            stranger_states = [0]
            stranger.declare_subscriber(
                "kobo/lab/sim/joint_state", lambda _s: stranger_states.__setitem__(0, 1)
            )
            obs = Bus(watching, service="observer", keys=Keys("lab"))
            op = Bus(commanding, service="operator", keys=Keys("lab"))
            obs.subscribe(obs.keys.sim_joint_state, on_state)
            op.subscribe(op.keys.sim_executed, on_executed)
            with got:  # the observer watches
                assert got.wait_for(lambda: len(states) >= 20, 30.0)
            assert obs.wait_for_subscriber(obs.keys.sim_command, 10.0)
            obs.publish(obs.keys.sim_command, m.SimStop(command_id=101))  # dropped
            stranger.put("kobo/lab/sim/command", m.encode(m.SimStop(command_id=102)))
            op.publish(op.keys.sim_command, m.SimStop(command_id=103))
            with got:  # the operator commands
                assert got.wait_for(lambda: any(e.command_id == 103 for e in executed), 30.0)
            with pytest.raises(BusError):  # the observer may not query (a reset commands)
                obs.query(obs.keys.sim_status, m.SimReset(), timeout_s=2.0)
            assert op.query(op.keys.sim_status, m.SimStatusRequest()).commands_accepted >= 1
            # the commands sent before the operator's would have been executed before it
            assert [e.command_id for e in executed] == [103]
            assert stranger_states == [0]
            stranger.close()
            obs.close()
            op.close()


class Watch:
    """A bus_watch.py subprocess: counts samples per key on one router."""

    def __init__(self, prefix: list[str], endpoint: str, config: Path, keys: list[str]) -> None:
        self.proc = subprocess.Popen(
            [*prefix, sys.executable, WATCH, endpoint, str(config), *keys],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stdout is not None
        assert json.loads(self.proc.stdout.readline()) == {"ready": True}

    def counts(self) -> dict[str, int]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write("\n")
        self.proc.stdin.flush()
        return dict(json.loads(self.proc.stdout.readline()))

    def grows(self, key: str, by: int, timeout_s: float) -> bool:
        start = self.counts()[key]
        return wait_until(lambda: self.counts()[key] >= start + by, timeout_s, poll_s=0.1)

    def close(self) -> None:
        with suppress(OSError):
            assert self.proc.stdin is not None
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


def _netns_allowed() -> bool:
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return False
    probe = f"kbprobe{os.getpid()}"
    ok = subprocess.run(["ip", "netns", "add", probe], capture_output=True).returncode == 0
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return ok


@contextmanager
def hosts() -> Iterator[tuple[list[str], list[str], str, str]]:
    """(robot prefix, perception prefix, robot's lab address, perception's local address)."""
    if not _netns_allowed():
        yield [], [], "127.0.0.1", "127.0.0.1"
        return
    name = f"kb{os.getpid() % 100000}"
    script = str(ROOT / "deploy" / "lab-netns.sh")
    subprocess.run(["bash", script, "up", name], check=True, capture_output=True)
    try:
        yield (
            ["ip", "netns", "exec", f"{name}-robot"],
            ["ip", "netns", "exec", f"{name}-perception"],
            "192.0.2.1",
            "127.0.0.1",
        )
    finally:
        subprocess.run(["bash", script, "down", name], capture_output=True)


def test_two_meshed_hosts_share_the_bus_and_survive_a_router_kill(
    tmp_path: Path, env: dict[str, str]
) -> None:
    with hosts() as (robot, perception, robot_address, _):
        netns = bool(robot)
        profile = init_profile(tmp_path / "profile", hosts=[robot_address])
        robot_port = 7447 if netns else free_port()
        perception_port = 7447 if netns else free_port()
        robot_local = f"tls/127.0.0.1:{robot_port}"
        robot_lab = f"tls/{robot_address}:{robot_port}"
        perception_local = f"tls/127.0.0.1:{perception_port}"
        secure = ["--secure", str(profile.root)]
        robot_args = [*secure, "--only", "sim", "--inject", "pickplace", "--listen", robot_local]
        if netns:
            robot_args += ["--listen", robot_lab]
        # the perception host runs perception and adaptation colocated (one session, the
        # pair's own principal in the ACL)
        perception_args = [
            *secure,
            *("--only", "perception", "--only", "adaptation"),
            *("--colocate", "perception,adaptation"),
            *("--listen", perception_local, "--connect-router", robot_lab),
        ]
        observer = profile.client_config("observer")
        belief = "kobo/lab/perception/alice/belief"
        joint_state = "kobo/lab/sim/joint_state"
        with (
            stack(robot_args, tmp_path / "robot", env, robot),
            stack(perception_args, tmp_path / "perception", env, perception),
        ):
            on_robot = Watch(robot, robot_local, observer, [belief, joint_state])
            on_perception = Watch(perception, perception_local, observer, [joint_state])
            try:
                # wrist poses injected on the robot host become beliefs on the perception
                # host, seen back on the robot host; joint states reach the perception host
                assert on_robot.grows(belief, 20, 60.0)
                assert on_perception.grows(joint_state, 20, 60.0)
                run_dir = tmp_path / "perception"
                ctl = [str(BIN / "supervisorctl"), "-c", str(run_dir / "supervisord.conf")]
                pid = int(run([*ctl, "pid", "router"], env).strip())
                os.kill(pid, signal.SIGKILL)
                # the robot host runs on: its joint states still flow on its router
                assert on_robot.grows(joint_state, 50, 30.0)
                # the perception host's router is restarted, meshes again, and its
                # perception reconnects: beliefs come back to the robot host
                assert on_robot.grows(belief, 20, 90.0)
            finally:
                on_robot.close()
                on_perception.close()
