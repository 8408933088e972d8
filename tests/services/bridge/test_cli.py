"""``kobo bridge`` and ``kobo view``: flag errors, SIGTERM completes the .rrd, web view URL."""

from __future__ import annotations

import signal
import subprocess
import sys
import tempfile
import urllib.request
from pathlib import Path

import rerun as rr
from click.testing import CliRunner

from kobo.common.testing import client_bus, wait_alive
from kobo.services.bridge.cli import bridge, native_command, view
from kobo.services.bridge.mapping import LogFrame
from kobo.services.bridge.recording import Recorder, entity_paths
from kobo.services.bridge.viewer import free_port, private_env

KOBO = [sys.executable, "-c", "from kobo.cli.main import main; main()"]


def test_bridge_without_sink_is_a_usage_error() -> None:
    result = CliRunner().invoke(bridge, ["--no-serve"])
    assert result.exit_code == 2
    assert "nothing to do: give --record FILE and/or --serve" in result.output


def test_view_of_a_missing_file_is_a_usage_error(tmp_path: Path) -> None:
    result = CliRunner().invoke(view, [str(tmp_path / "nope.rrd")])
    assert result.exit_code == 2
    assert "nope.rrd: no such recording" in result.output


def test_sigterm_completes_the_recording(router: str, tmp_path: Path) -> None:
    record = tmp_path / "bridge.rrd"
    process = subprocess.Popen(
        [*KOBO, "bridge", "--connect", router, "--record", str(record), "--log-format", "json"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        with client_bus(router) as bus:
            assert wait_alive(bus, "bridge", timeout_s=30.0)
        process.send_signal(signal.SIGTERM)
        _, stderr = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, stderr.decode()[-2000:]
    assert b"bridge.recorded" in stderr
    # Complete: the bridge's final counters are in, and the manifest reads.
    assert "bridge/received" in entity_paths(record)
    assert rr.chunk.RrdReader(record).store() is not None


def test_view_web_serves_a_recording_on_loopback(tmp_path: Path) -> None:
    record = tmp_path / "view.rrd"
    recorder = Recorder("kobo-test", record_path=record)
    recorder.apply(LogFrame(1.8e9, None, (("task/events", rr.TextLog("hi")),)))
    recorder.close()
    port = free_port()
    with subprocess.Popen(
        [*KOBO, "view", "--web", "--web-port", str(port), str(record)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    ) as process:
        try:
            assert process.stdout is not None
            url = process.stdout.readline().strip()  # printed once the viewer serves
            assert url.startswith(f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1")
            with urllib.request.urlopen(url, timeout=5) as page:
                assert page.status == 200
            process.send_signal(signal.SIGTERM)
            assert process.wait(timeout=20) == 0
        finally:
            if process.poll() is None:
                process.kill()
                process.wait()


def test_view_binds_the_native_viewers_grpc_server_to_loopback_on_the_given_port(
    tmp_path: Path,
) -> None:
    # Issue 12: `kobo view FILE` left the viewer's own gRPC server on 0.0.0.0:9876.
    record = tmp_path / "view.rrd"
    recorder = Recorder("kobo-test", record_path=record)
    recorder.close()
    port = free_port()
    command = native_command(str(record), port)
    assert command[-4:] == ["--bind", "127.0.0.1", "--port", str(port)]
    live = native_command("rerun+http://127.0.0.1:9876/proxy", 9876)
    assert live[1:3] == ["--connect", "rerun+http://127.0.0.1:9876/proxy"]
    assert live[-4:-1] == ["--bind", "127.0.0.1", "--port"] and live[-1] != "9876"
    # The real CLI says where it listens (headless: no window on a test machine).
    with tempfile.TemporaryDirectory() as home:
        result = subprocess.run(
            [*command, "--headless"],
            env=private_env(Path(home)),
            capture_output=True,
            text=True,
            timeout=60,
            check=False,
        )
    assert f"Listening for gRPC connections on 127.0.0.1:{port}" in result.stdout + result.stderr
