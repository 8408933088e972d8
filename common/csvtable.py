"""Numeric CSV tables with a header row, read with one-line errors naming file and row (pure).

The low-level reader behind the wrist-stream and demonstration files
(:mod:`kobo.common.formats`): it knows nothing of the columns' meaning. A table is a header
row of unique, non-empty column names, then N rows of C numbers each, parsed as the matrix
``values`` of shape (N, C), float64. Checked here, in file order, stopping at the first
problem:

* the file exists, can be read and is UTF-8;
* there is a header row; its names are non-empty and unique;
* the ``increasing`` column (e.g. time ``t`` in seconds) is in the header;
* every row has as many fields as the header; every field is a finite number (not empty,
  not ``nan`` or ``inf``);
* the ``increasing`` column is strictly increasing down the rows;
* there are at least ``min_rows`` rows.

Optionally (``comments=True``) lines whose first field starts with ``#`` and blank lines are
skipped. Row numbers are 1-based physical line numbers (of a row's last line, should a quoted
field span lines), so the header is row 1 when no comment precedes it.

Every problem raises :class:`CsvTableError`, whose message is one line
``FILE: row N: what is wrong`` (``FILE: what is wrong`` where no row applies). It also
carries the problem as data (:class:`Problem` and its ``facts``) for callers that decide on
the kind of problem.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kobo.common.errors import KoboError

__all__ = ["CsvTable", "CsvTableError", "Problem", "read_table"]

FloatArray = npt.NDArray[np.float64]


class Problem(StrEnum):
    """What is wrong with a table; the facts each problem carries are listed in WORDING."""

    NO_FILE = "no_file"
    UNREADABLE = "unreadable"
    NOT_UTF8 = "not_utf8"
    NO_HEADER = "no_header"
    EMPTY_NAME = "empty_name"
    DUPLICATE_NAME = "duplicate_name"
    MISSING_COLUMN = "missing_column"
    FIELD_COUNT = "field_count"
    EMPTY_VALUE = "empty_value"
    NOT_A_NUMBER = "not_a_number"
    NOT_FINITE = "not_finite"
    NOT_INCREASING = "not_increasing"
    NO_ROWS = "no_rows"
    TOO_FEW_ROWS = "too_few_rows"


# str.format templates over an error's facts. Names are shown with repr so that a message
# stays on one line whatever a (quoted) header cell contains.
WORDING: Mapping[Problem, str] = {
    Problem.NO_FILE: "no such file",  # error, strerror
    Problem.UNREADABLE: "cannot read: {error}",  # error, strerror
    Problem.NOT_UTF8: "cannot read: {error}",  # error
    Problem.NO_HEADER: "empty file (no header row)",
    Problem.EMPTY_NAME: "empty column name in header",
    Problem.DUPLICATE_NAME: "duplicate column {column!r}",
    Problem.MISSING_COLUMN: "missing column {column!r}",
    Problem.FIELD_COUNT: "{count} columns, header has {expected}",
    Problem.EMPTY_VALUE: "column {column!r} is empty",
    Problem.NOT_A_NUMBER: "column {column!r} is not a number: {cell!r}",
    Problem.NOT_FINITE: "column {column!r} is {cell}",  # cell: e.g. nan, -inf
    Problem.NOT_INCREASING: "time {value:g} does not increase (previous {previous:g})",
    Problem.NO_ROWS: "no data rows after the header",  # count, min_rows
    Problem.TOO_FEW_ROWS: "{count} data row(s), need at least {min_rows}",  # count, min_rows
}


class CsvTableError(KoboError, ValueError):
    """A table file that cannot be used; ``str()`` is one line ``FILE: row N: ...``.

    Attributes:
        path: the file.
        problem: what is wrong.
        line: 1-based line number of the offending row, or None (whole-file problems).
        facts: the values the wording templates use (column, cell, count, ...).
    """

    def __init__(
        self, path: Path, problem: Problem, line: int | None = None, **facts: object
    ) -> None:
        self.path = path
        self.problem = problem
        self.line = line
        self.facts: Mapping[str, object] = dict(facts)
        super().__init__(self.render())

    def render(self) -> str:
        """The one-line message."""
        template = WORDING[self.problem]
        where = f"{self.path}: " if self.line is None else f"{self.path}: row {self.line}: "
        return where + template.format(**self.facts)


@dataclass(frozen=True, slots=True, eq=False)
class CsvTable:
    """A parsed table.

    Attributes:
        path: the file it was read from.
        header_line: 1-based line number of the header row.
        header: (C,) column names, stripped, unique, in file order.
        values: shape (N, C) float64, finite, read-only; ``values[:, j]`` is ``header[j]``.
    """

    path: Path
    header_line: int
    header: tuple[str, ...]
    values: FloatArray

    def columns(self, names: Sequence[str]) -> FloatArray:
        """A writable (N, len(names)) copy of the named columns, in the order of ``names``."""
        return self.values[:, [self.header.index(n) for n in names]].copy()

    def column(self, name: str) -> FloatArray:
        """A writable (N,) copy of one column."""
        return self.values[:, self.header.index(name)].copy()


def _rows(path: Path, comments: bool) -> Iterator[tuple[int, list[str]]]:
    """(line number, stripped cells) of the rows, skipping comments and blanks if asked."""
    try:
        # Read it all first so that an I/O error is never mistaken for a parse error.
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise CsvTableError(path, Problem.NO_FILE, error=exc, strerror=exc.strerror) from exc
    except UnicodeDecodeError as exc:
        raise CsvTableError(path, Problem.NOT_UTF8, error=exc) from exc
    except OSError as exc:
        raise CsvTableError(path, Problem.UNREADABLE, error=exc, strerror=exc.strerror) from exc
    reader = csv.reader(io.StringIO(text))
    for cells in reader:
        if comments and (all(not c.strip() for c in cells) or cells[0].lstrip().startswith("#")):
            continue
        yield reader.line_num, [c.strip() for c in cells]


def _number(path: Path, line: int, column: str, cell: str) -> float:
    if not cell:
        raise CsvTableError(path, Problem.EMPTY_VALUE, line, column=column)
    try:
        value = float(cell)
    except ValueError:
        raise CsvTableError(path, Problem.NOT_A_NUMBER, line, column=column, cell=cell) from None
    if not math.isfinite(value):
        raise CsvTableError(path, Problem.NOT_FINITE, line, column=column, cell=cell)
    return value


def read_table(
    path: Path | str,
    *,
    increasing: str | None = None,
    min_rows: int = 1,
    comments: bool = True,
) -> CsvTable:
    """Read and check a numeric CSV table (see the module docstring).

    Args:
        path: the CSV file (UTF-8).
        increasing: a column that must be present and strictly increasing (e.g. ``"t"``).
        min_rows: the fewest data rows accepted (>= 1).
        comments: skip blank lines and lines whose first field starts with ``#``.

    Raises:
        CsvTableError: on the first problem, in file order.
    """
    if min_rows < 1:
        raise ValueError(f"min_rows must be >= 1, got {min_rows}")
    file = Path(path)
    rows = _rows(file, comments)
    try:
        header_line, names = next(rows)
    except StopIteration:
        raise CsvTableError(file, Problem.NO_HEADER) from None
    seen: set[str] = set()
    for name in names:
        if not name:
            raise CsvTableError(file, Problem.EMPTY_NAME, header_line)
        if name in seen:
            raise CsvTableError(file, Problem.DUPLICATE_NAME, header_line, column=name)
        seen.add(name)
    header = tuple(names)
    if increasing is not None and increasing not in seen:
        raise CsvTableError(file, Problem.MISSING_COLUMN, header_line, column=increasing)
    k = None if increasing is None else header.index(increasing)
    values: list[list[float]] = []
    previous = -math.inf
    for line, cells in rows:
        if len(cells) != len(header):
            raise CsvTableError(
                file, Problem.FIELD_COUNT, line, count=len(cells), expected=len(header)
            )
        row = [_number(file, line, name, cell) for name, cell in zip(header, cells, strict=True)]
        if k is not None:
            if row[k] <= previous:
                raise CsvTableError(
                    file, Problem.NOT_INCREASING, line, value=row[k], previous=previous
                )
            previous = row[k]
        values.append(row)
    if len(values) < min_rows:
        problem = Problem.NO_ROWS if not values else Problem.TOO_FEW_ROWS
        raise CsvTableError(file, problem, count=len(values), min_rows=min_rows)
    matrix = np.asarray(values, dtype=np.float64).reshape(len(values), len(header))
    matrix.flags.writeable = False
    return CsvTable(path=file, header_line=header_line, header=header, values=matrix)
