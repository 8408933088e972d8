"""``kobo down`` finds and stops a bridge viewer left over (issue 11: it said "down" and left
it running), by the pid file the bridge keeps in the run dir."""

from __future__ import annotations

import subprocess
import tempfile
from pathlib import Path

from click.testing import CliRunner

from kobo.cli.supervise import down, render_config, viewer_pid_file
from kobo.common.testing import wait_until
from kobo.services.bridge.viewer import LiveViewer, _start_ticks, free_port, leftover, private_env


def test_down_stops_a_leftover_viewer(tmp_path: Path) -> None:
    run_dir = tmp_path / "up"
    run_dir.mkdir()
    (run_dir / "supervisord.conf").write_text(render_config(run_dir, []))  # nothing running
    web, grpc = free_port(), free_port()
    pid_file = viewer_pid_file(run_dir)
    with tempfile.TemporaryDirectory() as home:
        orphan = subprocess.Popen(
            LiveViewer(web_port=web, grpc_port=grpc).command(),
            env=private_env(Path(home)),
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # as the bridge spawns it: its own process group
        )
        try:
            assert wait_until(lambda: _start_ticks(orphan.pid) is not None, timeout_s=10.0)
            pid_file.write_text(f"{orphan.pid} {_start_ticks(orphan.pid)}\n")
            assert leftover(pid_file) == orphan.pid
            result = CliRunner().invoke(down, ["--run-dir", str(run_dir)])
            # Said and stopped: `down` reads the pid files of the run dir.
            assert f"bridge-viewer (pid {orphan.pid})" in result.output, result.output
            assert orphan.wait(timeout=10) != 0
        finally:
            if orphan.poll() is None:
                orphan.kill()
                orphan.wait()
    assert leftover(pid_file) is None
    again = CliRunner().invoke(down, ["--run-dir", str(run_dir)])
    assert "bridge-viewer" not in again.output
