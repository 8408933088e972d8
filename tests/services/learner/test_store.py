"""Damaged learner state: one line naming the file, moved aside, never a crash loop."""

from __future__ import annotations

import io
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import structlog

from kobo.services.learner.config import LearnerConfig
from kobo.services.learner.service import LearnerService
from kobo.services.learner.store import (
    LearnerStateError,
    WrongTaskError,
    load_learner,
    resume_learner,
    save_learner,
)

TASK = "sorting"


def saved(tmp_path: Path) -> tuple[Path, LearnerService]:
    path = tmp_path / f"{TASK}.npz"
    service = LearnerService(LearnerConfig(task=TASK, headless=True, state_path=str(path)))
    service.live.learner.q[...] = 1.5  # something learned
    save_learner(path, service.live.learner, TASK)
    return path, service


def rewrite(path: Path, change: Callable[[dict[str, np.ndarray]], None]) -> None:
    with np.load(path, allow_pickle=False) as data:
        arrays = {name: np.asarray(data[name]) for name in data.files}
    change(arrays)
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **arrays)
    path.write_bytes(buffer.getvalue())


def _nan_q(a: dict[str, np.ndarray]) -> None:
    a["q"] = np.full_like(a["q"], np.nan)


def _inf_advice(a: dict[str, np.ndarray]) -> None:
    a["advice"] = np.full_like(a["advice"], np.inf)


def _no_q(a: dict[str, np.ndarray]) -> None:
    del a["q"]


def _bad_shape(a: dict[str, np.ndarray]) -> None:
    a["q"] = a["q"][..., :1]


DAMAGES: dict[str, Callable[[Path], None]] = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "empty": lambda p: p.write_bytes(b""),
    "garbage": lambda p: p.write_bytes(b"PK\x03\x04" + b"\xff" * 100),
    "nan q": lambda p: rewrite(p, _nan_q),
    "inf advice": lambda p: rewrite(p, _inf_advice),
    "missing table": lambda p: rewrite(p, _no_q),
    "wrong shape": lambda p: rewrite(p, _bad_shape),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_state_is_one_line_naming_the_file(tmp_path: Path, damage: str) -> None:
    path, service = saved(tmp_path)
    DAMAGES[damage](path)
    with pytest.raises(LearnerStateError) as caught:
        load_learner(path, TASK, service.mint_config)
    message = str(caught.value)
    assert message.startswith(str(path)) and "\n" not in message


@pytest.mark.parametrize("damage", ["truncated", "nan q"])
def test_the_service_starts_afresh_and_keeps_the_damaged_file_aside(
    tmp_path: Path, damage: str
) -> None:
    path, _ = saved(tmp_path)
    DAMAGES[damage](path)
    damaged = path.read_bytes()
    with structlog.testing.capture_logs() as logs:
        service = LearnerService(LearnerConfig(task=TASK, headless=True, state_path=str(path)))
    assert np.isfinite(service.live.learner.q).all() and not (service.live.learner.q == 1.5).any()
    assert [e["event"] for e in logs if e["log_level"] == "error"] == ["learner.state_corrupt"]
    aside = [p for p in tmp_path.iterdir() if ".corrupt-" in p.name]
    assert len(aside) == 1 and aside[0].read_bytes() == damaged and not path.exists()


def test_a_good_state_resumes_and_another_task_stays_an_error(tmp_path: Path) -> None:
    path, service = saved(tmp_path)
    loaded = resume_learner(path, TASK, service.mint_config)
    assert loaded is not None and (loaded.q == 1.5).all()
    with pytest.raises(WrongTaskError):
        resume_learner(path, "kitchen", service.mint_config)
    assert path.exists()
