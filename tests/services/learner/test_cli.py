"""``kobo rl bench``, ``kobo learner`` and ``kobo teach`` command lines."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from kobo.cli.main import cli


def test_rl_bench_json_progress_and_plot(tmp_path: Path) -> None:
    plot = tmp_path / "curve.png"
    args = ["rl", "bench", "--task", "sorting", "--oracle", "structure", "--runs", "4"]
    args += ["--episodes", "12", "--seed", "2", "--json", "--plot", str(plot)]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    assert set(data["episodes_to_threshold"]) >= {"median", "q25", "q75", "never"}
    assert len(data["curve"]) == 12
    assert data["settings"]["oracles"] == ["structure"] and data["settings"]["runs"] == 4
    assert "episode 12/12" in result.stderr
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_rl_bench_table_and_bad_oracle() -> None:
    runner = CliRunner()
    ok = runner.invoke(cli, ["rl", "bench", "--task", "sorting", "--runs", "3", "--episodes", "5"])
    assert ok.exit_code == 0 and "episodes to 100% of max reward" in ok.stdout
    bad = runner.invoke(
        cli, ["rl", "bench", "--task", "kitchen", "--oracle", "advice:2", "--runs", "2"]
    )
    assert bad.exit_code == 1 and "probability 2.0 is outside [0, 1]" in bad.stderr
    assert bad.stderr.strip().splitlines() == [
        "Error: --oracle: oracle 'advice': probability 2.0 is outside [0, 1]"
    ]


def test_learner_and_teach_help() -> None:
    runner = CliRunner()
    learner = runner.invoke(cli, ["learner", "--help"])
    assert learner.exit_code == 0 and "--connect" in learner.stdout and "--set" in learner.stdout
    teach = runner.invoke(cli, ["teach", "--help"])
    assert teach.exit_code == 0 and "--ui-mode" in teach.stdout and "--port" in teach.stdout


def test_learner_bad_config_is_one_line() -> None:
    result = CliRunner().invoke(
        cli, ["learner", "--set", "task=cooking", "--connect", "tcp/127.0.0.1:1"]
    )
    assert result.exit_code == 2
    assert "task" in result.stderr and "Traceback" not in result.stderr
