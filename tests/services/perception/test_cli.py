"""``kobo perception goals --stream FILE.csv [--json]``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from kobo.common.formats import write_stream
from kobo.scenarios.pickplace import pickplace_stream
from kobo.services.perception.cli import perception


def test_goals_learned_from_a_recorded_stream(tmp_path: Path) -> None:
    scenario = pickplace_stream(11, 45.0)
    path = tmp_path / "wrist.csv"
    write_stream(path, scenario.sampled.stream)
    result = CliRunner().invoke(perception, ["goals", "--stream", str(path), "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.output)
    means = np.array([g["mean"] for g in out["goals"]])
    assert len(means) == 4 and all(isinstance(g["support"], int) for g in out["goals"])
    for true in scenario.goals_m.values():
        assert np.min(np.linalg.norm(means - true, axis=1)) < 0.05
    table = CliRunner().invoke(perception, ["goals", "--stream", str(path)])
    assert table.exit_code == 0 and "support" in table.output


def test_bad_stream_and_flags_are_one_line_errors(tmp_path: Path) -> None:
    runner = CliRunner()
    missing = runner.invoke(perception, ["goals", "--stream", str(tmp_path / "no.csv")])
    assert missing.exit_code == 2 and "no such file" in missing.output
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z\n0,0,0,0\n0.1,0,zero,0\n")
    result = runner.invoke(perception, ["goals", "--stream", str(bad)])
    assert result.exit_code == 1 and str(bad) in result.output
    assert len(result.output.strip().splitlines()) == 1
    flag = runner.invoke(
        perception, ["goals", "--stream", str(bad), "--set", "goals.min_support=-1"]
    )
    assert flag.exit_code == 2 and "min_support" in flag.output
