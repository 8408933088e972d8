"""`kobo demo`, the main job, end to end: every service up, recording with the key streams."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from common.testing import free_endpoint
from services.bridge import entity_paths

KOBO = str(Path(sys.executable).parent / "kobo")


@pytest.mark.slow
def test_demo_exits_zero_and_records_wrist_and_joint_state(tmp_path: Path) -> None:
    record = tmp_path / "demo" / "kobo.rrd"
    result = subprocess.run(
        [KOBO, "demo", "--duration", "6", "--listen", free_endpoint(), "--record", str(record)],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Kobo demo" in result.stdout
    paths = entity_paths(record)
    assert any(p.startswith("mocap/") and p.endswith("/wrist") for p in paths)
    assert any(p.startswith("robot/joint_state") for p in paths)
    assert (record.parent / "logs" / "sim.log").exists()


def test_demo_refuses_a_bad_duration() -> None:
    result = subprocess.run(
        [KOBO, "demo", "--duration", "0"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert "--duration must be positive" in result.stderr
