"""Demonstration CSVs: valid files read, bad ones get one-line errors naming file and row."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kobo.services.skills.demos import (
    DemonstrationError,
    labeled_demos,
    read_calibration,
    read_demo,
)

GOOD = "t,h_x,h_y,r_q1\n0.0,1,2,3\n0.1,1.5,2.5,3.5\n0.2,2,3,4\n"


def _write(tmp_path: Path, text: str, name: str = "d.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_reads_columns(tmp_path: Path) -> None:
    d = read_demo(_write(tmp_path, GOOD))
    assert d.human_columns == ("x", "y") and d.robot_columns == ("q1",)
    np.testing.assert_allclose(d.times_s, [0, 0.1, 0.2])
    assert d.robot is not None and d.robot.shape == (3, 1)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("t,h_x\n0.0,1\n0.1,\n", "row 3: missing value in 'h_x'"),
        ("t,h_x\n0.0,1\n0.1,nan\n", "row 3: 'h_x' is nan"),
        ("t,h_x\n0.0,1\n0.2,2\n0.1,3\n", "row 4: time 0.1 does not increase"),
        ("t,h_x\n0.0,1\n0.1,2,3\n", "row 3: 3 fields but the header has 2"),
        ("t,h_x\n0.0,1\n0.1,abc\n", "row 3: 'h_x' is not a number"),
        ("h_x,h_y\n1,2\n3,4\n", "row 1: no 't' column"),
        ("t,r_q1\n0,1\n1,2\n", "row 1: no observed-agent columns"),
        ("t,h_x,foo\n0,1,2\n1,2,3\n", "row 1: unexpected column 'foo'"),
        ("", "empty file"),
    ],
)
def test_bad_files_name_file_and_row(tmp_path: Path, text: str, fragment: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(DemonstrationError) as info:
        read_demo(path)
    message = str(info.value)
    assert str(path) in message and fragment in message
    assert "\n" not in message


def test_labeled_dirs_and_calibration(tmp_path: Path) -> None:
    for label in ("a", "b"):
        (tmp_path / label).mkdir()
        _write(tmp_path / label, GOOD, "1.csv")
    _write(tmp_path, "t,x,y,z\n0,1,2,3\n1,2,3,4\n", "calibration.csv")
    demos = labeled_demos(tmp_path)
    assert [label for label, _ in demos] == ["a", "b"]
    cols, points = read_calibration(tmp_path / "calibration.csv")
    assert cols == ("x", "y", "z") and points.shape == (2, 3)
