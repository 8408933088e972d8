"""Demonstration files: one CSV per demonstration, read with one-line errors.

Format: a header row, then one row per sample. Column ``t`` (seconds, strictly increasing),
observed-agent columns ``h_<name>`` (e.g. ``h_x,h_y,h_z``; ``h_x,h_y`` for 2-D data) and
optional controlled-agent columns ``r_<name>`` (e.g. ``r_q1``..``r_q7``). A calibration
recording (``calibration.csv``) has ``t`` and the same ``h_*`` columns. For evaluation,
labels are the names of the sub-directories (``DIR/<label>/*.csv``); learning never sees
them. Every problem raises :class:`DemonstrationError` whose message is one line naming the
file and, where it applies, the row (1-based line number, the header is line 1). The table
checks (header, field counts, numbers, increasing ``t``, at least 2 rows) are
:func:`kobo.common.csvtable.read_table`'s, re-raised here in this module's wording; unlike the
mocap reader, comment and blank lines are not skipped.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kobo.common import messages as m
from kobo.common.csvtable import CsvTable, CsvTableError, Problem, read_table

__all__ = [
    "CALIBRATION_FILE",
    "DemoData",
    "DemonstrationError",
    "demo_files",
    "find_calibrations",
    "from_message",
    "labeled_demos",
    "read_calibration",
    "read_demo",
    "to_message",
]

Array = npt.NDArray[np.float64]
CALIBRATION_FILE = "calibration.csv"


class DemonstrationError(ValueError):
    """A demonstration (file or message) that cannot be used; the message is one line."""


@dataclass(frozen=True, eq=False)
class DemoData:
    """One coupled demonstration: times ``(T,)``, human ``(T, Dh)``, robot ``(T, Dr)`` or None."""

    demo_id: str
    times_s: Array
    human: Array
    human_columns: tuple[str, ...]
    robot: Array | None = None
    robot_columns: tuple[str, ...] = ()
    subject: str = ""

    def __post_init__(self) -> None:
        t, h = self.times_s, self.human
        if t.ndim != 1 or t.size < 2:
            raise DemonstrationError(f"{self.demo_id}: needs at least 2 samples")
        if h.ndim != 2 or h.shape[0] != t.size or h.shape[1] != len(self.human_columns):
            raise DemonstrationError(f"{self.demo_id}: human shape {h.shape} does not match")
        if self.robot is not None and (
            self.robot.ndim != 2
            or self.robot.shape[0] != t.size
            or self.robot.shape[1] != len(self.robot_columns)
        ):
            raise DemonstrationError(f"{self.demo_id}: robot shape does not match the times")
        if not np.all(np.isfinite(t)) or not np.all(np.diff(t) > 0.0):
            raise DemonstrationError(f"{self.demo_id}: times must be finite and increasing")
        if not np.all(np.isfinite(h)) or (
            self.robot is not None and not np.all(np.isfinite(self.robot))
        ):
            raise DemonstrationError(f"{self.demo_id}: positions must be finite")


# This module's wording of the table errors (kobo.common.csvtable's checks); callers match on it.
_WORDING = {
    Problem.NO_FILE: "cannot read ({strerror})",
    Problem.UNREADABLE: "cannot read ({strerror})",
    Problem.NOT_UTF8: "not a UTF-8 text file",
    Problem.NO_HEADER: "empty file (expected a header row)",
    Problem.DUPLICATE_NAME: "duplicate column names",
    Problem.MISSING_COLUMN: "no '{column}' column in the header",
    Problem.FIELD_COUNT: "{count} fields but the header has {expected}",
    Problem.EMPTY_VALUE: "missing value in '{column}'",
    Problem.NOT_A_NUMBER: "'{column}' is not a number ({cell!r})",
    Problem.NOT_FINITE: "'{column}' is {cell}",
    Problem.NOT_INCREASING: "time {value} does not increase",
    Problem.NO_ROWS: "needs at least {min_rows} data rows",
    Problem.TOO_FEW_ROWS: "needs at least {min_rows} data rows",
}


def _read_table(path: Path) -> CsvTable:
    """The checked table: ``t`` present and increasing, >= 2 rows, no comment lines."""
    try:
        return read_table(path, increasing="t", min_rows=2, comments=False)
    except CsvTableError as exc:
        raise DemonstrationError(exc.render(_WORDING)) from exc


def _columns(header: Sequence[str], prefix: str) -> list[str]:
    return [c for c in header if c.startswith(prefix) and len(c) > len(prefix)]


def read_demo(path: Path | str, subject: str = "", demo_id: str | None = None) -> DemoData:
    """Read one demonstration CSV (see the module docstring)."""
    p = Path(path)
    table = _read_table(p)
    hi, ri = _columns(table.header, "h_"), _columns(table.header, "r_")
    unknown = [c for c in table.header if c != "t" and c not in hi and c not in ri]
    if unknown:
        raise DemonstrationError(f"{p}: row 1: unexpected column '{unknown[0]}' (t, h_*, r_*)")
    if not hi:
        raise DemonstrationError(f"{p}: row 1: no observed-agent columns 'h_*'")
    return DemoData(
        demo_id=demo_id if demo_id is not None else str(p),
        times_s=table.column("t"),
        human=table.columns(hi),
        human_columns=tuple(c[2:] for c in hi),
        robot=table.columns(ri) if ri else None,
        robot_columns=tuple(c[2:] for c in ri),
        subject=subject,
    )


def read_calibration(path: Path | str) -> tuple[tuple[str, ...], Array]:
    """Columns and positions ``(T, D)`` of a calibration recording.

    Accepts the demonstration layout (``t`` + ``h_*``) and the wrist-stream layout
    (``t,x,y,z``, as written by ``kobo generate salad``).
    """
    p = Path(path)
    table = _read_table(p)
    hi = _columns(table.header, "h_")
    if hi:
        return tuple(c[2:] for c in hi), table.columns(hi)
    plain = [c for c in ("x", "y", "z") if c in table.header]
    if not plain:
        raise DemonstrationError(f"{p}: row 1: no position columns (h_* or x, y, z)")
    return tuple(plain), table.columns(plain)


def labeled_demos(directory: Path | str, subject: str = "") -> list[tuple[str, DemoData]]:
    """``(label, demo)`` for every ``DIR/<label>/*.csv``, sorted by label then file name."""
    root = Path(directory)
    if not root.is_dir():
        raise DemonstrationError(f"{root}: not a directory")
    out: list[tuple[str, DemoData]] = []
    for label_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for f in sorted(label_dir.glob("*.csv")):
            out.append((label_dir.name, read_demo(f, subject=subject)))
    if not out:
        raise DemonstrationError(f"{root}: no DIR/<label>/*.csv demonstrations")
    return out


def find_calibrations(root: Path | str) -> dict[Path, Path]:
    """Directory -> its ``calibration.csv`` for ``root`` and every directory below it."""
    base = Path(root)
    return {p.parent: p for p in sorted(base.rglob(CALIBRATION_FILE))}


def demo_files(root: Path | str) -> Iterable[Path]:
    """Every demonstration CSV below ``root`` (calibration recordings excluded), sorted."""
    return (p for p in sorted(Path(root).rglob("*.csv")) if p.name != CALIBRATION_FILE)


def from_message(msg: m.Demonstration) -> DemoData:
    """A bus :class:`~kobo.common.messages.Demonstration` as :class:`DemoData` (validated)."""
    try:
        times = np.array(msg.times_s.to_numpy(), dtype=np.float64)
        human = np.array(msg.human.to_numpy(), dtype=np.float64)
        robot = None if msg.robot is None else np.array(msg.robot.to_numpy(), dtype=np.float64)
    except ValueError as exc:
        raise DemonstrationError(f"demonstration {msg.demo_id!r}: {exc}") from exc
    return DemoData(
        demo_id=msg.demo_id,
        times_s=times,
        human=human,
        human_columns=tuple(msg.human_columns),
        robot=robot,
        robot_columns=tuple(msg.robot_columns),
        subject=msg.subject,
    )


def to_message(demo: DemoData) -> m.Demonstration:
    return m.Demonstration(
        demo_id=demo.demo_id,
        times_s=m.NDArray.of(demo.times_s),
        human=m.NDArray.of(demo.human),
        human_columns=demo.human_columns,
        robot=None if demo.robot is None else m.NDArray.of(demo.robot),
        robot_columns=demo.robot_columns,
        subject=demo.subject,
    )
