"""Wrist streams and coupled demonstrations as arrays and as CSV files (pure, no transport).

Notation (thesis sections 2.3.2 and 3.3.1): a motion-capture marker on the human wrist gives
positions :math:`\\mathbf{x}_t \\in \\mathbb{R}^3` (metres, robot base frame) at times
:math:`t` (seconds), optionally with orientations as unit quaternions ``(w, x, y, z)``.
A coupled demonstration (ch. 2, Interaction ProMPs) pairs the human wrist trajectory
:math:`\\tau^h` (T, 3) with the robot's joint trajectory :math:`\\tau^r` (T, 7) on the same
time grid.

File formats (UTF-8 CSV with one header row, ``#`` comment lines and blank lines skipped):

* **wrist stream** (``kobo inject FILE.csv``, ``DIR/<subject>/calibration.csv``): columns
  ``t,x,y,z`` and optionally ``qw,qx,qy,qz`` (all four or none), in any order.
* **demonstration** (``DIR/<subject>/<label>/<n>.csv``, read by the skills service): column
  ``t``, human columns ``h_<name>`` (``h_x,h_y,h_z``) and optional robot columns
  ``r_<name>`` (``r_q1`` .. ``r_q7``).

Every file check raises :class:`StreamFormatError`, whose message is one line naming the
file and the 1-based line number of the offending row (the header is line 1 when there are
no comments): missing or duplicate columns, wrong column count, a non-number or NaN/inf,
non-increasing time, an empty file. The table checks are :func:`kobo.common.csvtable.read_table`'s,
re-raised as :class:`StreamFormatError` at this module's boundary; the column checks are here.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kobo.common.csvtable import CsvTable, CsvTableError, Problem, read_table
from kobo.common.persist import atomic_write_text

__all__ = [
    "POSITION_COLUMNS",
    "QUATERNION_COLUMNS",
    "Demonstration",
    "StreamFormatError",
    "WristStream",
    "read_demonstration",
    "read_stream",
    "write_demonstration",
    "write_stream",
]

FloatArray = npt.NDArray[np.float64]

POSITION_COLUMNS = ("x", "y", "z")
QUATERNION_COLUMNS = ("qw", "qx", "qy", "qz")
_TIME = "t"


class StreamFormatError(ValueError):
    """A wrist-stream or demonstration file (or array) that cannot be used; one-line message."""


def _frozen(array: npt.ArrayLike, shape_tail: tuple[int, ...], name: str) -> FloatArray:
    """A read-only float64 copy of ``array`` with shape ``(T, *shape_tail)``."""
    a = np.array(array, dtype=np.float64, copy=True)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        want = ", ".join(["T", *map(str, shape_tail)])
        raise StreamFormatError(f"{name} must have shape ({want}), got {a.shape}")
    a.flags.writeable = False
    return a


def _frozen_times(times_s: npt.ArrayLike) -> FloatArray:
    """A read-only float64 copy of ``times_s``, checked: shape (T,), T >= 1, finite, increasing."""
    times = np.array(times_s, dtype=np.float64, copy=True)
    if times.ndim != 1:
        raise StreamFormatError(f"times_s must have shape (T,), got {times.shape}")
    times.flags.writeable = False
    if times.shape[0] == 0:
        raise StreamFormatError("times_s: no samples")
    if not np.all(np.isfinite(times)):
        raise StreamFormatError("times_s: times must be finite")
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        i = int(np.argmax(steps <= 0.0)) + 1
        raise StreamFormatError(
            f"times_s: time must increase, sample {i} has t={times[i]:g} after t={times[i - 1]:g}"
        )
    return times


@dataclass(frozen=True, slots=True, eq=False)
class WristStream:
    """A wrist trajectory sampled at increasing times.

    Attributes:
        times_s: shape (T,), strictly increasing seconds.
        positions_m: shape (T, 3), wrist position in metres (robot base frame).
        quats_wxyz: shape (T, 4) unit quaternions ``(w, x, y, z)``, or None.

    Arrays are copied on construction and read-only, so a stream never changes under its
    holder's feet.
    """

    times_s: FloatArray
    positions_m: FloatArray
    quats_wxyz: FloatArray | None = None

    def __post_init__(self) -> None:
        times = _frozen_times(self.times_s)
        positions = _frozen(self.positions_m, (3,), "positions_m")
        if positions.shape[0] != times.shape[0]:
            raise StreamFormatError(
                f"positions_m has {positions.shape[0]} rows but times_s {times.shape[0]}"
            )
        if not np.all(np.isfinite(positions)):
            raise StreamFormatError("positions_m must be finite")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "positions_m", positions)
        if self.quats_wxyz is not None:
            quats = _frozen(self.quats_wxyz, (4,), "quats_wxyz")
            if quats.shape[0] != times.shape[0] or not np.all(np.isfinite(quats)):
                raise StreamFormatError("quats_wxyz must be finite with one row per sample")
            object.__setattr__(self, "quats_wxyz", quats)

    @classmethod
    def of(
        cls,
        times_s: npt.ArrayLike,
        positions_m: npt.ArrayLike,
        quats_wxyz: npt.ArrayLike | None = None,
    ) -> WristStream:
        """Build from any array-likes (lists, float32 arrays, ...), converted to float64."""
        return cls(
            times_s=np.asarray(times_s, dtype=np.float64),
            positions_m=np.asarray(positions_m, dtype=np.float64),
            quats_wxyz=None if quats_wxyz is None else np.asarray(quats_wxyz, dtype=np.float64),
        )

    def __len__(self) -> int:
        return int(self.times_s.shape[0])

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    @property
    def rate_hz(self) -> float:
        """Mean sample rate, (T - 1) / duration; 0 for a single sample."""
        return (len(self) - 1) / self.duration_s if len(self) > 1 else 0.0


@dataclass(frozen=True, slots=True, eq=False)
class Demonstration:
    """One coupled human-robot demonstration on a common time grid (thesis section 2.2.3).

    Attributes:
        times_s: shape (T,), strictly increasing seconds.
        human: shape (T, Dh), observed agent (wrist position in metres for Dh = 3).
        human_columns: (Dh,) column names without prefix, e.g. ``("x", "y", "z")``.
        robot: shape (T, Dr) controlled agent (joint angles in radians), or None.
        robot_columns: (Dr,) names without prefix, e.g. ``("q1", ..., "q7")``.
    """

    times_s: FloatArray
    human: FloatArray
    human_columns: tuple[str, ...] = POSITION_COLUMNS
    robot: FloatArray | None = None
    robot_columns: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        times = _frozen_times(self.times_s)
        human = _frozen(self.human, (len(self.human_columns),), "human")
        if human.shape[0] != times.shape[0] or not np.all(np.isfinite(human)):
            raise StreamFormatError("human must be finite with one row per sample")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "human", human)
        if self.robot is not None:
            robot = _frozen(self.robot, (len(self.robot_columns),), "robot")
            if robot.shape[0] != times.shape[0] or not np.all(np.isfinite(robot)):
                raise StreamFormatError("robot must be finite with one row per sample")
            object.__setattr__(self, "robot", robot)
        elif self.robot_columns:
            raise StreamFormatError("robot_columns given without robot data")


# --- CSV reading -------------------------------------------------------------------------


# Wording of the table errors these files have always had (kobo.common.csvtable's default, but
# for an empty field): callers and users match on it.
_WORDING = {Problem.EMPTY_VALUE: "column {column!r} is not a number: ''"}


def _read_table(path: Path) -> CsvTable:
    """The checked table of a stream or demonstration CSV (``t`` present and increasing)."""
    try:
        return read_table(path, increasing=_TIME)
    except CsvTableError as exc:
        raise StreamFormatError(exc.render(_WORDING)) from exc


def read_stream(path: Path | str) -> WristStream:
    """Read a wrist-stream CSV (``t,x,y,z`` [``,qw,qx,qy,qz``]); see the module docstring."""
    file = Path(path)
    table = _read_table(file)
    line, header = table.header_line, table.header
    missing = [c for c in POSITION_COLUMNS if c not in header]
    if missing:
        raise StreamFormatError(f"{file}: row {line}: missing column(s) {', '.join(missing)}")
    present_q = [c for c in QUATERNION_COLUMNS if c in header]
    if present_q and len(present_q) != len(QUATERNION_COLUMNS):
        absent = [c for c in QUATERNION_COLUMNS if c not in header]
        raise StreamFormatError(
            f"{file}: row {line}: quaternion needs all of qw,qx,qy,qz; missing {', '.join(absent)}"
        )
    quats = table.columns(QUATERNION_COLUMNS) if present_q else None
    return WristStream(
        times_s=table.column(_TIME),
        positions_m=table.columns(POSITION_COLUMNS),
        quats_wxyz=quats,
    )


def read_demonstration(path: Path | str) -> Demonstration:
    """Read a demonstration CSV (``t``, ``h_*`` columns, optional ``r_*`` columns)."""
    file = Path(path)
    table = _read_table(file)
    line, header = table.header_line, table.header
    human = [c for c in header if c.startswith("h_")]
    robot = [c for c in header if c.startswith("r_")]
    if not human:
        raise StreamFormatError(f"{file}: row {line}: no human columns (h_<name>)")
    stray = [c for c in header if c != _TIME and c not in human and c not in robot]
    if stray:
        raise StreamFormatError(
            f"{file}: row {line}: column(s) {', '.join(stray)} are neither t, h_<name> nor r_<name>"
        )
    return Demonstration(
        times_s=table.column(_TIME),
        human=table.columns(human),
        human_columns=tuple(c[2:] for c in human),
        robot=table.columns(robot) if robot else None,
        robot_columns=tuple(c[2:] for c in robot),
    )


# --- CSV writing ------------------------------------------------------------------------


def _format(header: Sequence[str], table: FloatArray) -> str:
    # Time with ns digits (a 150 Hz grid must stay exactly evenly spaced); the other columns
    # with 6 decimals: micrometres / microradians, far below the 1 cm marker noise (repr of
    # floats would triple the file size for no information).
    lines = [",".join(header)]
    lines.extend(f"{row[0]:.9f}," + ",".join(f"{v:.6f}" for v in row[1:]) for row in table.tolist())
    return "\n".join(lines) + "\n"


def write_stream(path: Path | str, stream: WristStream) -> None:
    """Write ``stream`` as a wrist-stream CSV, atomically (tmp + fsync + rename)."""
    header = [_TIME, *POSITION_COLUMNS]
    parts = [stream.times_s[:, None], stream.positions_m]
    if stream.quats_wxyz is not None:
        header.extend(QUATERNION_COLUMNS)
        parts.append(stream.quats_wxyz)
    atomic_write_text(path, _format(header, np.hstack(parts)))


def write_demonstration(path: Path | str, demo: Demonstration) -> None:
    """Write ``demo`` as a demonstration CSV, atomically."""
    header = [_TIME, *(f"h_{c}" for c in demo.human_columns)]
    parts = [demo.times_s[:, None], demo.human]
    if demo.robot is not None:
        header.extend(f"r_{c}" for c in demo.robot_columns)
        parts.append(demo.robot)
    atomic_write_text(path, _format(header, np.hstack(parts)))
