"""``kobo bench sharedspace`` end to end on a short run (real sim, predictor, adaptation)."""

from __future__ import annotations

import json

import pytest
from click.testing import CliRunner

from kobo.cli.bench import sharedspace

FIGURES = (
    "min_distance_m",
    "time_below_margin_s",
    "collisions",
    "robot_pieces",
    "robot_idle_s",
    "human_idle_s",
    "replan_ms_p50",
    "replan_ms_p95",
)


@pytest.mark.slow
def test_bench_prints_every_figure_as_json() -> None:
    result = CliRunner().invoke(
        sharedspace,
        ["--mode", "spatial", "--duration", "4", "--warmup", "0", "--seed", "3", "--json"],
    )
    assert result.exit_code == 0, result.output
    row = json.loads(result.output.strip().splitlines()[-1])
    assert row["mode"] == "spatial" and row["seed"] == 3
    for name in FIGURES:
        assert name in row
    assert row["min_distance_m"] > 0.0 and row["collisions"] == 0


def test_bad_mode_is_a_usage_error() -> None:
    result = CliRunner().invoke(sharedspace, ["--mode", "sideways"])
    assert result.exit_code == 2
    assert "sideways" in result.output
