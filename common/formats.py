"""Kobo's data files: wrist streams and coupled demonstrations, as arrays and as CSV (pure).

Notation (thesis sections 2.3.2 and 3.3.1): a motion-capture marker on the human wrist gives
positions :math:`\\mathbf{x}_t \\in \\mathbb{R}^3` (metres, robot base frame) at times
:math:`t` (seconds), optionally with orientations as unit quaternions ``(w, x, y, z)``.
A coupled demonstration (ch. 2, Interaction ProMPs) pairs the observed agent's trajectory
:math:`\\tau^h` (T, Dh), the human wrist, with the controlled agent's :math:`\\tau^r`
(T, Dr), the robot's joints, on the same time grid.

One type and one reader per format (UTF-8 CSV, one header row; ``#`` comment lines and blank
lines are skipped):

* **wrist stream** (:class:`WristStream`; ``kobo inject FILE.csv``,
  ``DIR/<subject>/calibration.csv``): columns ``t,x,y,z`` and optionally ``qw,qx,qy,qz``
  (all four or none), in any order.
* **demonstration** (:class:`Demonstration`; ``DIR/<subject>/<label>/<n>.csv``, written by
  ``kobo generate salad``, read by the skills service): column ``t``, human columns
  ``h_<name>`` (``h_x,h_y,h_z``; ``h_x,h_y`` for 2-D data) and optional robot columns
  ``r_<name>`` (``r_q1`` .. ``r_q7``), at least 2 rows.
* **dataset layout**: a calibration recording ``calibration.csv`` per subject directory
  (the wrist-stream or the demonstration layout); for evaluation, labels are the names of
  the sub-directories (``DIR/<label>/*.csv``); learning never sees them.

On the bus a demonstration travels as :class:`kobo.common.messages.Demonstration`
(:func:`to_message` / :func:`from_message`, validated like a file).

Every problem raises :class:`FormatError`, one line naming the file and, where it applies,
the 1-based line number of the offending row (the header is line 1 when no comment precedes
it). The table checks (header, field counts, finite numbers, increasing ``t``) are
:func:`kobo.common.csvtable.read_table`'s; the column checks are here.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kobo.common import messages as m
from kobo.common.csvtable import CsvTable, CsvTableError, read_table
from kobo.common.errors import KoboError
from kobo.common.persist import atomic_write_text

__all__ = [
    "CALIBRATION_FILE",
    "ELBOW_COLUMNS",
    "POSITION_COLUMNS",
    "QUATERNION_COLUMNS",
    "SHOULDER_COLUMNS",
    "Demonstration",
    "FormatError",
    "WristStream",
    "demonstration_files",
    "find_calibrations",
    "from_message",
    "labeled_demonstrations",
    "read_calibration",
    "read_dataset",
    "read_demonstration",
    "read_stream",
    "to_message",
    "write_demonstration",
    "write_stream",
]

FloatArray = npt.NDArray[np.float64]

POSITION_COLUMNS = ("x", "y", "z")
QUATERNION_COLUMNS = ("qw", "qx", "qy", "qz")
ELBOW_COLUMNS = ("ex", "ey", "ez")  # optional marker of the same arm (issue 10)
SHOULDER_COLUMNS = ("sx", "sy", "sz")
_TIME = "t"
CALIBRATION_FILE = "calibration.csv"


class FormatError(KoboError, ValueError):
    """A wrist-stream or demonstration (file, array or message) that cannot be used; one line."""


def _frozen(array: npt.ArrayLike, shape_tail: tuple[int, ...], name: str) -> FloatArray:
    """A read-only float64 copy of ``array`` with shape ``(T, *shape_tail)``."""
    a = np.array(array, dtype=np.float64, copy=True)
    if a.ndim != 1 + len(shape_tail) or a.shape[1:] != shape_tail:
        want = ", ".join(["T", *map(str, shape_tail)])
        raise FormatError(f"{name} must have shape ({want}), got {a.shape}")
    a.flags.writeable = False
    return a


def _frozen_times(times_s: npt.ArrayLike, min_samples: int = 1, what: str = "") -> FloatArray:
    """A read-only float64 copy of ``times_s``, checked: shape (T,), T >= min_samples,
    finite, increasing. ``what`` (e.g. a demonstration id) prefixes the error."""
    where = f"{what}: " if what else ""
    times = np.array(times_s, dtype=np.float64, copy=True)
    if times.ndim != 1:
        raise FormatError(f"{where}times_s must have shape (T,), got {times.shape}")
    times.flags.writeable = False
    if times.shape[0] < min_samples:
        raise FormatError(f"{where}needs at least {min_samples} sample(s), has {times.shape[0]}")
    if not np.all(np.isfinite(times)):
        raise FormatError(f"{where}times_s: times must be finite")
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        i = int(np.argmax(steps <= 0.0)) + 1
        raise FormatError(
            f"{where}times_s: time must increase, sample {i} has t={times[i]:g} "
            f"after t={times[i - 1]:g}"
        )
    return times


@dataclass(frozen=True, slots=True, eq=False)
class WristStream:
    """A wrist trajectory sampled at increasing times.

    Attributes:
        times_s: shape (T,), strictly increasing seconds.
        positions_m: shape (T, 3), wrist position in metres (robot base frame).
        quats_wxyz: shape (T, 4) unit quaternions ``(w, x, y, z)``, or None.
        elbows_m, shoulders_m: shape (T, 3) further markers of the arm, or None.

    Arrays are copied on construction and read-only, so a stream never changes under its
    holder's feet.
    """

    times_s: FloatArray
    positions_m: FloatArray
    quats_wxyz: FloatArray | None = None
    elbows_m: FloatArray | None = None
    shoulders_m: FloatArray | None = None

    def __post_init__(self) -> None:
        times = _frozen_times(self.times_s)
        for name in ("elbows_m", "shoulders_m"):
            value = getattr(self, name)
            if value is not None:
                marker = _frozen(value, (3,), name)
                if marker.shape[0] != times.shape[0] or not np.all(np.isfinite(marker)):
                    raise FormatError(f"{name} must be finite with one row per sample")
                object.__setattr__(self, name, marker)
        positions = _frozen(self.positions_m, (3,), "positions_m")
        if positions.shape[0] != times.shape[0]:
            raise FormatError(
                f"positions_m has {positions.shape[0]} rows but times_s {times.shape[0]}"
            )
        if not np.all(np.isfinite(positions)):
            raise FormatError("positions_m must be finite")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "positions_m", positions)
        if self.quats_wxyz is not None:
            quats = _frozen(self.quats_wxyz, (4,), "quats_wxyz")
            if quats.shape[0] != times.shape[0] or not np.all(np.isfinite(quats)):
                raise FormatError("quats_wxyz must be finite with one row per sample")
            object.__setattr__(self, "quats_wxyz", quats)

    @classmethod
    def of(
        cls,
        times_s: npt.ArrayLike,
        positions_m: npt.ArrayLike,
        quats_wxyz: npt.ArrayLike | None = None,
        elbows_m: npt.ArrayLike | None = None,
        shoulders_m: npt.ArrayLike | None = None,
    ) -> WristStream:
        """Build from any array-likes (lists, float32 arrays, ...), converted to float64."""

        def arr(x: npt.ArrayLike | None) -> FloatArray | None:
            return None if x is None else np.asarray(x, dtype=np.float64)

        return cls(
            times_s=np.asarray(times_s, dtype=np.float64),
            positions_m=np.asarray(positions_m, dtype=np.float64),
            quats_wxyz=arr(quats_wxyz),
            elbows_m=arr(elbows_m),
            shoulders_m=arr(shoulders_m),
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


@dataclass(frozen=True, slots=True, eq=False, kw_only=True)
class Demonstration:
    """One coupled human-robot demonstration on a common time grid (thesis section 2.2.3).

    Attributes:
        times_s: shape (T,), T >= 2, strictly increasing seconds.
        human: shape (T, Dh), observed agent (wrist position in metres for Dh = 3).
        human_columns: (Dh,) column names without prefix, e.g. ``("x", "y", "z")``.
        robot: shape (T, Dr) controlled agent (joint angles in radians), or None.
        robot_columns: (Dr,) names without prefix, e.g. ``("q1", ..., "q7")``.
        demo_id: where it came from (a file name, a message id); names it in errors.
        subject: the person who demonstrated (their workspace normalises it, eq. 2.15).

    Arrays are copied on construction and read-only.
    """

    times_s: FloatArray
    human: FloatArray
    human_columns: tuple[str, ...] = POSITION_COLUMNS
    robot: FloatArray | None = None
    robot_columns: tuple[str, ...] = ()
    demo_id: str = ""
    subject: str = ""

    def __post_init__(self) -> None:
        where = f"{self.demo_id}: " if self.demo_id else ""
        times = _frozen_times(self.times_s, min_samples=2, what=self.demo_id)
        human = _frozen(self.human, (len(self.human_columns),), f"{where}human")
        if human.shape[0] != times.shape[0] or not np.all(np.isfinite(human)):
            raise FormatError(f"{where}human must be finite with one row per sample")
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "human", human)
        if self.robot is not None:
            robot = _frozen(self.robot, (len(self.robot_columns),), f"{where}robot")
            if robot.shape[0] != times.shape[0] or not np.all(np.isfinite(robot)):
                raise FormatError(f"{where}robot must be finite with one row per sample")
            object.__setattr__(self, "robot", robot)
        elif self.robot_columns:
            raise FormatError(f"{where}robot_columns given without robot data")


# --- CSV reading -------------------------------------------------------------------------


def _read_table(path: Path, min_rows: int = 1) -> CsvTable:
    """The checked table of a stream or demonstration CSV (``t`` present and increasing)."""
    try:
        return read_table(path, increasing=_TIME, min_rows=min_rows)
    except CsvTableError as exc:
        raise FormatError(str(exc)) from exc


def read_stream(path: Path | str) -> WristStream:
    """Read a wrist-stream CSV (``t,x,y,z`` [``,qw,qx,qy,qz``]); see the module docstring."""
    file = Path(path)
    table = _read_table(file)
    line, header = table.header_line, table.header
    missing = [c for c in POSITION_COLUMNS if c not in header]
    if missing:
        raise FormatError(f"{file}: row {line}: missing column(s) {', '.join(missing)}")
    present_q = [c for c in QUATERNION_COLUMNS if c in header]
    if present_q and len(present_q) != len(QUATERNION_COLUMNS):
        absent = [c for c in QUATERNION_COLUMNS if c not in header]
        raise FormatError(
            f"{file}: row {line}: quaternion needs all of qw,qx,qy,qz; missing {', '.join(absent)}"
        )
    quats = table.columns(QUATERNION_COLUMNS) if present_q else None
    markers: dict[str, FloatArray | None] = {}
    for name, columns in (("elbows_m", ELBOW_COLUMNS), ("shoulders_m", SHOULDER_COLUMNS)):
        present = [c for c in columns if c in header]
        if present and len(present) != len(columns):
            absent = [c for c in columns if c not in header]
            raise FormatError(
                f"{file}: row {line}: {name[:-3]} needs all of {','.join(columns)}; "
                f"missing {', '.join(absent)}"
            )
        markers[name] = table.columns(columns) if present else None
    return WristStream(
        times_s=table.column(_TIME),
        positions_m=table.columns(POSITION_COLUMNS),
        quats_wxyz=quats,
        elbows_m=markers["elbows_m"],
        shoulders_m=markers["shoulders_m"],
    )


def _prefixed(header: Sequence[str], prefix: str) -> list[str]:
    return [c for c in header if c.startswith(prefix) and len(c) > len(prefix)]


def read_demonstration(
    path: Path | str, subject: str = "", demo_id: str | None = None
) -> Demonstration:
    """Read a demonstration CSV (``t``, ``h_*`` columns, optional ``r_*`` columns).

    ``demo_id`` defaults to the path; ``subject`` is the person who demonstrated.
    """
    file = Path(path)
    table = _read_table(file, min_rows=2)
    line, header = table.header_line, table.header
    human, robot = _prefixed(header, "h_"), _prefixed(header, "r_")
    if not human:
        raise FormatError(f"{file}: row {line}: no human columns (h_<name>)")
    stray = [c for c in header if c != _TIME and c not in human and c not in robot]
    if stray:
        raise FormatError(
            f"{file}: row {line}: column(s) {', '.join(stray)} are neither t, h_<name> nor r_<name>"
        )
    return Demonstration(
        times_s=table.column(_TIME),
        human=table.columns(human),
        human_columns=tuple(c[2:] for c in human),
        robot=table.columns(robot) if robot else None,
        robot_columns=tuple(c[2:] for c in robot),
        demo_id=str(file) if demo_id is None else demo_id,
        subject=subject,
    )


def read_calibration(path: Path | str) -> tuple[tuple[str, ...], FloatArray]:
    """Columns and positions ``(T, D)`` of a calibration recording.

    Accepts the demonstration layout (``t`` + ``h_*``) and the wrist-stream layout
    (``t,x,y,z``, as written by ``kobo generate salad``).
    """
    file = Path(path)
    table = _read_table(file, min_rows=2)
    human = _prefixed(table.header, "h_")
    if human:
        return tuple(c[2:] for c in human), table.columns(human)
    plain = [c for c in POSITION_COLUMNS if c in table.header]
    if not plain:
        raise FormatError(f"{file}: row {table.header_line}: no position columns (h_* or x, y, z)")
    return tuple(plain), table.columns(plain)


def labeled_demonstrations(
    directory: Path | str, subject: str = ""
) -> list[tuple[str, Demonstration]]:
    """``(label, demo)`` for every ``DIR/<label>/*.csv``, sorted by label then file name."""
    root = Path(directory)
    if not root.is_dir():
        raise FormatError(f"{root}: not a directory")
    out: list[tuple[str, Demonstration]] = []
    for label_dir in sorted(p for p in root.iterdir() if p.is_dir()):
        for f in sorted(label_dir.glob("*.csv")):
            out.append((label_dir.name, read_demonstration(f, subject=subject)))
    if not out:
        raise FormatError(f"{root}: no DIR/<label>/*.csv demonstrations")
    return out


def find_calibrations(root: Path | str) -> dict[Path, Path]:
    """Directory -> its ``calibration.csv`` for ``root`` and every directory below it."""
    return {p.parent: p for p in sorted(Path(root).rglob(CALIBRATION_FILE))}


def demonstration_files(root: Path | str) -> Iterable[Path]:
    """Every demonstration CSV below ``root`` (calibration recordings excluded), sorted."""
    return (p for p in sorted(Path(root).rglob("*.csv")) if p.name != CALIBRATION_FILE)


def read_dataset(root: Path | str) -> list[Demonstration]:
    """Every demonstration below ``root``, its id the relative path and its subject the
    name of the nearest enclosing directory with a ``calibration.csv`` ("" when none)."""
    base = Path(root)
    subjects = find_calibrations(base)
    demos = []
    for f in demonstration_files(base):
        subject = next((d.name for d in subjects if d in f.parents), "")
        demos.append(read_demonstration(f, subject=subject, demo_id=str(f.relative_to(base))))
    return demos


# --- bus messages ------------------------------------------------------------------------


def from_message(msg: m.Demonstration) -> Demonstration:
    """A bus :class:`~kobo.common.messages.Demonstration` as a validated :class:`Demonstration`."""
    try:
        robot = None if msg.robot is None else msg.robot.to_numpy()
        return Demonstration(
            times_s=msg.times_s.to_numpy(),
            human=msg.human.to_numpy(),
            human_columns=tuple(msg.human_columns),
            robot=robot,
            robot_columns=tuple(msg.robot_columns),
            demo_id=msg.demo_id,
            subject=msg.subject,
        )
    except FormatError:
        raise
    except ValueError as exc:  # an NDArray whose bytes and shape disagree
        raise FormatError(f"demonstration {msg.demo_id!r}: {exc}") from exc


def to_message(demo: Demonstration) -> m.Demonstration:
    """The bus message of ``demo``."""
    return m.Demonstration(
        demo_id=demo.demo_id,
        times_s=m.NDArray.of(demo.times_s),
        human=m.NDArray.of(demo.human),
        human_columns=demo.human_columns,
        robot=None if demo.robot is None else m.NDArray.of(demo.robot),
        robot_columns=demo.robot_columns,
        subject=demo.subject,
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
    for columns, marker in (
        (ELBOW_COLUMNS, stream.elbows_m),
        (SHOULDER_COLUMNS, stream.shoulders_m),
    ):
        if marker is not None:
            header.extend(columns)
            parts.append(marker)
    atomic_write_text(path, _format(header, np.hstack(parts)))


def write_demonstration(path: Path | str, demo: Demonstration) -> None:
    """Write ``demo`` as a demonstration CSV, atomically."""
    header = [_TIME, *(f"h_{c}" for c in demo.human_columns)]
    parts = [demo.times_s[:, None], demo.human]
    if demo.robot is not None:
        header.extend(f"r_{c}" for c in demo.robot_columns)
        parts.append(demo.robot)
    atomic_write_text(path, _format(header, np.hstack(parts)))
