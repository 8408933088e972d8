"""Atomic, resumable storage of a learner's Q and A tables (``.npz`` bytes).

:func:`load_learner` reads a file and raises :class:`LearnerStateError` (one line naming the
file) for anything that is not a complete, finite learner of the task: a truncated or
foreign file (numpy's zip reader raises ``EOFError``, ``BadZipFile``, ``OSError``, ...), a
missing or mis-shaped table, a NaN or infinite value. :func:`resume_learner` is what a
service calls at start: a damaged file is moved aside (``<file>.corrupt-<time>``) with one
error line and the learner starts afresh, so a bad file never crash-loops the service and
is never overwritten; a file of another task is a configuration error and stays an error.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import structlog

from kobo.common.errors import KoboError
from kobo.common.persist import atomic_write_bytes, move_aside
from kobo.services.learner.mintrl import MintBatch, MintConfig

__all__ = ["LearnerStateError", "load_learner", "resume_learner", "save_learner"]

_log = structlog.get_logger(__name__)


class LearnerStateError(KoboError, ValueError):
    """A learner state file that cannot be loaded (one line naming the file)."""


class WrongTaskError(LearnerStateError):
    """A learner state file of another task (a configuration error, not damage)."""


def save_learner(path: Path | str, learner: MintBatch, task: str) -> None:
    """Write every table of ``learner`` and the task name to ``path`` atomically."""
    buffer = io.BytesIO()
    meta = json.dumps({"task": task, "format": 1})
    arrays: dict[str, np.ndarray] = {"meta": np.asarray(meta), **learner.to_arrays()}
    np.savez(buffer, allow_pickle=False, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def load_learner(path: Path | str, task: str, config: MintConfig) -> MintBatch | None:
    """The learner saved at ``path`` (None if there is no file); :class:`LearnerStateError`
    if it is damaged or not finite, :class:`WrongTaskError` if it is for another task."""
    target = Path(path)
    if not target.exists():
        return None
    try:
        # from bytes: np.load leaves its file open when the zip reader raises
        with np.load(io.BytesIO(target.read_bytes()), allow_pickle=False) as data:
            arrays = {name: np.asarray(data[name]) for name in data.files}
        meta = json.loads(str(arrays.pop("meta", np.asarray("{}"))))
    except Exception as exc:  # numpy's zip reader raises a different type per damage
        why = " ".join(str(exc).split()) or type(exc).__name__  # one line, whatever numpy says
        raise LearnerStateError(f"{target}: not a learner state file ({why})") from exc
    if not isinstance(meta, dict) or meta.get("task") != task:
        found = meta.get("task") if isinstance(meta, dict) else None
        raise WrongTaskError(f"{target}: holds a {found!r} learner, not {task!r}")
    for name, table in arrays.items():
        if table.dtype.kind not in "biuf":
            raise LearnerStateError(f"{target}: table {name} is not numeric ({table.dtype})")
        if table.dtype.kind == "f" and not np.isfinite(table).all():
            raise LearnerStateError(f"{target}: table {name} holds NaN or infinite values")
    try:
        return MintBatch.from_arrays(arrays, config)
    except (ValueError, TypeError) as exc:
        raise LearnerStateError(f"{target}: {exc}") from exc


def resume_learner(path: Path | str, task: str, config: MintConfig) -> MintBatch | None:
    """:func:`load_learner`, except that a damaged file is moved aside (one error line) and
    None returned: the learner starts afresh instead of crash-looping."""
    try:
        return load_learner(path, task, config)
    except WrongTaskError:
        raise
    except LearnerStateError as exc:
        aside = move_aside(path)
        _log.error("learner.state_corrupt", error=str(exc), moved_to=str(aside))
        return None
