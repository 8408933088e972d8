"""Atomic, resumable storage of a learner's Q and A tables (``.npz`` bytes)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from kobo.common.persist import atomic_write_bytes
from kobo.services.learner.mintrl import MintBatch, MintConfig

__all__ = ["load_learner", "save_learner"]


def save_learner(path: Path | str, learner: MintBatch, task: str) -> None:
    """Write every table of ``learner`` and the task name to ``path`` atomically."""
    buffer = io.BytesIO()
    meta = json.dumps({"task": task, "format": 1})
    arrays: dict[str, np.ndarray] = {"meta": np.asarray(meta), **learner.to_arrays()}
    np.savez(buffer, allow_pickle=False, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


def load_learner(path: Path | str, task: str, config: MintConfig) -> MintBatch | None:
    """The learner saved at ``path`` (None if there is no file); ValueError if it is for
    another task or damaged."""
    target = Path(path)
    if not target.exists():
        return None
    try:
        with np.load(target, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{target}: not a learner state file ({exc})") from exc
    meta = json.loads(str(arrays.pop("meta", np.asarray("{}"))))
    if meta.get("task") != task:
        raise ValueError(f"{target}: holds a {meta.get('task')!r} learner, not {task!r}")
    try:
        return MintBatch.from_arrays(arrays, config)
    except ValueError as exc:
        raise ValueError(f"{target}: {exc}") from exc
