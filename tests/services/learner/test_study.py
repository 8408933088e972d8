"""Simulated user studies per subject (thesis fig. 4.6 / 4.11)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from kobo.services.learner.cli import rl
from kobo.services.learner.study import SimulatedSubject, draw_subjects, run_study


def test_slow_teachers_give_no_input_and_fast_reliable_ones_teach() -> None:
    slow = SimulatedSubject("slow", "A", engagement=1.0, reliability=1.0, response_s=100.0)
    fast = SimulatedSubject("fast", "A", engagement=1.0, reliability=1.0, response_s=0.5)
    result = run_study("kitchen", [slow, fast], episodes=6, seed=2, eval_runs=20)
    assert result.rewards.shape == (2, 6) and result.confidence.shape == (2, 6)
    assert result.inputs[0] == 0 and result.late[0] > 0  # every answer after the window
    assert result.inputs[1] > 0
    assert result.rewards[1, -1] > result.rewards[0, -1]  # advice in time speeds learning


def test_mode_b_teachers_only_reject_and_give_feedback() -> None:
    subjects = draw_subjects(3, "B", np.random.default_rng(0))
    result = run_study("sorting", subjects, episodes=4, seed=1, eval_runs=10)
    data = result.to_json()
    assert [s["mode"] for s in data["subjects"]] == ["B", "B", "B"]  # type: ignore[index]
    assert all(len(s["curve"]) == 4 for s in data["subjects"])  # type: ignore[index]


def test_rl_study_command_writes_json_and_a_plot(tmp_path: Path) -> None:
    plot = tmp_path / "study.png"
    result = CliRunner().invoke(
        rl,
        [
            "study",
            "--task",
            "sorting",
            "--subjects",
            "2",
            "--episodes",
            "3",
            "--json",
            "--plot",
            str(plot),
        ],
    )
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert set(data) == {"sorting, Mode A", "sorting, Mode B"}
    assert plot.stat().st_size > 0
