"""``kobo bench sharedspace`` end to end on a short run (real sim, predictor, adaptation)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from kobo.cli.bench import sharedspace

FIGURES = (
    "min_separation_m",
    "contacts",
    "time_below_margin_s",
    "ssm_violation_s",
    "robot_pieces",
    "human_idle_s",
    "robot_idle_s",
    "replan_ms_p50",
    "replan_ms_p95",
    "min_distance_m",
    "collisions",
)


@pytest.mark.slow
def test_bench_prints_runs_and_summary_as_json(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        sharedspace,
        ["--mode", "spatial", "--duration", "3", "--warmup", "0", "--seed", "3",
         "--seeds", "2", "--json", "--plot", str(tmp_path)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    payload = json.loads(result.stdout.strip().splitlines()[-1])
    runs = payload["runs"]
    assert [(r["mode"], r["seed"]) for r in runs] == [("spatial", 3), ("spatial", 4)]
    for name in FIGURES:
        assert name in runs[0]
    assert runs[0]["human"] == "oblivious" and runs[0]["particle_filter"] is True
    summary = payload["summary"]["spatial"]
    assert summary["seeds"] == 2
    assert summary["min_separation_m_worst"] == min(r["min_separation_m"] for r in runs)
    assert (tmp_path / "sharedspace_bars.png").stat().st_size > 0
    assert (tmp_path / "sharedspace_separation.png").stat().st_size > 0


def test_bad_mode_is_a_usage_error() -> None:
    result = CliRunner().invoke(sharedspace, ["--mode", "sideways"])
    assert result.exit_code == 2
    assert "sideways" in result.output
