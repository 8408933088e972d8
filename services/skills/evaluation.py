"""Evaluation in the thesis' Table 2.1 form: learn on shuffled training demonstrations, classify
(partial) test demonstrations, compare the robot response with the demonstrated one.

A component's label is the majority label of the training demonstrations it absorbed
(created, or had the largest responsibility for; merges pool them). A test demonstration is
``correct`` when the chosen component's label is its own, ``wrong`` for another label, and
``unknown`` when the library answers "unknown" (or the chosen component absorbed nothing).
``robot_rmse`` is the joint-space RMSE (rad) of the conditioned robot mean (eq. 2.14) on the
test demonstration's samples; ``robot_rmse_unconditioned`` the same for the chosen
component's prior mean; both over the decided (non-unknown) tests, ``None`` without robot
columns or without any decided test.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from typing import Any

import numpy as np

from kobo.common.formats import Demonstration
from kobo.common.promp import phase_from_times
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.library import SkillLibrary
from kobo.services.skills.normalize import Workspace

__all__ = ["component_labels", "evaluate", "observe_prefix"]


def observe_prefix(demo: Demonstration, fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """The first ``fraction`` of the samples (at least 2): times ``(n,)`` and human ``(n, Dh)``."""
    n = max(2, math.ceil(fraction * demo.times_s.size))
    return demo.times_s[:n], demo.human[:n]


def component_labels(library: SkillLibrary, labels_by_demo: dict[str, str]) -> dict[int, str]:
    out: dict[int, str] = {}
    if library.mixture is None:
        return out
    for c in library.mixture.components:
        counts = Counter(labels_by_demo[d] for d in c.demo_ids if d in labels_by_demo)
        if counts:
            out[c.id] = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))[0][0]
    return out


def evaluate(
    train: Sequence[tuple[str, Demonstration]],
    test: Sequence[tuple[str, Demonstration]],
    config: LibraryConfig | None = None,
    *,
    observe: float = 1.0,
    seed: int = 0,
    workspaces: dict[str, Workspace] | None = None,
) -> dict[str, Any]:
    """Learn ``train`` in an order shuffled by ``seed``, evaluate on ``test`` (see module doc)."""
    if not 0.0 < observe <= 1.0:
        raise ValueError("observe must be in (0, 1]")
    lib = SkillLibrary(config)
    for subject, ws in (workspaces or {}).items():
        lib.set_workspace(subject, ws)
    order = np.random.default_rng(seed).permutation(len(train))
    for i in order:
        lib.learn(train[int(i)][1])
    labels_by_demo = {d.demo_id: label for label, d in train}
    comp_label = component_labels(lib, labels_by_demo)
    counts: dict[str, Counter[str]] = {}
    se_c = se_u = 0.0
    n_rmse = 0
    for label, demo in test:
        t, h = observe_prefix(demo, observe)
        dec = lib.decide(t, h, demo.subject)
        if dec.state == "unknown" or dec.component_id not in comp_label:
            outcome = "unknown"
        else:
            outcome = "correct" if comp_label[dec.component_id] == label else "wrong"
        counts.setdefault(label, Counter())[outcome] += 1
        if (
            outcome != "unknown"
            and demo.robot is not None
            and dec.robot_trajectory is not None
            and dec.robot_prior is not None
            and dec.trajectory_phase is not None
        ):
            z = phase_from_times(demo.times_s)  # robot weights use the time phase
            cond = np.stack(
                [
                    np.interp(z, dec.trajectory_phase, dec.robot_trajectory[:, j])
                    for j in range(demo.robot.shape[1])
                ],
                axis=1,
            )
            prior = np.stack(
                [
                    np.interp(z, dec.trajectory_phase, dec.robot_prior[:, j])
                    for j in range(demo.robot.shape[1])
                ],
                axis=1,
            )
            se_c += float(np.mean((cond - demo.robot) ** 2))
            se_u += float(np.mean((prior - demo.robot) ** 2))
            n_rmse += 1

    def fractions(c: Counter[str]) -> dict[str, float]:
        total = sum(c.values())
        return {k: (c[k] / total if total else 0.0) for k in ("correct", "wrong", "unknown")}

    overall: Counter[str] = Counter()
    for c in counts.values():
        overall.update(c)
    return {
        "per_label": {label: fractions(c) for label, c in sorted(counts.items())},
        "overall": fractions(overall),
        "components": lib.components,
        "robot_rmse": math.sqrt(se_c / n_rmse) if n_rmse else None,
        "robot_rmse_unconditioned": math.sqrt(se_u / n_rmse) if n_rmse else None,
        "train_demonstrations": len(train),
        "test_demonstrations": len(test),
        "observe": observe,
        "seed": seed,
    }
