"""Wrist-stream and demonstration CSV: round trips and one-line errors naming file and row."""

from __future__ import annotations

from pathlib import Path

import msgspec
import numpy as np
import pytest

from kobo.common.formats import (
    Demonstration,
    FormatError,
    WristStream,
    from_message,
    labeled_demonstrations,
    read_calibration,
    read_dataset,
    read_demonstration,
    read_stream,
    to_message,
    write_demonstration,
    write_stream,
)


def _stream(with_quats: bool) -> WristStream:
    rng = np.random.default_rng(0)
    times = np.arange(50) / 150.0
    quats = rng.normal(size=(50, 4)) if with_quats else None
    if quats is not None:
        quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    return WristStream(times_s=times, positions_m=rng.normal(size=(50, 3)), quats_wxyz=quats)


@pytest.mark.parametrize("with_quats", [False, True])
def test_stream_round_trip(tmp_path: Path, with_quats: bool) -> None:
    stream = _stream(with_quats)
    write_stream(tmp_path / "s.csv", stream)
    header = (tmp_path / "s.csv").read_text().splitlines()[0]
    assert header == ("t,x,y,z,qw,qx,qy,qz" if with_quats else "t,x,y,z")
    back = read_stream(tmp_path / "s.csv")
    np.testing.assert_allclose(back.times_s, stream.times_s, atol=1e-6)
    np.testing.assert_allclose(back.positions_m, stream.positions_m, atol=1e-6)
    if with_quats:
        assert back.quats_wxyz is not None and stream.quats_wxyz is not None
        np.testing.assert_allclose(back.quats_wxyz, stream.quats_wxyz, atol=1e-6)
    else:
        assert back.quats_wxyz is None
    assert back.rate_hz == pytest.approx(150.0)


def test_columns_in_any_order_comments_and_blank_lines(tmp_path: Path) -> None:
    path = tmp_path / "s.csv"
    path.write_text("# recorded by hand\nz,t,y,x\n\n3,0.0,2,1\n6,0.5,5,4\n")
    stream = read_stream(path)
    np.testing.assert_array_equal(stream.positions_m, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(stream.times_s, [0.0, 0.5])


def test_demonstration_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    demo = Demonstration(
        times_s=np.arange(20) / 150.0,
        human=rng.normal(size=(20, 3)),
        human_columns=("x", "y", "z"),
        robot=rng.normal(size=(20, 7)),
        robot_columns=tuple(f"q{i}" for i in range(1, 8)),
    )
    write_demonstration(tmp_path / "d.csv", demo)
    header = (tmp_path / "d.csv").read_text().splitlines()[0]
    assert header == "t,h_x,h_y,h_z,r_q1,r_q2,r_q3,r_q4,r_q5,r_q6,r_q7"
    back = read_demonstration(tmp_path / "d.csv")
    assert back.human_columns == ("x", "y", "z")
    assert back.robot_columns == demo.robot_columns
    np.testing.assert_allclose(back.human, demo.human, atol=1e-6)
    assert back.robot is not None and demo.robot is not None
    np.testing.assert_allclose(back.robot, demo.robot, atol=1e-6)


def test_demonstration_without_robot_2d(tmp_path: Path) -> None:
    path = tmp_path / "d.csv"
    path.write_text("t,h_x,h_y\n0,1,2\n1,3,4\n")
    demo = read_demonstration(path)
    assert demo.robot is None and demo.human.shape == (2, 2)


def test_of_accepts_lists() -> None:
    stream = WristStream.of([0, 1], [[0, 0, 0], [1, 1, 1]], [[1, 0, 0, 0]] * 2)
    assert stream.positions_m.dtype == np.float64 and stream.quats_wxyz is not None


def test_arrays_are_copied_and_read_only() -> None:
    positions = np.zeros((3, 3))
    stream = WristStream(times_s=np.array([0.0, 1.0, 2.0]), positions_m=positions)
    positions[0, 0] = 5.0
    assert stream.positions_m[0, 0] == 0.0
    with pytest.raises(ValueError):
        stream.positions_m[0, 0] = 1.0


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("t,x,y\n0,1,2\n", "row 1: missing column(s) z"),
        ("x,y,z\n0,1,2\n", "row 1: missing column 't'"),
        ("t,x,y,z\n0,1,2,3\n0.1,1,2\n", "row 3: 3 columns, header has 4"),
        ("t,x,y,z\n0,1,2,3\n0.1,1,nan,3\n", "row 3: column 'y' is nan"),
        ("t,x,y,z\n0,1,2,3\n0.1,1,abc,3\n", "row 3: column 'y' is not a number: 'abc'"),
        ("t,x,y,z\n0,1,2,3\n0.1,1,2,3\n0.1,1,2,3\n", "row 4: time 0.1 does not increase"),
        ("t,x,y,z\n0.5,1,2,3\n0.2,1,2,3\n", "row 3: time 0.2 does not increase"),
        ("t,x,y,z\n", "no data rows after the header"),
        ("", "empty file"),
        ("t,x,y,z,qw,qx\n0,1,2,3,1,0\n", "row 1: quaternion needs all of qw,qx,qy,qz"),
        ("t,x,x,z\n0,1,2,3\n", "row 1: duplicate column 'x'"),
        ("# c\nt,x,y\n0,1,2\n", "row 2: missing column(s) z"),
    ],
)
def test_bad_stream_files(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FormatError) as info:
        read_stream(path)
    message = str(info.value)
    assert str(path) in message and fragment in message
    assert "\n" not in message


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="no such file"):
        read_stream(tmp_path / "nope.csv")


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("t,h_x\n0.0,1\n0.1,\n", "row 3: column 'h_x' is empty"),
        ("t,h_x\n0.0,1\n0.1,nan\n", "row 3: column 'h_x' is nan"),
        ("t,h_x\n0.0,1\n0.2,2\n0.1,3\n", "row 4: time 0.1 does not increase"),
        ("t,h_x\n0.0,1\n0.1,2,3\n", "row 3: 3 columns, header has 2"),
        ("t,h_x\n0.0,1\n0.1,abc\n", "row 3: column 'h_x' is not a number"),
        ("h_x,h_y\n1,2\n3,4\n", "row 1: missing column 't'"),
        ("t,r_q1\n0,1\n1,2\n", "row 1: no human columns"),
        ("t,h_x,foo\n0,1,2\n1,2,3\n", "row 1: column(s) foo are neither"),
        ("t,h_x,r_q1\n0,1,2\n1,1\n", "row 3: 2 columns, header has 3"),
        ("t,h_x,r_q1\n0,1,2\n1,1,inf\n", "row 3: column 'r_q1' is inf"),
        ("t,h_x\n0,1\n", "1 data row(s), need at least 2"),
        ("", "empty file"),
    ],
)
def test_bad_demonstration_files(tmp_path: Path, text: str, fragment: str) -> None:
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(FormatError) as info:
        read_demonstration(path)
    message = str(info.value)
    assert str(path) in message and fragment in message
    assert "\n" not in message


def test_demonstrations_skip_comments_like_streams(tmp_path: Path) -> None:
    path = tmp_path / "d.csv"
    path.write_text("# taught by hand\nt,h_x,h_y,r_q1\n\n0.0,1,2,3\n0.1,1.5,2.5,3.5\n")
    demo = read_demonstration(path, subject="alice")
    assert demo.human_columns == ("x", "y") and demo.robot_columns == ("q1",)
    assert demo.demo_id == str(path) and demo.subject == "alice"
    np.testing.assert_allclose(demo.times_s, [0.0, 0.1])


def test_dataset_layout(tmp_path: Path) -> None:
    good = "t,h_x,h_y,r_q1\n0.0,1,2,3\n0.1,1.5,2.5,3.5\n0.2,2,3,4\n"
    for label in ("a", "b"):
        (tmp_path / "s1" / label).mkdir(parents=True)
        (tmp_path / "s1" / label / "1.csv").write_text(good)
    (tmp_path / "s1" / "calibration.csv").write_text("t,x,y,z\n0,1,2,3\n1,2,3,4\n")
    assert [label for label, _ in labeled_demonstrations(tmp_path / "s1")] == ["a", "b"]
    cols, points = read_calibration(tmp_path / "s1" / "calibration.csv")
    assert cols == ("x", "y", "z") and points.shape == (2, 3)
    demos = read_dataset(tmp_path)
    assert [(d.demo_id, d.subject) for d in demos] == [("s1/a/1.csv", "s1"), ("s1/b/1.csv", "s1")]
    with pytest.raises(FormatError, match="no DIR/<label>"):
        labeled_demonstrations(tmp_path / "s1" / "a")


def test_messages_round_trip_and_are_validated() -> None:
    demo = Demonstration(
        times_s=np.arange(3.0),
        human=np.zeros((3, 3)),
        robot=np.ones((3, 7)),
        robot_columns=tuple(f"q{i}" for i in range(1, 8)),
        demo_id="d1",
        subject="bob",
    )
    back = from_message(to_message(demo))
    assert (back.demo_id, back.subject, back.robot_columns) == ("d1", "bob", demo.robot_columns)
    broken = msgspec.structs.replace(to_message(demo), robot=None)  # columns but no data
    with pytest.raises(FormatError, match="d1: robot_columns given without robot data"):
        from_message(broken)


def test_bad_arrays() -> None:
    with pytest.raises(FormatError, match="shape"):
        WristStream(times_s=np.arange(3.0), positions_m=np.zeros((3, 2)))
    with pytest.raises(FormatError, match="increase"):
        WristStream(times_s=np.array([0.0, 0.0]), positions_m=np.zeros((2, 3)))
    with pytest.raises(FormatError, match="finite"):
        WristStream(times_s=np.arange(2.0), positions_m=np.full((2, 3), np.nan))


def test_arm_markers_are_optional_columns_and_round_trip(tmp_path: Path) -> None:
    from kobo.common.formats import WristStream, read_stream, write_stream

    times = np.arange(3) / 150.0
    wrist = np.array([[0.7, 0.0, 0.1]] * 3)
    stream = WristStream.of(times, wrist, elbows_m=wrist + 0.2, shoulders_m=wrist + 0.4)
    path = tmp_path / "arm.csv"
    write_stream(path, stream)
    back = read_stream(path)
    assert back.elbows_m is not None and back.shoulders_m is not None
    assert np.allclose(back.elbows_m, wrist + 0.2) and np.allclose(back.shoulders_m, wrist + 0.4)
    plain = tmp_path / "plain.csv"
    plain.write_text("t,x,y,z\n0,0.7,0,0.1\n")
    assert read_stream(plain).elbows_m is None
    partial = tmp_path / "partial.csv"
    partial.write_text("t,x,y,z,ex,ey\n0,0.7,0,0.1,1,1\n")
    with pytest.raises(FormatError, match=r"partial\.csv: row 1: elbow needs all of ex,ey,ez"):
        read_stream(partial)
