"""Real mocap files in: a C3D marker with occluded frames, injected onto the bus."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kobo.common import messages as m
from kobo.common.formats import FormatError
from kobo.common.testing import client_bus, running, wait_alive
from kobo.services.mocap.c3d import read_c3d_marker
from kobo.services.mocap.config import InjectConfig
from kobo.services.mocap.injector import stream_samples
from kobo.services.mocap.service import InjectorService

KOBO = str(Path(sys.executable).parent / "kobo")
RATE_HZ = 150.0
FRAMES = 150
OCCLUDED = [*range(40, 52), 90]  # NaN frames (a marker behind the person's arm) ...
ZEROED = [120, 121]  # ... and frames an exporter wrote as (0, 0, 0)


def _write_c3d(path: Path) -> np.ndarray:
    """A two-marker file in mm at 150 Hz; returns the wrist's true positions in metres."""
    import ezc3d

    t = np.arange(FRAMES) / RATE_HZ
    wrist_m = np.stack([0.6 + 0.2 * t, 0.1 * np.sin(2 * np.pi * t), 0.1 + 0.05 * t], axis=1)
    points = np.ones((4, 2, FRAMES))
    points[:3, 0, :] = wrist_m.T * 1000.0  # mm
    points[:3, 1, :] = 500.0
    points[:3, 0, OCCLUDED] = np.nan
    points[:3, 0, ZEROED] = 0.0
    c3d = ezc3d.c3d()
    c3d["parameters"]["POINT"]["RATE"]["value"] = [RATE_HZ]
    c3d["parameters"]["POINT"]["LABELS"]["value"] = ("alice:RWRA", "alice:LWRA")
    c3d["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    c3d["data"]["points"] = points
    c3d.write(str(path))
    return wrist_m


def test_a_c3d_marker_arrives_in_metres_at_150_hz_with_gaps_counted(
    router: str, tmp_path: Path
) -> None:
    path = tmp_path / "session.c3d"
    truth = _write_c3d(path)
    found = read_c3d_marker(path, "RWRA", "alice")
    gaps = len(OCCLUDED) + len(ZEROED)
    assert (found.label, found.rate_hz, found.frames, found.gaps) == (
        "alice:RWRA",
        150.0,
        150,
        gaps,
    )
    config = InjectConfig(subject="alice", wait_subscriber_s=5.0, block_on_congestion=True)
    service = InjectorService(config, stream_samples(found.stream))
    kept = [i for i in range(FRAMES) if i not in OCCLUDED and i not in ZEROED]
    with client_bus(router) as bus:
        fifo = bus.queue(bus.keys.wrist("alice"), maxsize=10_000)
        with running(service, router):
            assert wait_alive(bus, "inject-alice")
            assert service.finished.wait(20.0)
            received: list[m.WristPose] = []
            while len(received) < len(kept):
                item = fifo.get(timeout_s=5.0)
                assert item is not None, f"only {len(received)} of {len(kept)} arrived"
                received.append(item[0])
            assert fifo.get(timeout_s=0.2) is None  # nothing for the gaps: never zeros
    positions = np.array([p.position_m for p in received])
    np.testing.assert_allclose(positions, truth[kept], atol=1e-6)  # metres, not mm
    # Stamps keep the file's frame times: 1/150 s apart, and the gaps show as longer steps.
    steps = np.diff([p.stamp_s for p in received])
    expected = np.diff(kept) / RATE_HZ
    np.testing.assert_allclose(steps, expected, atol=2e-3)
    assert np.median(steps) == pytest.approx(1 / RATE_HZ, abs=1e-4)


def test_bad_c3d_input_is_a_one_line_error(tmp_path: Path) -> None:
    path = tmp_path / "session.c3d"
    _write_c3d(path)
    with pytest.raises(FormatError, match="no marker 'NOPE'"):
        read_c3d_marker(path, "NOPE")
    result = subprocess.run(
        [KOBO, "inject", str(path), "--marker", "NOPE"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 1
    assert result.stderr.strip().splitlines() == [
        f"Error: {path}: no marker 'NOPE' (markers: alice:RWRA, alice:LWRA)"
    ]
    garbage = tmp_path / "garbage.c3d"
    garbage.write_bytes(b"not a c3d file at all" * 10)
    with pytest.raises(FormatError, match="not a readable C3D file"):
        read_c3d_marker(garbage, "RWRA")
