"""Evaluation in the thesis' Table 2.1 form: learn on shuffled training demonstrations, classify
(partial) test demonstrations, compare the robot response with the demonstrated one.

A component's label is the majority label of the training demonstrations it absorbed
(created, or had the largest responsibility for; merges pool them). A test demonstration is
``correct`` when the chosen component's label is its own, ``wrong`` for another label, and
``unknown`` when the library answers "unknown" (or the chosen component absorbed nothing).

Robot figures (joint-space RMSE in rad over the test demonstration's samples, pooled as the
root of the mean per-test mean square; ``None`` without robot columns or decided tests),
all on the same tests (the ones ours decided) and all seeing only the first ``observe`` of
each test's samples:

- ``robot_rmse``: ours, the chosen component conditioned on the observation (eq. 2.14);
- ``robot_rmse_unconditioned``: the chosen component's prior mean;
- ``robot_rmse_labeled``: the baseline that knows the labels, one maximum-likelihood
  Interaction ProMP per true label from the same weights (same basis, same ridge), with the
  same covariance rule as ours (the prior :math:`\\nu_0\\Sigma_{init}` and the floor, see
  :mod:`kobo.services.skills.mixture`), conditioned the same way (phase estimation and
  eq. 2.14 on the true label's component); ``robot_rmse_labeled_unconditioned`` its mean.

Recognition and regression apart (the labeled baseline is *given* the true label at test
time, ours must recognise it, so ``robot_rmse / robot_rmse_labeled`` charges every wrong
answer of ours, conditioned on another skill's expert, to the regression):

- ``labeled_gate``: correct / wrong / unknown of the labeled baseline's own gate (eq. 2.13
  on the per-label components, the same reject rules), a gate from the true labels;
- ``overall_counts`` and ``labeled_gate_counts``: the same as numbers of tests, so that
  results can be pooled (a fraction of a few tests hides how few there were);
- ``robot_rmse_correct``, ``robot_rmse_unconditioned_correct`` and
  ``robot_rmse_labeled_correct``: ours, ours without conditioning and the labeled baseline
  on the tests ours recognised correctly only (``robot_tests_correct`` of them).

Timing is the run time's: the predicted trajectory is timed by the onset and duration
estimated with the chosen component's timing model
(:func:`kobo.services.skills.library.estimate_timing`), never by the true ones of the
test, and held at its end beyond it.

:func:`cross_validate` is the k-fold form (Table 2.1): stratified folds per label, every
demonstration tested once, counts and squared errors pooled over the folds.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from kobo.common.formats import Demonstration
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.decision import Decision
from kobo.services.skills.library import SkillLibrary
from kobo.services.skills.mixture import IncrementalMixture, pooled_statistics
from kobo.services.skills.normalize import Workspace

__all__ = [
    "component_labels",
    "cross_validate",
    "evaluate",
    "labeled_library",
    "observe_curve",
    "observe_prefix",
    "timed_response",
]

Array = npt.NDArray[np.float64]
Labeled = Sequence[tuple[str, Demonstration]]
_FIGURES = (
    "conditioned",
    "unconditioned",
    "labeled",
    "labeled_unconditioned",
    "conditioned_correct",
    "unconditioned_correct",
    "labeled_correct",
)


def observe_prefix(demo: Demonstration, fraction: float) -> tuple[Array, Array]:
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


def timed_response(d: Decision, times_s: npt.ArrayLike, prior: bool = False) -> Array | None:
    """The decision's robot trajectory at ``times_s`` ``(T,)`` (those of the observation's
    samples and after), timed by its estimated onset and duration (held at its start
    before and its end beyond); ``(T, Dr)``."""
    traj = d.robot_prior if prior else d.robot_trajectory
    if traj is None or d.trajectory_phase is None:
        return None
    t = np.asarray(times_s, dtype=np.float64)
    z = np.clip((t - t[0] - d.onset_s) / max(d.duration_s, 1e-6), 0.0, 1.0)
    return np.stack(
        [np.interp(z, d.trajectory_phase, traj[:, j]) for j in range(traj.shape[1])], axis=1
    )


def labeled_library(
    train: Labeled, config: LibraryConfig | None, workspaces: dict[str, Workspace]
) -> tuple[SkillLibrary, dict[str, int]]:
    """The labeled baseline: one ML Interaction ProMP per true label (see module doc)."""
    lib = SkillLibrary(config)
    for subject, ws in workspaces.items():
        lib.set_workspace(subject, ws)
    first = train[0][1]
    lib.human_columns = first.human_columns
    lib.robot_columns = first.robot_columns if first.robot is not None else ()
    n = lib.config.n_basis
    mix = IncrementalMixture(lib.config, lib.n_human * n, (lib.n_human + lib.n_robot) * n)
    ids: dict[str, int] = {}
    for i, label in enumerate(sorted({label for label, _ in train})):
        demos = [d for lab, d in train if lab == label]
        features = [lib.features(d) for d in demos]
        mean, scatter, count = pooled_statistics([f[0] for f in features])
        g_mean, g_scatter, _ = pooled_statistics([f[1] for f in features])
        durations = [float(d.times_s[-1] - d.times_s[0]) for d in demos]
        timing, t_scatter, _ = pooled_statistics([lib.timing_of(d) for d in demos])
        length = float(np.mean([lib.path_length_of(d) for d in demos]))
        mix.components.append(
            mix.make_component(
                i, mean, scatter, count, len(demos), [d.demo_id for d in demos],
                float(np.mean(durations)), timing, g_mean, g_scatter, t_scatter, length,
            )
        )  # fmt: skip
        ids[label] = i
    mix.next_id = len(ids)
    mix.demonstrations = len(train)
    lib.mixture = mix
    return lib, ids


@dataclass
class _Learned:
    library: SkillLibrary
    component_label: dict[int, str]
    labeled: SkillLibrary
    labeled_ids: dict[str, int]


@dataclass
class _Tally:
    counts: dict[str, Counter[str]] = field(default_factory=dict)
    labeled_gate: Counter[str] = field(default_factory=Counter)  # the labeled baseline's gate
    squared: dict[str, float] = field(default_factory=lambda: dict.fromkeys(_FIGURES, 0.0))
    n_rmse: int = 0
    n_rmse_correct: int = 0

    def add(self, other: _Tally) -> None:
        for label, c in other.counts.items():
            self.counts.setdefault(label, Counter()).update(c)
        self.labeled_gate.update(other.labeled_gate)
        for k, v in other.squared.items():
            self.squared[k] += v
        self.n_rmse += other.n_rmse
        self.n_rmse_correct += other.n_rmse_correct


def _learn(
    train: Labeled, config: LibraryConfig | None, seed: int, workspaces: dict[str, Workspace]
) -> _Learned:
    lib = SkillLibrary(config)
    for subject, ws in workspaces.items():
        lib.set_workspace(subject, ws)
    for i in np.random.default_rng(seed).permutation(len(train)):
        lib.learn(train[int(i)][1])
    labels_by_demo = {d.demo_id: label for label, d in train}
    labeled, ids = labeled_library(train, config, workspaces)
    return _Learned(lib, component_labels(lib, labels_by_demo), labeled, ids)


def _score(learned: _Learned, test: Labeled, observe: float) -> _Tally:
    tally = _Tally()
    lib = learned.library
    for label, demo in test:
        t, h = observe_prefix(demo, observe)
        complete = t.size == demo.times_s.size
        dec = lib.decide(t, h, demo.subject, complete=complete)
        if dec.state == "unknown" or dec.component_id not in learned.component_label:
            outcome = "unknown"
        else:
            outcome = "correct" if learned.component_label[dec.component_id] == label else "wrong"
        tally.counts.setdefault(label, Counter())[outcome] += 1
        gated = learned.labeled.decide(t, h, demo.subject, complete=complete)
        if gated.state == "unknown":
            tally.labeled_gate["unknown"] += 1
        else:
            right = learned.labeled_ids.get(label) == gated.component_id
            tally.labeled_gate["correct" if right else "wrong"] += 1
        if outcome == "unknown" or demo.robot is None or label not in learned.labeled_ids:
            continue
        base = learned.labeled.decide(
            t, h, demo.subject, component_id=learned.labeled_ids[label], complete=complete
        )
        predictions = {
            "conditioned": timed_response(dec, demo.times_s),
            "unconditioned": timed_response(dec, demo.times_s, prior=True),
            "labeled": timed_response(base, demo.times_s),
            "labeled_unconditioned": timed_response(base, demo.times_s, prior=True),
        }
        if any(p is None for p in predictions.values()):
            continue
        mse: dict[str, float] = {}
        for key, pred in predictions.items():
            assert pred is not None
            mse[key] = float(np.mean((pred - demo.robot) ** 2))
            tally.squared[key] += mse[key]
        tally.n_rmse += 1
        if outcome == "correct":
            tally.squared["conditioned_correct"] += mse["conditioned"]
            tally.squared["unconditioned_correct"] += mse["unconditioned"]
            tally.squared["labeled_correct"] += mse["labeled"]
            tally.n_rmse_correct += 1
    return tally


def _result(tally: _Tally) -> dict[str, Any]:
    def fractions(c: Counter[str]) -> dict[str, float]:
        total = sum(c.values())
        return {k: (c[k] / total if total else 0.0) for k in ("correct", "wrong", "unknown")}

    def counts(c: Counter[str]) -> dict[str, int]:
        return {k: c[k] for k in ("correct", "wrong", "unknown")}

    overall: Counter[str] = Counter()
    for c in tally.counts.values():
        overall.update(c)

    def rmse(key: str, n: int = tally.n_rmse) -> float | None:
        return math.sqrt(tally.squared[key] / n) if n else None

    return {
        "per_label": {label: fractions(c) for label, c in sorted(tally.counts.items())},
        "overall": fractions(overall),
        "overall_counts": counts(overall),
        "robot_rmse": rmse("conditioned"),
        "robot_rmse_unconditioned": rmse("unconditioned"),
        "robot_rmse_labeled": rmse("labeled"),
        "robot_rmse_labeled_unconditioned": rmse("labeled_unconditioned"),
        "robot_tests": tally.n_rmse,
        "labeled_gate": fractions(tally.labeled_gate),
        "labeled_gate_counts": counts(tally.labeled_gate),
        "robot_rmse_correct": rmse("conditioned_correct", tally.n_rmse_correct),
        "robot_rmse_unconditioned_correct": rmse("unconditioned_correct", tally.n_rmse_correct),
        "robot_rmse_labeled_correct": rmse("labeled_correct", tally.n_rmse_correct),
        "robot_tests_correct": tally.n_rmse_correct,
    }


def _check_observe(observe: float) -> None:
    if not 0.0 < observe <= 1.0:
        raise ValueError("observe must be in (0, 1]")


def evaluate(
    train: Labeled,
    test: Labeled,
    config: LibraryConfig | None = None,
    *,
    observe: float = 1.0,
    seed: int = 0,
    workspaces: dict[str, Workspace] | None = None,
) -> dict[str, Any]:
    """Learn ``train`` in an order shuffled by ``seed``, evaluate on ``test`` (see module doc)."""
    _check_observe(observe)
    learned = _learn(train, config, seed, workspaces or {})
    out = _result(_score(learned, test, observe))
    out.update(
        components=learned.library.components,
        train_demonstrations=len(train),
        test_demonstrations=len(test),
        observe=observe,
        seed=seed,
    )
    return out


def stratified_folds(demos: Labeled, folds: int, seed: int) -> list[list[int]]:
    """Indices of ``folds`` test folds, each label spread evenly over them."""
    if folds < 2:
        raise ValueError("folds must be >= 2")
    rng = np.random.default_rng(seed)
    out: list[list[int]] = [[] for _ in range(folds)]
    by_label: dict[str, list[int]] = {}
    for i, (label, _) in enumerate(demos):
        by_label.setdefault(label, []).append(i)
    for label in sorted(by_label):
        idx = by_label[label]
        if len(idx) < folds:
            raise ValueError(
                f"label {label!r} has {len(idx)} demonstrations, fewer than {folds} folds"
            )
        for j, i in enumerate(rng.permutation(idx)):
            out[j % folds].append(int(i))
    return out


def cross_validate(
    demos: Labeled,
    folds: int,
    config: LibraryConfig | None = None,
    *,
    observe: float = 1.0,
    seed: int = 0,
    workspaces: dict[str, Workspace] | None = None,
) -> dict[str, Any]:
    """K-fold form of :func:`evaluate` (Table 2.1): every demonstration is tested once."""
    _check_observe(observe)
    total = _Tally()
    components = []
    for k, test_idx in enumerate(stratified_folds(demos, folds, seed)):
        chosen = set(test_idx)
        train = [d for i, d in enumerate(demos) if i not in chosen]
        test = [demos[i] for i in test_idx]
        learned = _learn(train, config, seed + k, workspaces or {})
        components.append(learned.library.components)
        total.add(_score(learned, test, observe))
    out = _result(total)
    out.update(
        components=float(np.mean(components)),
        folds=folds,
        train_demonstrations=len(demos) - len(demos) // folds,
        test_demonstrations=len(demos),
        observe=observe,
        seed=seed,
    )
    return out


def observe_curve(
    train: Labeled,
    test: Labeled,
    fractions: Sequence[float],
    config: LibraryConfig | None = None,
    *,
    seed: int = 0,
    workspaces: dict[str, Workspace] | None = None,
) -> list[dict[str, Any]]:
    """:func:`evaluate` at each observed fraction, learning once."""
    for f in fractions:
        _check_observe(f)
    learned = _learn(train, config, seed, workspaces or {})
    return [{"observe": f, **_result(_score(learned, test, f))} for f in fractions]
