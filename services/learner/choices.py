"""Every choice chapter 4 of the thesis leaves open, in one place, with the reason.

The thesis fixes the tasks' states, actions and rewards (section 4.3), eta = 10 for the
kitchen subgoals, delta_beta = 0.2 and I_min = 7 for the sorting self-confidence, the
maximum of 30 steps per kitchen episode, 20 evaluation runs per episode and 50 (kitchen) /
100 (sorting) seeds. Everything else is chosen here:

- ``gamma`` (discount of eq. 4.8): not given. 0.9 for both tasks: the optimal kitchen
  sequence is at most 9 actions long, so gamma**9 * 100 = 39 still dominates every
  non-terminal reward, and shorter solutions are preferred (the thesis' fig. 4.4 shows a
  shortest sequence). With it the kitchen without input reaches 80 % after a median of
  102-108 episodes over seeds 0-2 (thesis: 111), sorting 100 % after 14-15 (thesis: 16.5);
  see ``benchmarks/rl_tasks.py``.
- ``max_steps`` for sorting: not given; 30 like the kitchen (an optimal sort takes 4).
- Availability: a GO-TO action is unavailable where the arm already is (it would be a
  no-op that only burns a step); kitchen PUT-DOWN is available when holding an object at
  the shelf or the bowl (the object positions have no AT-HOME value); sorting has the sixth
  action GO-TO-HOME (the thesis counts 6 actions but names 5; the start position D of
  fig. 4.2 (b) is the only missing place).
- Kitchen POUR leaves the bottle in the hand (fig. 4.4: POUR is followed by GO-TO-SHELF,
  PUT-DOWN); pouring an ingredient already in the bowl changes nothing.
- Subgoal rewards (eq. 4.3) are paid on *entering* a subgoal state (``s`` does not match,
  ``s'`` does): the thesis rewards the bowl state "changing" to contain part of the desired
  ingredients; paying in every step spent there would reward idling.
- A rejection (a_h = -1, eq. 4.1) executes nothing but consumes the step: "the robot in
  the next step might propose another action" (section 4.2.1). v(s) counts proposals
  (Alg. 2 line 5 runs once per loop iteration).
- Alg. 2 line 21 prints ``a = a_pi`` where the robot does *not* question a non-optimal
  suggestion. Section 4.2.5 says that with beta = 0 the robot "will follow all suggestions
  given by the human", so line 21 is read as ``a = a_h``.
- When the human accepts the robot's counter-suggestion (Alg. 2 line 17), the robot does an
  action that is optimal under Q: a_pi if it is, else a random argmax of Q(s, .) (the
  message of section 4.3.2 offers "ACTIONS-ACCORDING-TO-Q-FUNCTION").
- "Optimal according to Q" (Alg. 2 line 12) is membership of argmax over the available
  actions; with all Q equal every action is optimal, so an untrained robot never questions.
- Evaluation (fig. 4.3, 4.10): the policy of Alg. 5 with epsilon = 0 (advice module with
  probability 1 - beta, else greedy Q, random tie-breaking), run from fresh initial states,
  20 runs per episode. ``eval_policy="q"`` evaluates greedy Q alone.
- Simulated feedback is +1 for an optimal action and -1 otherwise; simulated advice is a
  uniformly random optimal action; disasters are actions that end the episode in failure
  whatever the hidden state (what a person can see coming).
- State-dependent self-confidence (thesis future work, section 4.4): beta(s) = min(1, k(s)/K)
  with k(s) the number of consecutive Q-updates in s that left argmax Q(s, .) unchanged,
  K = 5, and 0 until two actions of s have been tried (see
  :class:`kobo.services.learner.mintrl.MintConfig`). K = 5 was picked from K in {3, 5, 10} on
  sorting with wrong box advice (``benchmarks/rl_tasks.py``).
- Episodes-to-threshold is the first episode whose evaluation reaches the threshold; its
  median is over the seeds that reach it (the thesis excludes the others) and the seeds that
  never do are reported as ``never``.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["KITCHEN", "SORTING", "TaskParams", "params_for"]


@dataclass(frozen=True, slots=True)
class TaskParams:
    """Hyper-parameters of one task; comments give their source."""

    gamma: float  # discount of eq. 4.8 (our choice, see module docstring)
    max_steps: int  # steps per episode (thesis: 30 for the kitchen)
    eta: float  # subgoal scale of eq. 4.6 (thesis: 10 for the kitchen)
    delta_beta: float  # Alg. 6 increment (thesis: 0.2, sorting)
    i_min: int  # Alg. 6 initial training episodes (thesis: 7, sorting)
    eval_runs: int  # evaluation runs per episode (thesis: 20)
    threshold_fraction: float  # of the maximum reward (thesis: 0.8 kitchen, 1.0 sorting)
    default_runs: int  # seeds per experiment (thesis: 50 kitchen, 100 sorting)
    default_episodes: int  # episodes per run in the benchmark (ours)


KITCHEN = TaskParams(
    gamma=0.9,
    max_steps=30,
    eta=10.0,
    delta_beta=0.2,
    i_min=7,
    eval_runs=20,
    threshold_fraction=0.8,
    default_runs=50,
    default_episodes=400,
)

SORTING = TaskParams(
    gamma=0.9,
    max_steps=30,
    eta=10.0,
    delta_beta=0.2,
    i_min=7,
    eval_runs=20,
    threshold_fraction=1.0,
    default_runs=100,
    default_episodes=80,
)


def params_for(task: str) -> TaskParams:
    """The parameters of ``"kitchen"`` or ``"sorting"``; ValueError for anything else."""
    if task == "kitchen":
        return KITCHEN
    if task == "sorting":
        return SORTING
    raise ValueError(f"unknown task {task!r} (expected 'kitchen' or 'sorting')")
