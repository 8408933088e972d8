"""``kobo skills learn/show/eval`` on small synthetic directories."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from kobo.services.skills.cli import skills

from .synth import GOALS_M, calibration, make_demo, write_csv


def _dataset(root: Path, per_label: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for label in sorted(GOALS_M)[:3]:
        for i in range(per_label):
            write_csv(root / label / f"{i:03d}.csv", make_demo(label, rng, rate_hz=40.0))
    cal = calibration()
    t = np.arange(cal.shape[0]) / 100.0
    np.savetxt(
        root / "calibration.csv",
        np.hstack([t[:, None], cal]),
        delimiter=",",
        header="t,x,y,z",
        comments="",
    )


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    train = tmp_path_factory.mktemp("train")
    test = tmp_path_factory.mktemp("test")
    _dataset(train, 5, 0)
    _dataset(test, 2, 1)
    return train, test


def test_learn_then_show(tmp_path: Path, data: tuple[Path, Path]) -> None:
    train, _ = data
    lib = tmp_path / "lib.kobo"
    runner = CliRunner()
    r = runner.invoke(skills, ["learn", str(train), "--library", str(lib)])
    assert r.exit_code == 0, r.output
    assert "learned 15 demonstrations" in r.output
    r = runner.invoke(skills, ["show", str(lib), "--json"])
    info = json.loads(r.output)
    assert info["demonstrations"] == 15 and info["components"] >= 3
    assert info["robot_columns"] == [f"q{i}" for i in range(1, 8)]
    # learning again extends the same file
    r = runner.invoke(skills, ["learn", str(train), "--library", str(lib)])
    assert (
        json.loads(runner.invoke(skills, ["show", str(lib), "--json"]).output)["demonstrations"]
        == 30
    )


def test_eval_json_fields(data: tuple[Path, Path]) -> None:
    train, test = data
    r = CliRunner().invoke(
        skills,
        [
            "eval",
            "--train",
            str(train),
            "--test",
            str(test),
            "--observe",
            "0.6",
            "--seed",
            "2",
            "--json",
        ],
    )
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    assert set(out["per_label"]) == set(sorted(GOALS_M)[:3])
    for fractions in [*out["per_label"].values(), out["overall"]]:
        assert set(fractions) == {"correct", "wrong", "unknown"}
        assert sum(fractions.values()) == pytest.approx(1.0)
    assert out["overall"]["correct"] >= 0.8
    assert isinstance(out["components"], int)
    assert out["robot_rmse"] is not None and out["robot_rmse_unconditioned"] is not None


def test_bad_csv_is_one_line_error(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    bad = tmp_path / "a" / "x.csv"
    bad.write_text("t,h_x\n0,1\n0.1,nan\n")
    r = CliRunner().invoke(skills, ["learn", str(tmp_path), "--library", str(tmp_path / "l")])
    assert r.exit_code != 0
    assert f"{bad}: row 3" in r.output and len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "l").exists()


def test_observe_flag_validated(data: tuple[Path, Path]) -> None:
    train, test = data
    r = CliRunner().invoke(
        skills, ["eval", "--train", str(train), "--test", str(test), "--observe", "1.5"]
    )
    assert r.exit_code == 2 and "--observe" in r.output
