"""``kobo bridge`` and ``kobo view``: flag errors, SIGTERM completes the .rrd, web view URL."""

from __future__ import annotations

import signal
import subprocess
import sys
import urllib.request
from pathlib import Path

import rerun as rr
from click.testing import CliRunner

from kobo.common.testing import client_bus, wait_alive
from kobo.services.bridge.cli import bridge, view
from kobo.services.bridge.mapping import LogFrame
from kobo.services.bridge.recording import Recorder, entity_paths
from kobo.services.bridge.viewer import free_port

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
