"""Task-space ProMPs of the refill motions and their generated demonstrations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kobo.common.promp.task import TaskProMP, load_promps, save_promps
from kobo.scenarios.refill import RefillDemoConfig, refill_demonstrations

START = np.array([0.30, -0.50, 0.10])
GOAL = np.array([0.60, 0.00, 0.10])
HUMAN = np.array([0.95, 0.00, 0.10])


def test_demonstrations_start_and_end_at_the_stations_and_some_avoid_the_human() -> None:
    cfg = RefillDemoConfig(n_direct=5, n_avoid=4)
    demos = refill_demonstrations(START, GOAL, HUMAN, np.random.default_rng(0), cfg)
    assert len(demos) == 9
    closest = []
    for times, y in demos:
        assert times[0] == 0.0 and np.all(np.diff(times) > 0)
        np.testing.assert_allclose(y[0], START, atol=1e-9)
        np.testing.assert_allclose(y[-1], GOAL, atol=1e-9)
        closest.append(float(np.linalg.norm(y[y.shape[0] // 2, :2] - HUMAN[:2])))  # via point
    assert min(closest[5:]) > max(closest[:5])  # avoiding paths swing farther out


def test_fit_reproduces_the_demonstrations_and_persists(tmp_path: Path) -> None:
    demos = refill_demonstrations(START, GOAL, HUMAN, np.random.default_rng(1))
    promp = TaskProMP.fit("F->E", demos)
    assert promp.mean_w.shape == promp.var_w.shape == (30,)
    assert promp.demo_weights.shape == (len(demos), 30)
    np.testing.assert_allclose(promp.positions([0.0, 1.0]), [START, GOAL], atol=2e-3)
    times, y = demos[0]
    z = times / times[-1]
    fitted = promp.positions(z, promp.demo_weights[0])
    assert np.abs(fitted - y).max() < 0.01
    save_promps(tmp_path / "promps.json", [promp])
    loaded = load_promps(tmp_path / "promps.json")["F->E"]
    np.testing.assert_array_equal(loaded.mean_w, promp.mean_w)
    np.testing.assert_array_equal(loaded.demo_weights, promp.demo_weights)
    assert loaded.duration_s == promp.duration_s


def test_fit_rejects_bad_demonstrations() -> None:
    t = np.linspace(0.0, 1.0, 10)
    good = (t, np.zeros((10, 3)))
    with pytest.raises(ValueError, match="at least 2"):
        TaskProMP.fit("x", [good])
    bad = (t, np.full((10, 3), np.nan))
    with pytest.raises(ValueError, match="demonstration 1"):
        TaskProMP.fit("x", [good, bad])


def test_corrupt_file_is_reported(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a stored task ProMP"):
        TaskProMP.from_bytes(b"{nonsense")
