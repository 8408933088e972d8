"""Learning curves and episodes-to-threshold of thesis fig. 4.3 and 4.10 (R6-R9).

One experiment trains ``N`` seeds in lockstep (one :class:`MintBatch` of ``N`` learners) for
``E`` episodes with a simulated human (:mod:`.oracles`); after every episode the policy of
each seed is evaluated over ``R`` runs (fresh initial states, no human) with both policies,
the shared control of Alg. 5 with epsilon = 0 (``"shared"``) and greedy Q alone (``"q"``),
which gives ``evaluations[policy]: (N, E)``; ``rewards`` is the one chosen by
``eval_policy``.

Random streams: training, each evaluation and the people's colour rules draw from separate
generators spawned from the seed, so the number of evaluation runs or the policy evaluated
never changes what is trained. The curve is the mean and std over seeds;
episodes-to-threshold is the first episode whose evaluation reaches
``threshold_fraction * max_reward`` (80 % kitchen, 100 % sorting), and its median /
quartiles are taken over the seeds that reach it (the thesis excludes the others; we count
them as ``never``).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TypedDict

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from kobo.services.learner.choices import TaskParams, params_for
from kobo.services.learner.mintrl import NO_INPUT, Confidence, MintBatch, MintConfig
from kobo.services.learner.mintrl.core import combined_reward
from kobo.services.learner.oracles import Oracle, OracleSpec
from kobo.services.learner.subgoals import subgoal_masks
from kobo.services.learner.tasks import ONGOING, TabularTask, make_task

__all__ = [
    "Experiment",
    "ExperimentResult",
    "ThresholdSummary",
    "evaluate",
    "run_experiment",
    "train_episode",
]

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
POLICIES = ("shared", "q")  # the evaluations every experiment reports


class ThresholdSummary(TypedDict):
    """Episodes to threshold over seeds (see :meth:`ExperimentResult.summary`)."""

    median: float | None
    q25: float | None
    q75: float | None
    never: int
    median_all: float | None


@dataclass(frozen=True, slots=True)
class Experiment:
    task: str
    oracles: tuple[OracleSpec, ...] = ()
    confidence: Confidence = Confidence.OFF
    runs: int = 50  # seeds N
    episodes: int = 400  # E
    seed: int = 0
    eval_policy: str = "shared"  # "shared" (Alg. 5, epsilon = 0) or "q" (greedy Q)
    # subgoal rewards the person defines (eq. 4.3-4.4), by state variables; replace the
    # task's own (the ``subgoals`` oracle) when given
    subgoals: tuple[tuple[tuple[str, str], ...], ...] = ()

    def __post_init__(self) -> None:
        params_for(self.task)  # validates the name
        if self.runs < 1 or self.episodes < 1:
            raise ValueError("runs and episodes must be at least 1")
        if self.eval_policy not in POLICIES:
            raise ValueError(f"eval_policy {self.eval_policy!r} must be 'shared' or 'q'")


@dataclass(frozen=True)
class ExperimentResult:
    experiment: Experiment
    params: TaskParams
    rewards: FloatArray  # (N, E) evaluation reward after each episode
    confidence: FloatArray  # (N, E) mean beta over visited states after each episode
    threshold: float
    seconds: float
    # every policy evaluated: "shared" and "q" -> (N, E); rewards is evaluations[eval_policy]
    evaluations: Mapping[str, FloatArray] = field(default_factory=dict)
    episodes_to_threshold: IntArray = field(init=False)  # (N,) -1 = never

    def __post_init__(self) -> None:
        object.__setattr__(self, "episodes_to_threshold", self._first(self.rewards))

    def _first(self, rewards: FloatArray) -> IntArray:
        reached = rewards >= self.threshold - 1e-9
        first = np.where(reached.any(axis=1), reached.argmax(axis=1) + 1, -1)
        return first.astype(np.int64)

    def summary(self, policy: str | None = None) -> ThresholdSummary:
        """Median and quartiles over the seeds that reach the threshold, ``never`` the rest,
        and ``median_all`` with ``never`` counted as infinitely late (None if most never do).

        ``policy`` picks another evaluation than the chosen one ("shared" or "q")."""
        rewards = self.rewards if policy is None else self.evaluations[policy]
        first = self.episodes_to_threshold if policy is None else self._first(rewards)
        n = int(rewards.shape[0])
        hit = first[first > 0]
        late = np.where(first > 0, first, np.inf)
        median_all = float(np.median(late))
        out: ThresholdSummary = {
            "median": None,
            "q25": None,
            "q75": None,
            "never": n - int(hit.size),
            "median_all": median_all if np.isfinite(median_all) else None,
        }
        if hit.size:
            q25, median, q75 = np.percentile(hit, [25, 50, 75])
            out["median"], out["q25"], out["q75"] = float(median), float(q25), float(q75)
        return out

    def to_json(self) -> dict[str, object]:
        e = self.experiment
        return {
            "settings": {
                "task": e.task,
                "oracles": [str(o) for o in e.oracles] or ["none"],
                "confidence": str(e.confidence),
                "runs": e.runs,
                "episodes": e.episodes,
                "seed": e.seed,
                "eval_policy": e.eval_policy,
                "eval_runs": self.params.eval_runs,
                "gamma": self.params.gamma,
                "max_steps": self.params.max_steps,
                "eta": self.params.eta,
                "delta_beta": self.params.delta_beta,
                "i_min": self.params.i_min,
                "threshold": self.threshold,
                "subgoals": [dict(g) for g in e.subgoals],
            },
            "episodes_to_threshold": self.summary(),
            "curve": [round(float(x), 4) for x in self.rewards.mean(axis=0)],
            "curve_std": [round(float(x), 4) for x in self.rewards.std(axis=0)],
            # both evaluations side by side: the shared control of Alg. 5 and greedy Q
            "evaluations": {
                policy: {
                    "episodes_to_threshold": self.summary(policy),
                    "curve": [round(float(x), 4) for x in rewards.mean(axis=0)],
                    "curve_std": [round(float(x), 4) for x in rewards.std(axis=0)],
                }
                for policy, rewards in self.evaluations.items()
            },
            "seconds": round(self.seconds, 3),
        }


def _start(task: TabularTask, n: int, rng: np.random.Generator) -> tuple[IntArray, IntArray]:
    """Initial states and hidden contexts of ``n`` episodes."""
    s = task.initial_states[rng.integers(len(task.initial_states), size=n)]
    c = rng.choice(len(task.context_probs), size=n, p=task.context_probs)
    return s.astype(np.int64), c.astype(np.int64)


def train_episode(
    learner: MintBatch,
    task: TabularTask,
    oracle: Oracle,
    params: TaskParams,
    rule: IntArray,
    rng: np.random.Generator,
    subgoals: BoolArray | None = None,
) -> FloatArray:
    """One training episode of every learner (Alg. 2); returns the MDP rewards ``(N,)``.

    ``rule: (N,)`` is each simulated person's colour rule (see :mod:`.tasks.sorting`);
    ``subgoals: (I, S)`` the person's subgoal definitions (default: the task's, when the
    oracle defines subgoals).
    """
    n = learner.n
    s, ctx = _start(task, n, rng)
    hypothesis = rule ^ rng.integers(2, size=n) if task.hypothesis_advice.shape[0] else rule
    steps = np.zeros(n, dtype=np.int64)
    total = np.zeros(n)
    active = np.ones(n, dtype=bool)
    eta = params.eta if oracle.subgoals or subgoals is not None else 0.0
    masks = subgoals if subgoals is not None else task.subgoal_states
    while active.any():
        idx = np.flatnonzero(active)
        si = s[idx]
        learner.visit(idx, si)
        a_pi, _ = learner.select(idx, si, rng)
        hyp = hypothesis[idx]
        a_h = oracle.advice(si, a_pi, hyp, rng) if oracle.specs else np.full_like(si, NO_INPUT)
        accepts = oracle.accepts(len(idx), rng)
        a, executed, _ = learner.resolve(idx, si, a_pi, a_h, accepts, rng)
        c = ctx[idx]
        s2 = np.where(executed, task.next_state[c, si, a], si)
        r_mdp = np.where(executed, task.reward[c, si, a], 0.0)
        end = executed & (task.outcome[c, si, a] != ONGOING)
        f_h = oracle.feedback(si, a, hyp, rng) if oracle.specs else np.zeros_like(si)
        ex = np.flatnonzero(executed)
        if ex.size:
            r = combined_reward(r_mdp[ex], masks, si[ex], s2[ex], eta)
            learner.update_q(idx[ex], si[ex], a[ex], r, s2[ex], end[ex])
        learner.update_advice(idx, si, a_pi, a_h, a, np.where(executed, f_h, 0), executed)
        total[idx] += r_mdp
        # Alg. 2 lines 29-32: the next state is the person's s_h where they modified it
        s[idx] = oracle.modify(si, a, s2, executed, end, rng)
        steps[idx] += 1
        active[idx] = ~end & (steps[idx] < params.max_steps)
    learner.end_episode(np.arange(n))
    return total


def evaluate(
    learner: MintBatch,
    task: TabularTask,
    params: TaskParams,
    rng: np.random.Generator,
    policy: str = "shared",
) -> FloatArray:
    """Mean MDP reward of each learner's policy over ``params.eval_runs`` runs; ``(N,)``.

    Read-only on the learner. ``policy="q"`` ignores the advice module.
    """
    runs = params.eval_runs
    owner = np.repeat(np.arange(learner.n), runs)
    m = owner.size
    s, ctx = _start(task, m, rng)
    total = np.zeros(m)
    active = np.ones(m, dtype=bool)
    for _ in range(params.max_steps):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        si = s[idx]
        a, _ = learner.select(owner[idx], si, rng, explore=False, use_advice=policy != "q")
        c = ctx[idx]
        total[idx] += task.reward[c, si, a]
        s[idx] = task.next_state[c, si, a]
        active[idx] = task.outcome[c, si, a] == ONGOING
    return np.asarray(total.reshape(learner.n, runs).mean(axis=1), dtype=np.float64)


def run_experiment(
    experiment: Experiment,
    progress: Callable[[int, int, float], None] | None = None,
) -> ExperimentResult:
    """Train and evaluate ``experiment.runs`` seeds; ``progress(episode, E, mean reward)``."""
    params = params_for(experiment.task)
    task = make_task(experiment.task)
    oracle = Oracle(list(experiment.oracles), task)
    config = MintConfig(
        gamma=params.gamma,
        confidence=experiment.confidence,
        delta_beta=params.delta_beta,
        i_min=params.i_min,
    )
    masks = (
        subgoal_masks(task, [dict(g) for g in experiment.subgoals]) if experiment.subgoals else None
    )
    # Separate streams: what is evaluated (and how often) never changes what is trained.
    train_rng, people_rng, *eval_rngs = np.random.default_rng(experiment.seed).spawn(4)
    n, E = experiment.runs, experiment.episodes
    learner = MintBatch(n, task.available, config)
    rule = people_rng.integers(2, size=n)
    evaluations = {policy: np.zeros((n, E)) for policy in POLICIES}
    confidence = np.zeros((n, E))
    start = time.perf_counter()
    chosen = evaluations[experiment.eval_policy]
    with threadpool_limits(1):
        for e in range(E):
            train_episode(learner, task, oracle, params, rule, train_rng, masks)
            for (policy, rewards), rng in zip(evaluations.items(), eval_rngs, strict=True):
                rewards[:, e] = evaluate(learner, task, params, rng, policy)
            confidence[:, e] = _mean_confidence(learner)
            if progress is not None:
                progress(e + 1, E, float(chosen[:, e].mean()))
    return ExperimentResult(
        experiment=experiment,
        params=params,
        rewards=chosen,
        confidence=confidence,
        threshold=params.threshold_fraction * task.max_reward,
        seconds=time.perf_counter() - start,
        evaluations=evaluations,
    )


def _mean_confidence(learner: MintBatch) -> FloatArray:
    """beta per learner, averaged over the states it has visited (per-state mode)."""
    n, S = learner.visits.shape
    idx = np.repeat(np.arange(n), S)
    s = np.tile(np.arange(S), n)
    beta = learner.confidence(idx, s).reshape(n, S)
    seen = learner.visits > 0
    return np.asarray(
        np.where(
            seen.any(axis=1), (beta * seen).sum(axis=1) / np.maximum(seen.sum(axis=1), 1), 0.0
        ),
        dtype=np.float64,
    )
