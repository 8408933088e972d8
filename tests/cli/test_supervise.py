"""`kobo up` under supervisord, watched by a plain zenoh session that is not project code."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import click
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


def test_a_router_port_in_use_fails_in_one_line_and_starts_nothing(tmp_path: Path) -> None:
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen(1)
        port = taken.getsockname()[1]
        run_dir = tmp_path / "up"
        up = [KOBO, "up", "--listen", f"tcp/127.0.0.1:{port}", "--only", "sim"]
        result = subprocess.run(
            [*up, "--run-dir", str(run_dir)],
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "KOBO_STATE_HOME": str(tmp_path / "state")},
        )
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert lines == [
        f"Error: router cannot listen on tcp/127.0.0.1:{port}: address already in use "
        "(another stack? `kobo status`)"
    ]
    assert "up" not in result.stdout
    assert not (run_dir / "supervisord.pid").exists()


def test_status_and_down_find_the_one_running_stack(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from kobo.cli import supervise

    monkeypatch.setenv("KOBO_STATE_HOME", str(tmp_path / "state"))
    monkeypatch.chdir(tmp_path)  # no runs/up here
    with pytest.raises(click.ClickException, match="no stack is up"):
        supervise.find_stack(None)
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    (run_dir / "supervisord.pid").write_text(str(os.getpid()))  # a live process
    entry = supervise._registry_entry(run_dir)
    entry.parent.mkdir(parents=True)
    entry.write_text(json.dumps({"run_dir": str(run_dir)}))
    assert supervise.find_stack(None)[0] == run_dir
    (run_dir / "supervisord.pid").write_text("999999999")  # gone: forgotten
    with pytest.raises(click.ClickException, match="no stack is up"):
        supervise.find_stack(None)
    assert not entry.exists()


def test_down_reports_and_ends_what_outlived_the_stack(tmp_path: Path) -> None:
    run_dir = tmp_path / "up"
    (run_dir / "logs").mkdir(parents=True)
    (run_dir / "supervisord.conf").write_text(render_config(run_dir, []))
    orphan = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (run_dir / "viewer.pid").write_text(f"{orphan.pid}\n")  # e.g. the bridge's viewer
        result = subprocess.run(
            [KOBO, "down", "--run-dir", str(run_dir)], capture_output=True, text=True, timeout=60
        )
        assert result.returncode == 1, result.stderr
        assert f"killed: viewer (pid {orphan.pid})" in result.stdout
        assert orphan.wait(timeout=10) == -signal.SIGKILL
    finally:
        if orphan.poll() is None:
            orphan.kill()
            orphan.wait()


def test_colocated_services_share_one_process_and_stop_together(router: str) -> None:
    from kobo.common.testing import client_bus, wait_alive

    proc = subprocess.Popen(
        [KOBO, "colocate", "perception", "adaptation", "--connect", router],
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        with client_bus(router, service="watch") as bus:
            assert wait_alive(bus, "perception", 60.0)
            assert wait_alive(bus, "adaptation", 60.0)
    finally:
        proc.terminate()
        assert proc.wait(timeout=30) == 0
        assert proc.stderr is not None
        proc.stderr.close()


def test_colocating_a_service_without_a_factory_is_a_usage_error() -> None:
    result = subprocess.run(
        [KOBO, "colocate", "perception", "teach"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "cannot colocate teach" in result.stderr


def test_up_keeps_every_services_state_under_the_run_dir(tmp_path: Path) -> None:
    from kobo.cli.supervise import _service_configs
    from kobo.common.config import load_config
    from kobo.services.learner.config import LearnerConfig
    from kobo.services.perception.config import PerceptionServiceConfig
    from kobo.services.skills.config import SkillsConfig

    run_dir = tmp_path / "up"
    configs = _service_configs(run_dir, None, None)
    state = (run_dir / "state").resolve()
    perception = load_config(PerceptionServiceConfig, configs["perception"], section="perception")
    skills = load_config(SkillsConfig, configs["skills"], section="skills")
    learner = load_config(LearnerConfig, configs["learner"], section="learner")
    for path in (perception.state_dir, skills.library_path, skills.demo_log_path):
        assert Path(path).is_relative_to(state), path
    assert Path(learner.state_path).parent == state / "learner"
    library, demos = tmp_path / "lib.kobo", tmp_path / "demos"
    demos.mkdir()
    skills = load_config(
        SkillsConfig, _service_configs(run_dir, library, demos)["skills"], section="skills"
    )
    assert (skills.library_path, skills.learn_dir) == (str(library), str(demos))
