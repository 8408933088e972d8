"""Personal-workspace normalisation (eq. 2.15) is exact on a known calibration."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.services.skills.normalize import Workspace, normalise


def test_workspace_from_half_circles_is_exact() -> None:
    a = np.linspace(0, np.pi, 181)
    xy = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)  # x in [-1,1], y in [0,1]
    yz = np.stack([np.zeros_like(a), np.cos(a), 2 * np.sin(a)], axis=1)  # z in [0, 2]
    ws = Workspace.from_recording(np.concatenate([xy, yz]) + np.array([1.0, 2.0, 3.0]))
    assert ws.lower == pytest.approx((0.0, 1.0, 3.0))  # z: 90 % of [3, 5] from the bottom
    assert ws.upper == pytest.approx((2.0, 3.0, 4.8))
    traj = np.array([[0.0, 1.0, 3.0], [2.0, 3.0, 4.8], [1.0, 2.0, 3.9]])
    np.testing.assert_allclose(
        normalise(traj, ws, start_relative=False), [[0, 0, 0], [10, 10, 10], [5, 5, 5]], atol=1e-12
    )
    np.testing.assert_allclose(
        normalise(traj, ws, start_relative=True), [[0, 0, 0], [10, 10, 10], [5, 5, 5]], atol=1e-12
    )
    shifted = normalise(traj[::-1], ws)
    np.testing.assert_allclose(shifted[0], 0.0)
    np.testing.assert_allclose(shifted[1:], [[5, 5, 5], [-5, -5, -5]], atol=1e-12)


def test_degenerate_calibration_rejected() -> None:
    with pytest.raises(ValueError):
        Workspace.from_recording(np.zeros((10, 3)))
