"""`kobo up` under supervisord, watched by a plain zenoh session that is not project code."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from kobo.cli.supervise import injector_node, render_config
from kobo.common.testing import free_endpoint
from kobo.services.graph import GRAPH, nodes

KOBO = str(Path(sys.executable).parent / "kobo")


def test_config_starts_in_graph_order_and_stops_whole_groups(tmp_path: Path) -> None:
    chosen = [*nodes(), injector_node("salad", "alice", 3)]
    text = render_config(tmp_path, [(n, ["kobo", *n.args]) for n in chosen])
    priorities = [
        int(line.split("=")[1]) for line in text.splitlines() if line.startswith("priority=")
    ]
    assert priorities == sorted(priorities)
    assert text.count("stopasgroup=true") == len(chosen)
    assert text.count("autorestart=true") == len(chosen)
    assert "[program:router]" in text and "[program:inject-alice]" in text
    assert [n.name for n in nodes(("sim",))] == ["router", "sim"]


def test_config_keeps_paths_with_spaces_and_percent_signs(tmp_path: Path) -> None:
    from supervisor.options import ServerOptions

    run_dir = tmp_path / "my run 100%"
    (run_dir / "logs").mkdir(parents=True)
    command = ["/opt/kobo", "bridge", "--record", str(run_dir / "a b%(here)s.rrd")]
    config_path = run_dir / "supervisord.conf"
    config_path.write_text(render_config(run_dir, [(nodes(("bridge",))[-1], command)]))
    options = ServerOptions()  # supervisord's own parser
    options.configfile = str(config_path)
    options.process_config(do_usage=False)
    program = options.process_group_configs[0].process_configs[0]
    assert shlex.split(program.command) == command
    assert program.stdout_logfile == str(run_dir.resolve() / "logs" / "bridge.log")


def test_unknown_services_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown service"):
        nodes(("nope",))
    assert {n.name for n in GRAPH} >= {"router", "sim", "bridge"}


def plain_session(endpoint: str) -> zenoh.Session:
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", f'["{endpoint}"]')
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


@pytest.fixture
def kobo_up(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    endpoint = free_endpoint()
    run_dir = tmp_path / "up"
    subprocess.run(
        [
            KOBO,
            "up",
            "--listen",
            endpoint,
            "--only",
            "sim",
            "--inject",
            "pickplace",
            "--run-dir",
            str(run_dir),
            "--wait-s",
            "60",
        ],
        check=True,
        capture_output=True,
        timeout=90,
    )
    try:
        yield endpoint, run_dir
    finally:
        subprocess.run([KOBO, "down", "--run-dir", str(run_dir)], capture_output=True, timeout=60)


@pytest.mark.slow
def test_a_killed_sim_is_restarted_and_its_token_comes_back(kobo_up: tuple[str, Path]) -> None:
    endpoint, run_dir = kobo_up
    tokens: dict[str, bool] = {}
    changed = threading.Condition()
    joint_states = {"n": 0}
    wrists = {"n": 0}

    def on_token(sample: zenoh.Sample) -> None:
        with changed:
            tokens[str(sample.key_expr).rsplit("/", 1)[-1]] = sample.kind == zenoh.SampleKind.PUT
            changed.notify_all()

    def count(box: dict[str, int]) -> Callable[[zenoh.Sample], None]:
        def on_sample(_sample: zenoh.Sample) -> None:
            with changed:
                box["n"] += 1
                changed.notify_all()

        return on_sample

    with plain_session(endpoint) as session:
        session.liveliness().declare_subscriber("kobo/lab/@alive/*", on_token, history=True)
        session.declare_subscriber("kobo/lab/sim/joint_state", count(joint_states))
        session.declare_subscriber("kobo/lab/mocap/*/wrist", count(wrists))
        with changed:
            assert changed.wait_for(lambda: tokens.get("sim") and tokens.get("inject-alice"), 20)
            assert changed.wait_for(lambda: joint_states["n"] > 50 and wrists["n"] > 50, 20)

        pid = int(
            subprocess.run(
                [
                    str(Path(sys.executable).parent / "supervisorctl"),
                    "-c",
                    str(run_dir / "supervisord.conf"),
                    "pid",
                    "sim",
                ],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
        )
        os.kill(pid, signal.SIGKILL)
        with changed:
            assert changed.wait_for(lambda: tokens.get("sim") is False, 10)
            gone_at = time.monotonic()
            assert changed.wait_for(lambda: tokens.get("sim") is True, 30)
            before = joint_states["n"]
            assert changed.wait_for(lambda: joint_states["n"] > before + 50, 20)
        print(f"sim token back after {time.monotonic() - gone_at:.2f} s")
