"""Sample sources and the `kobo generate` / `kobo inject` command lines."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from kobo.common.formats import read_demonstration, read_stream
from kobo.scenarios.pickplace import pickplace_stream
from kobo.services.mocap.cli import generate, inject
from kobo.services.mocap.sources import (
    file_samples,
    salad_profile,
    scenario_samples,
    scenario_stream,
    take,
)


@pytest.mark.parametrize("scenario", ["salad", "pickplace"])
def test_endless_and_finite_scenarios_agree(scenario: str) -> None:
    finite = scenario_stream(scenario, "bob", 3, 10.0)
    endless = take(scenario_samples(scenario, "bob", 3), len(finite))
    np.testing.assert_allclose([s.position_m for s in endless], finite.positions_m)
    np.testing.assert_allclose([s.t_s for s in endless], finite.times_s)
    other = scenario_stream(scenario, "bob", 4, 10.0)
    assert not np.array_equal(other.positions_m, finite.positions_m)


def test_pickplace_source_matches_the_generator_with_ground_truth() -> None:
    np.testing.assert_array_equal(
        scenario_stream("pickplace", "x", 5, 8.0).positions_m,
        pickplace_stream(5, 8.0).sampled.stream.positions_m,
    )


def test_salad_subject_k_is_the_generated_subject_k(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        generate,
        ["salad", "--out", str(tmp_path), "--subjects", "3", "--per-skill", "1", "--seed", "9"],
    )
    assert result.exit_code == 0, result.output
    manifest = json.loads((tmp_path / "subjects.json").read_text())
    generated = manifest["subjects"][2]
    profile = salad_profile("subject3", 9)
    assert profile.name == "subject3"
    np.testing.assert_allclose(profile.start_m, generated["start_m"])
    assert profile.scale == pytest.approx(generated["scale"])
    assert salad_profile("alice", 9) != salad_profile("bob", 9)
    assert salad_profile("alice", 9) == salad_profile("alice", 9)


def test_looped_scenario_repeats() -> None:
    samples = take(scenario_samples("salad", "a", 1, duration_s=1.0, loop=True), 300)
    assert samples[150].position_m == samples[0].position_m
    assert samples[150].t_s > samples[149].t_s


def test_generate_salad_layout(tmp_path: Path) -> None:
    out = tmp_path / "salad"
    result = CliRunner().invoke(
        generate, ["salad", "--out", str(out), "--subjects", "2", "--per-skill", "2", "--seed", "4"]
    )
    assert result.exit_code == 0, result.output
    for subject in ("subject1", "subject2"):
        for label in ("board", "tomato", "bowl", "dressing", "standup"):
            files = sorted((out / subject / label).glob("*.csv"))
            assert [f.name for f in files] == ["000.csv", "001.csv"]
            demo = read_demonstration(files[0])
            assert demo.human_columns == ("x", "y", "z") and demo.robot is not None
            assert demo.robot_columns == tuple(f"q{i}" for i in range(1, 8))
        assert len(read_stream(out / subject / "calibration.csv")) > 1000
    manifest = json.loads((out / "subjects.json").read_text())
    assert [s["name"] for s in manifest["subjects"]] == ["subject1", "subject2"]
    again = tmp_path / "again"
    CliRunner().invoke(
        generate,
        ["salad", "--out", str(again), "--subjects", "2", "--per-skill", "2", "--seed", "4"],
    )
    same = "subject2/bowl/001.csv"
    assert (out / same).read_text() == (again / same).read_text()


def test_generate_pickplace_with_sidecar(tmp_path: Path) -> None:
    out = tmp_path / "pp.csv"
    result = CliRunner().invoke(
        generate, ["pickplace", "--out", str(out), "--duration", "20", "--seed", "2"]
    )
    assert result.exit_code == 0, result.output
    stream = read_stream(out)
    assert stream.rate_hz == pytest.approx(150.0)
    sidecar = json.loads(out.with_suffix(".json").read_text())
    assert set(sidecar["goals_m"]) == {"D", "E", "B", "C"}
    assert {"F", "E", "A"} <= set(sidecar["layout_m"])
    assert sidecar["visits"] and sidecar["visits"][0]["goal"] in ("D", "E")


def test_generate_stream(tmp_path: Path) -> None:
    out = tmp_path / "s.csv"
    args = ["stream", "--scenario", "salad", "--out", str(out), "--duration", "5", "--seed", "1"]
    result = CliRunner().invoke(generate, args)
    assert result.exit_code == 0, result.output
    np.testing.assert_allclose(
        read_stream(out).positions_m,
        scenario_stream("salad", "alice", 1, 5.0).positions_m,
        atol=1e-6,
    )
    assert json.loads(out.with_suffix(".json").read_text())["segments"]


def test_inject_reports_bad_files_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z\n0,1,2,3\n0,1,2,3\n")
    result = CliRunner().invoke(inject, [str(bad), "--subject", "a"])
    assert result.exit_code != 0
    assert f"{bad}: row 3: time 0 does not increase" in result.output
    both = CliRunner().invoke(inject, [str(bad), "--scenario", "salad"])
    assert both.exit_code == 2 and "either FILE.csv or --scenario" in both.output
    neither = CliRunner().invoke(inject, [])
    assert neither.exit_code == 2
    subject = CliRunner().invoke(inject, ["--scenario", "salad", "--subject", "a/b"])
    assert subject.exit_code == 2 and "--subject" in subject.output
    speed = CliRunner().invoke(inject, ["--scenario", "salad", "--speed", "0"])
    assert speed.exit_code == 2


def test_file_samples(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    path.write_text("t,x,y,z\n0,1,2,3\n0.5,4,5,6\n")
    assert [s.position_m for s in file_samples(path)] == [(1, 2, 3), (4, 5, 6)]
    assert len(take(file_samples(path, loop=True), 5)) == 5
