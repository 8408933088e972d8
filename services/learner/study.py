"""Simulated user studies, per subject (thesis fig. 4.6 and 4.11).

The thesis' subjects taught the robot for 10 (kitchen) or 20 (sorting) episodes in Mode A
(reject or suggest an action within 10 s) or Mode B (reject within 5 s, then feedback within
10 s); after each episode the policy taught so far was evaluated over 50 runs, one curve per
subject. Here each subject is a simulated teacher with

- ``engagement``: probability of giving input at all in a window (subject 6 of fig. 4.7
  mostly let the robot decide),
- ``reliability``: probability that an input is what the person knows to be right;
  otherwise it is a slip (a random action, flipped feedback) -- or, in sorting, where the
  box is hidden from people (section 4.3.2), their colour hypothesis instead of "I don't
  know",
- ``response_s``: median response time (log-normal, sigma ``RESPONSE_SIGMA``); an answer
  later than the window counts as no input (eq. 4.1 ``a_h = empty``, eq. 4.2 ``f_h = 0``),
- ``accept``: probability of accepting the robot's counter-suggestion (fig. 4.13 b).

Disasters are rejected when the subject answers in time (what any person sees coming).
One :class:`MintBatch` holds one learner per subject; ``rewards: (P, E)`` and
``confidence: (P, E)`` per subject and episode. Subjects are drawn by :func:`draw_subjects`
from the seed; training, subjects and evaluation use separate random streams.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from kobo.services.learner.choices import params_for
from kobo.services.learner.evaluation import _mean_confidence, _start, evaluate
from kobo.services.learner.mintrl import NO_INPUT, REJECT, Confidence, MintBatch, MintConfig
from kobo.services.learner.mintrl.core import combined_reward, random_true
from kobo.services.learner.tasks import ONGOING, TabularTask, make_task
from kobo.services.learner.tasks.base import NONE

__all__ = ["SimulatedSubject", "StudyResult", "draw_subjects", "plot_study", "run_study"]

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Mode = Literal["A", "B"]
WINDOWS_S = {"A": (10.0, 0.0), "B": (5.0, 10.0)}  # (advice, feedback) windows, fig. 4.5
RESPONSE_SIGMA = 0.5
STUDY_EPISODES = {"kitchen": 10, "sorting": 20}  # thesis: per mode and subject
STUDY_EVAL_RUNS = 50  # thesis: 50 evaluation runs per episode and subject


@dataclass(frozen=True, slots=True)
class SimulatedSubject:
    name: str
    mode: Mode
    engagement: float
    reliability: float
    response_s: float
    accept: float = 1.0


def draw_subjects(n: int, mode: Mode, rng: np.random.Generator) -> list[SimulatedSubject]:
    """``n`` subjects of ``mode`` with spread-out engagement, reliability and speed.

    Ranges (ours; the thesis reports behaviour, not these numbers): engagement 0.5-1,
    reliability 0.8-1, median response 1-6 s, acceptance 0.4-1 (fig. 4.13 b: 40 % of the
    subjects accepted every suggestion).
    """
    return [
        SimulatedSubject(
            name=f"subject{i + 1}",
            mode=mode,
            engagement=float(rng.uniform(0.5, 1.0)),
            reliability=float(rng.uniform(0.8, 1.0)),
            response_s=float(rng.uniform(1.0, 6.0)),
            accept=float(rng.uniform(0.4, 1.0)),
        )
        for i in range(n)
    ]


@dataclass(frozen=True)
class StudyResult:
    task: str
    subjects: tuple[SimulatedSubject, ...]
    rewards: FloatArray  # (P, E) evaluation reward after each episode
    confidence: FloatArray  # (P, E) mean beta over visited states
    inputs: IntArray  # (P,) inputs given in time
    late: IntArray  # (P,) answers that came after the window closed
    max_reward: float

    def to_json(self) -> dict[str, object]:
        return {
            "task": self.task,
            "subjects": [
                {
                    "name": s.name,
                    "mode": s.mode,
                    "engagement": round(s.engagement, 3),
                    "reliability": round(s.reliability, 3),
                    "response_s": round(s.response_s, 2),
                    "accept": round(s.accept, 3),
                    "inputs": int(self.inputs[i]),
                    "late": int(self.late[i]),
                    "curve": [round(float(x), 3) for x in self.rewards[i]],
                    "confidence": [round(float(x), 3) for x in self.confidence[i]],
                    "final_reward": round(float(self.rewards[i, -1]), 3),
                }
                for i, s in enumerate(self.subjects)
            ],
        }


class _Teachers:
    """The subjects' inputs, vectorised over the acting rows ``idx``."""

    def __init__(self, subjects: list[SimulatedSubject], task: TabularTask) -> None:
        self.task = task
        self.mode_b = np.asarray([s.mode == "B" for s in subjects])
        self.engagement = np.asarray([s.engagement for s in subjects])
        self.reliability = np.asarray([s.reliability for s in subjects])
        self.response = np.asarray([s.response_s for s in subjects])
        self.accept = np.asarray([s.accept for s in subjects])
        self.hidden = task.hypothesis_advice.shape[0] > 0
        n = len(subjects)
        self.inputs = np.zeros(n, dtype=np.int64)
        self.late = np.zeros(n, dtype=np.int64)

    def _answers(
        self, idx: IntArray, window_s: float | FloatArray, rng: np.random.Generator
    ) -> BoolArray:
        """Which subjects answer, in time for a window of ``window_s`` (scalar or ``(m,)``)."""
        engaged = rng.random(idx.size) < self.engagement[idx]
        time_s = self.response[idx] * np.exp(RESPONSE_SIGMA * rng.standard_normal(idx.size))
        in_time = time_s <= window_s
        np.add.at(self.late, idx[engaged & ~in_time], 1)
        return np.asarray(engaged & in_time)

    def advice(
        self, idx: IntArray, s: IntArray, a_pi: IntArray, hyp: IntArray, rng: np.random.Generator
    ) -> IntArray:
        task, rows = self.task, np.arange(idx.size)
        window = np.where(self.mode_b[idx], WINDOWS_S["B"][0], WINDOWS_S["A"][0])
        answers = self._answers(idx, window, rng)
        a_h = np.full(idx.size, NO_INPUT, dtype=np.int64)
        a_h = np.where(answers & task.disaster[s, a_pi], REJECT, a_h)
        suggest = answers & (a_h == NO_INPUT) & ~self.mode_b[idx]
        right = rng.random(idx.size) < self.reliability[idx]
        slip = random_true(task.available[s], rng)
        if self.hidden:
            known = task.structure_advice[s]
            said = task.hypothesis_advice[hyp, s]
            good = np.where(known != NONE, known, NO_INPUT)  # the box: "I don't know"
            bad = np.where(known != NONE, slip, said)
        else:
            optimal = task.optimal[s]
            good = np.where(optimal[rows, a_pi], a_pi, random_true(optimal, rng))
            bad = slip
        a_h = np.where(suggest, np.where(right, good, bad), a_h)
        np.add.at(self.inputs, idx[a_h != NO_INPUT], 1)
        return a_h

    def feedback(
        self, idx: IntArray, s: IntArray, a: IntArray, hyp: IntArray, rng: np.random.Generator
    ) -> IntArray:
        task = self.task
        answers = self._answers(idx, WINDOWS_S["B"][1], rng) & self.mode_b[idx]
        right = rng.random(idx.size) < self.reliability[idx]
        if self.hidden:
            known = task.structure_advice[s]
            said = task.hypothesis_advice[hyp, s]
            true = np.where(known != NONE, np.where(known == a, 1, -1), 0)
            wrong = np.where(known != NONE, -true, np.where(said == a, 1, -1))
        else:
            true = np.where(task.optimal[s, a], 1, -1)
            wrong = -true
        f = np.where(answers, np.where(right, true, wrong), 0)
        np.add.at(self.inputs, idx[answers & (f != 0)], 1)
        return np.asarray(f, dtype=np.int64)


def run_study(
    task_name: str,
    subjects: list[SimulatedSubject],
    episodes: int | None = None,
    seed: int = 0,
    confidence: Confidence = Confidence.OFF,
    eval_runs: int = STUDY_EVAL_RUNS,
) -> StudyResult:
    """Every subject teaches its own robot for ``episodes``; evaluated after each."""
    if not subjects:
        raise ValueError("a study needs at least one subject")
    params = params_for(task_name)
    task = make_task(task_name)
    E = episodes or STUDY_EPISODES[task_name]
    config = MintConfig(
        gamma=params.gamma,
        confidence=confidence,
        delta_beta=params.delta_beta,
        i_min=params.i_min,
    )
    n = len(subjects)
    learner = MintBatch(n, task.available, config)
    teachers = _Teachers(subjects, task)
    train_rng, people_rng, eval_rng = np.random.default_rng(seed).spawn(3)
    rule = people_rng.integers(2, size=n)
    eval_params = replace(params, eval_runs=eval_runs)
    rewards = np.zeros((n, E))
    beta = np.zeros((n, E))
    with threadpool_limits(1):
        for e in range(E):
            _train(learner, task, teachers, params.max_steps, rule, train_rng)
            rewards[:, e] = evaluate(learner, task, eval_params, eval_rng, "shared")
            beta[:, e] = _mean_confidence(learner)
    return StudyResult(
        task_name, tuple(subjects), rewards, beta, teachers.inputs, teachers.late, task.max_reward
    )


def _train(
    learner: MintBatch,
    task: TabularTask,
    teachers: _Teachers,
    max_steps: int,
    rule: IntArray,
    rng: np.random.Generator,
) -> None:
    """One episode of Alg. 2 for every subject's robot (as ``evaluation.train_episode``)."""
    n = learner.n
    s, ctx = _start(task, n, rng)
    hypothesis = rule ^ rng.integers(2, size=n) if teachers.hidden else rule
    steps = np.zeros(n, dtype=np.int64)
    active = np.ones(n, dtype=bool)
    while active.any():
        idx = np.flatnonzero(active)
        si = s[idx]
        learner.visit(idx, si)
        a_pi, _ = learner.select(idx, si, rng)
        hyp = hypothesis[idx]
        a_h = teachers.advice(idx, si, a_pi, hyp, rng)
        accepts = rng.random(idx.size) < teachers.accept[idx]
        a, executed, _ = learner.resolve(idx, si, a_pi, a_h, accepts, rng)
        c = ctx[idx]
        s2 = np.where(executed, task.next_state[c, si, a], si)
        r_mdp = np.where(executed, task.reward[c, si, a], 0.0)
        end = executed & (task.outcome[c, si, a] != ONGOING)
        f_h = teachers.feedback(idx, si, a, hyp, rng)
        ex = np.flatnonzero(executed)
        if ex.size:
            r = combined_reward(r_mdp[ex], task.subgoal_states, si[ex], s2[ex], 0.0)
            learner.update_q(idx[ex], si[ex], a[ex], r, s2[ex], end[ex])
        learner.update_advice(idx, si, a_pi, a_h, a, np.where(executed, f_h, 0), executed)
        s[idx] = s2
        steps[idx] += 1
        active[idx] = ~end & (steps[idx] < max_steps)
    learner.end_episode(np.arange(n))


def plot_study(results: list[tuple[str, StudyResult]], path: str) -> str:
    """One panel per (title, result): a curve per subject, and beta below (fig. 4.6 / 4.11)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(
        2, len(results), figsize=(5.0 * len(results), 5.6), squeeze=False, sharex="col"
    )
    for col, (title, result) in enumerate(results):
        x = np.arange(1, result.rewards.shape[1] + 1)
        for i, subject in enumerate(result.subjects):
            label = (
                f"{subject.name} (eng {subject.engagement:.1f}, rel {subject.reliability:.1f}, "
                f"{subject.response_s:.0f} s)"
            )
            axes[0, col].plot(x, result.rewards[i], linewidth=1.0, label=label)
            axes[1, col].plot(x, result.confidence[i], linewidth=1.0)
        axes[0, col].axhline(result.max_reward, color="grey", linestyle=":", linewidth=0.8)
        axes[0, col].set_title(title)
        axes[0, col].set_ylabel("average reward (50 runs)")
        axes[1, col].set_ylabel("self-confidence")
        axes[1, col].set_xlabel("episode")
        axes[0, col].legend(fontsize=5, loc="lower right", ncol=2)
    fig.tight_layout()
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return str(target)
