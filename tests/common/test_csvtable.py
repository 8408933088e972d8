"""Numeric CSV tables: values read as written, each problem one line naming file and row."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from kobo.common.csvtable import CsvTableError, Problem, read_table


def _error(tmp_path: Path, content: str | bytes, **options: Any) -> CsvTableError:
    """The error reading ``content`` raises; fails the test if it reads."""
    path = tmp_path / "table.csv"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    try:
        read_table(path, **options)
    except CsvTableError as exc:
        assert exc.path == path and str(exc).startswith(f"{path}: ")
        assert "\n" not in str(exc)
        return exc
    raise AssertionError(f"{content!r} was accepted")


def test_reads_header_and_values(tmp_path: Path) -> None:
    path = tmp_path / "a.csv"
    path.write_text("# made by hand\n t , b,a\n\n0, 2.5,-1\n1e-3,3,4\n")
    table = read_table(path, increasing="t")
    assert table.path == path and table.header_line == 2 and table.header == ("t", "b", "a")
    np.testing.assert_array_equal(table.values, [[0.0, 2.5, -1.0], [1e-3, 3.0, 4.0]])
    np.testing.assert_array_equal(table.columns(["a", "t"]), [[-1.0, 0.0], [4.0, 1e-3]])
    np.testing.assert_array_equal(table.column("b"), [2.5, 3.0])


def test_values_are_read_only_and_columns_are_copies(tmp_path: Path) -> None:
    path = tmp_path / "a.csv"
    path.write_text("t,a\n0,1\n1,2\n")
    table = read_table(path)
    with pytest.raises(ValueError):
        table.values[0, 0] = 5.0
    column = table.column("a")
    column[0] = 7.0
    assert table.values[0, 1] == 1.0


def test_without_increasing_column_any_order_is_fine(tmp_path: Path) -> None:
    path = tmp_path / "a.csv"
    path.write_text("a\n3\n1\n1\n")
    assert read_table(path).values.shape == (3, 1)


@pytest.mark.parametrize(
    ("content", "options", "problem", "message"),
    [
        ("", {}, Problem.NO_HEADER, "empty file (no header row)"),
        ("# only a comment\n\n", {}, Problem.NO_HEADER, "empty file (no header row)"),
        ("t,,a\n", {}, Problem.EMPTY_NAME, "row 1: empty column name in header"),
        ("t,a,a\n0,1,2\n", {}, Problem.DUPLICATE_NAME, "row 1: duplicate column 'a'"),
        ('"a\nb","a\nb"\n', {}, Problem.DUPLICATE_NAME, "row 3: duplicate column 'a\\nb'"),
        ("a\n0\n", {"increasing": "t"}, Problem.MISSING_COLUMN, "row 1: missing column 't'"),
        ("t,a\n0,1\n1\n", {}, Problem.FIELD_COUNT, "row 3: 1 columns, header has 2"),
        ("t,a\n0, \n", {}, Problem.EMPTY_VALUE, "row 2: column 'a' is empty"),
        ("t,a\n0,x1\n", {}, Problem.NOT_A_NUMBER, "row 2: column 'a' is not a number: 'x1'"),
        ("t,a\n0,-inf\n", {}, Problem.NOT_FINITE, "row 2: column 'a' is -inf"),
        ("t,a\n0,NaN\n", {}, Problem.NOT_FINITE, "row 2: column 'a' is NaN"),
        (
            "t,a\n0,1\n# gap\n0.5,1\n0.5,2\n",
            {"increasing": "t"},
            Problem.NOT_INCREASING,
            "row 5: time 0.5 does not increase (previous 0.5)",
        ),
        ("t,a\n", {}, Problem.NO_ROWS, "no data rows after the header"),
        ("t,a\n0,1\n", {"min_rows": 2}, Problem.TOO_FEW_ROWS, "1 data row(s), need at least 2"),
    ],
)
def test_problems(
    tmp_path: Path,
    content: str,
    options: dict[str, Any],
    problem: Problem,
    message: str,
) -> None:
    exc = _error(tmp_path, content, **options)
    assert exc.problem is problem and str(exc) == f"{exc.path}: {message}"


def test_first_problem_in_file_order_wins(tmp_path: Path) -> None:
    exc = _error(tmp_path, "t,a\n1,1\n0,1\n2,nan\n", increasing="t")
    assert exc.problem is Problem.NOT_INCREASING and exc.line == 3
    exc = _error(tmp_path, "t,a\n1,1\n2,nan\n0,1\n", increasing="t")
    assert exc.problem is Problem.NOT_FINITE and exc.line == 3


def test_without_comments_blank_and_comment_lines_are_rows(tmp_path: Path) -> None:
    blank = _error(tmp_path, "t,a\n0,1\n\n1,2\n", comments=False)
    assert blank.problem is Problem.FIELD_COUNT and blank.line == 3
    assert blank.facts == {"count": 0, "expected": 2}
    comment = _error(tmp_path, "# c\nt,a\n0,1\n", comments=False, increasing="t")
    assert comment.problem is Problem.MISSING_COLUMN and comment.line == 1


def test_not_utf8(tmp_path: Path) -> None:
    exc = _error(tmp_path, b"t,a\n0,\xff\n")
    assert exc.problem is Problem.NOT_UTF8 and "cannot read: " in str(exc)


def test_missing_and_unreadable_files(tmp_path: Path) -> None:
    with pytest.raises(CsvTableError, match=r"nope\.csv: no such file$") as info:
        read_table(tmp_path / "nope.csv")
    assert info.value.problem is Problem.NO_FILE and info.value.line is None
    with pytest.raises(CsvTableError, match="cannot read: ") as info:
        read_table(tmp_path)
    assert info.value.problem is Problem.UNREADABLE


def test_bad_min_rows(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="min_rows"):
        read_table(tmp_path / "a.csv", min_rows=0)
