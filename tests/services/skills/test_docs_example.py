"""docs/skills_example.py runs as written, and conditioning helps there."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import numpy as np
import pytest


def test_the_notebook_example_runs(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "example.png"
    monkeypatch.setattr(sys, "argv", ["skills_example.py", str(out)])
    ns = runpy.run_path(str(Path(__file__).parents[3] / "docs" / "skills_example.py"))
    assert out.stat().st_size > 0
    assert 3 <= ns["library"].components <= 4
    d, new = ns["decision"], ns["new"]
    assert d.state == "skill"
    z = new.times_s / new.times_s[-1]

    def err(traj: np.ndarray) -> float:
        pred = np.stack([np.interp(z, d.trajectory_phase, traj[:, j]) for j in range(7)], axis=1)
        return float(np.sqrt(np.mean((pred - new.robot) ** 2)))

    assert err(d.robot_trajectory) < err(d.robot_prior)


def test_learning_without_a_workspace_is_refused_in_one_line() -> None:
    from kobo.services.skills.library import LibraryError, SkillLibrary

    from .synth import make_demo

    demo = make_demo("bowl", np.random.default_rng(0))
    with pytest.raises(LibraryError, match="set_workspace") as info:
        SkillLibrary().learn(demo)
    assert "\n" not in str(info.value)
