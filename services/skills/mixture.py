"""Incremental open-ended mixture of Interaction ProMPs (thesis Algorithm 1, eq. 2.5-2.12).

Notation: ``P = Dh N`` human-weight dims, ``Q = (Dh + Dr) N`` stacked dims. Component ``k``
keeps the sufficient statistics of the demonstrations it absorbed, weighted by their
responsibilities :math:`\\lambda_{kn}`:

- the support :math:`s_k = \\sum_n \\lambda_{kn}` (eq. 2.6) and the age :math:`v_k`;
- the mean :math:`\\mu_k = \\sum_n \\lambda_{kn} \\bar w_n / s_k` ``(Q,)`` (eq. 2.7-2.8);
- the scatter :math:`M_k = \\sum_n \\lambda_{kn} (\\bar w_n - \\mu_k)(\\bar w_n - \\mu_k)^T`
  ``(Q, Q)`` (kept exactly by the weighted Welford update below).

The expert covariance is the posterior-mean estimate under a conjugate prior centred on
:math:`\\Sigma_{init}` with :math:`\\nu_0` pseudo-demonstrations (``prior_weight``):

.. math:: \\Sigma_k = \\frac{\\nu_0 \\Sigma_{init} + M_k}{\\nu_0 + s_k - 1} + \\mathrm{diag}(f)

so a new component (:math:`s_k = 1`, :math:`M_k = 0`, eq. 2.9) has exactly
:math:`\\Sigma_{init}`, and the prior's share :math:`\\nu_0 / (\\nu_0 + s_k - 1)` falls as
demonstrations arrive: with 8 demonstrations and :math:`\\nu_0 = 1` the human-robot
cross-covariance is 7/8 of the empirical one, where the prior (diagonal, so no coupling)
kept it near zero before. ``f`` is a small variance floor that keeps the factorisation
definite.

The gating component has statistics of its own, as in the thesis (eq. 2.7 for
:math:`C^g_k`, eq. 2.8 for :math:`C^e_k`, each with its own initialisation): the mean
:math:`\\mu^g_k` ``(P,)`` and scatter :math:`M^g_k` ``(P, P)`` of the gate weights
:math:`w^g_n`, updated with the same responsibilities and the same rule,
:math:`\\Sigma^g_k = (\\nu_0\\Sigma^g_{init} + M^g_k)/(\\nu_0 + s_k - 1) + \\mathrm{diag}(f_h)`.
The library passes the start-relative human weights (eq. 2.15) to the gate and the
weights of the human motion where it really is (the same normalisation without the
start term) to the expert; without a separate gate vector the gate is the expert's
human block (:math:`w^g_n = \\bar w_n[:P]`).

- E-step, eq. (2.5), in log space, on the whole demonstration: :math:`\\log\\lambda_{kn} =
  \\log\\alpha_k + \\log\\mathcal{N}(\\bar w_n|\\mu_k,\\Sigma_k) - \\mathrm{logsumexp}_j(\\cdot)`
  (the gate's :math:`\\mathcal{N}(w^g_n|\\mu^g_k,\\Sigma^g_k)` without robot dimensions, and
  always at run time, where only the person is seen).
- Novelty (Algorithm 1, "p(w|k) < T_nov for all k"): dimension-aware, the squared
  Mahalanobis distance to the gate :math:`\\mathcal{N}(\\mu^g_k, \\Sigma^g_k)` against the
  chi-square quantile, see :mod:`kobo.services.skills.config`. A novel demonstration
  starts a component (eq. 2.9). This test deliberately errs towards a new component: a
  stray split is repaired by the merge below once the library knows the within-skill
  spread, a wrong absorption never is (there is no split).
- M-step, eq. (2.6)-(2.8): :math:`s' = s + \\lambda`, :math:`\\gamma = \\lambda / s'`,
  :math:`\\mu' = \\mu + \\gamma(\\bar w - \\mu)` (the thesis' mean update, unchanged), and
  :math:`M' = M + \\lambda (\\bar w - \\mu)(\\bar w - \\mu')^T` (weighted Welford). Components
  with :math:`\\lambda_{kn} < 10^{-12}` only age.
- Merging, eq. (2.10)-(2.12), as a two-sample test of equal gate means under a covariance
  shared by the library. The within-skill gate covariance pooled over all components,
  with :math:`\\Sigma^g_{init}` as a prior worth :math:`\\nu_p` demonstrations
  (``merge_pool_prior_weight``),

  .. math:: \\Sigma_{pool} = \\frac{\\nu_p \\Sigma^g_{init} + \\sum_k M^g_k}
            {\\nu_p + \\sum_k (s_k - 1)} + \\mathrm{diag}(f_h),

  gives the statistic :math:`T^2_{ij} = (\\mu^g_i - \\mu^g_j)^T \\Sigma_{pool}^{-1}
  (\\mu^g_i - \\mu^g_j) / (1/s_i + 1/s_j)`, :math:`\\chi^2_P` under "the same skill"
  (Hotelling's two-sample test with a known covariance; :math:`1/s_i + 1/s_j` is the
  variance of the difference of two means, so a singleton is tested as one sample of its
  neighbour's predictive distribution). The smaller component ``j`` merges into ``i``
  (age :math:`> v^{merge}_{min}`, support :math:`\\ge 2`) when
  :math:`P(\\chi^2_P \\ge T^2_{ij}) > T_{merge} s_j^\\beta`, the thesis' consolidating
  threshold on the absorbed component's support: two consolidated skills never merge,
  a stray singleton merges when it is a plausible sample of its neighbour. The pooled
  statistics (gate and expert alike) :math:`s = s_i + s_j`,
  :math:`\\mu = (s_i\\mu_i + s_j\\mu_j)/s`,
  :math:`M = M_i + M_j + \\frac{s_i s_j}{s}(\\mu_i - \\mu_j)(\\mu_i - \\mu_j)^T`: exactly the
  statistics one component would have had after absorbing both sets, and the prior counted
  once, so a merge changes nothing that later updates or age-out rely on.
- Per-demonstration scalars ride along with the same weights: the duration and the human
  path's arc length (``path_length_nu``, which centres the phase window of a partial
  observation, ``library.py``) are responsibility-weighted means, updated with
  :math:`\\gamma`, pooled by support on a merge and averaged over the members on a
  rebuild; a length of 0 (not known, a file from before it was kept) takes no part
  (:func:`pooled_length`).
- Run-time gate, eq. (2.13): the evidence of a (partial) observation under each component
  is the marginal of its posterior predictive, not of the plug-in Gaussian. Under the
  conjugate normal-inverse-Wishart reading of :math:`\\Sigma^g_k` above (flat prior on the
  mean, Wishart dof :math:`\\nu_0 + P + 1`, scale :math:`\\nu_0\\Sigma^g_{init}`, whose
  posterior mean is exactly :math:`\\Sigma^g_k`), the predictive of a new gate vector is a
  Student-t with :math:`\\nu_t = \\nu_0 + s_k + 1` degrees of freedom and scale
  :math:`\\Lambda_k = \\Sigma^g_k (s_k + 1)(\\nu_0 + s_k - 1) / (s_k \\nu_t)` (floor
  added). A linear map of a Student-t is a Student-t with the same dof, so the observation's
  evidence is :math:`t_{\\nu_t}(y | H\\mu^g_k, H\\Lambda_k H^T + \\Sigma_o)`: with 8
  demonstrations in 24 dimensions the Gaussian is overconfident along the few directions
  the demonstrations spread in, and the heavier tails keep one such direction from
  deciding the skill (:func:`kobo.services.skills.decision.score_observation`). "Unknown"
  keeps the chi-square test.
- Shared gate covariance (``gate_covariance`` "shared", the default): at run time every
  component's gate has the same covariance, the within-skill gate scatter pooled over all
  components with :math:`\\Sigma^g_{init}` worth :math:`\\nu_0` demonstrations,
  :math:`\\Sigma_{sh} = (\\nu_0\\Sigma^g_{init} + \\sum_k M^g_k)/(\\nu_0 + \\sum_k (s_k -
  1))`, as linear discriminant analysis assumes (the skills differ in their means, their
  spread is the person's and the noise's, much the same for every reach). The predictive
  of a new gate vector of component ``k`` is then a Student-t with location
  :math:`\\mu^g_k`, scale :math:`\\Sigma_{sh}(s_k + 1)/s_k` (the spread about the mean plus
  the mean's own uncertainty) and :math:`\\nu_0 + \\sum_k (s_k - 1) + 1` degrees of
  freedom, the count of the pooled estimate (the floor added as everywhere). A
  component's own :math:`\\Sigma^g_k` rests on :math:`s_k - 1 = 7` directions in 24: with
  it (even with the pooled prior of ``gate_pool_weight``) a test motion that happens to
  lie along the few directions a neighbouring skill's demonstrations spread in is
  explained by that neighbour with a confident log-odds (figures in
  :mod:`kobo.services.skills.config`). This departs from eq. (2.13), which evaluates
  each component's own :math:`\\Sigma^g_k`; learning (novelty, responsibilities,
  merging) and the experts' covariances, which carry each skill's own human-robot
  coupling for eq. (2.14), are unchanged: only the run-time choice of the skill shares
  the covariance. ``gate_covariance`` "component" keeps the per-component gate above
  (the default until issue 9's stop 23; figures in :mod:`kobo.services.skills.config`):
  its prior, the pool, holds :math:`\\Sigma^g_{init}` worth ``merge_pool_prior_weight``
  demonstrations as merging needs, which blurs the directions in which skills differ in
  shape while people vary little.
- Aging out: components with :math:`v_k > v^{del}_{min}` and :math:`s_k < s_{min}` are removed.
- Reject option (``ambiguity_log_odds``, :func:`kobo.services.skills.decision.decide`): the
  answer is "unknown" also when the posterior log-odds of ``k*`` against the runner-up are
  below the bound, so a motion two skills explain about equally well is not guessed.

Consolidation (``consolidate``, on by default; a departure from Algorithm 1, see below).
The incremental steps above never undo a structural mistake: a demonstration that lands
inside the novelty region of another skill's still-broad first component is absorbed
(Sigma_init is wide so that a component's first demonstrations are not all novel), and the
two skills then share one component for good; a skill whose first demonstrations happened
to be far apart keeps two components when their means differ too much for the merge test.
Measured on the coupled generator with 8 skills (seed 303: two skills in one component,
seed 302: one skill in 3 + 5; 8 skills, tuning seeds 100-107: 7.4 components for 8). So
the mixture keeps every absorbed demonstration (:class:`Absorbed`: its stacked and gate
weights, timing and the component holding it; persisted with the library) and, after each
incremental step, consolidates:

1. hard re-assignment (classification EM): every remembered demonstration goes to the
   component with its largest training responsibility (the E-step above, responsibility
   1 for the argmax); the components whose members changed are rebuilt from their members
   (exact sample statistics; the prior :math:`\\nu_0\\Sigma_{init}` as before). A member
   is scored under its *own* component without itself (``reassign_leave_one_out``):
   :math:`\\log(s_k - 1) + \\log\\mathcal{N}(\\bar w_n | \\mu^{-n}_k, \\Sigma^{-n}_k)`, the
   statistics of eq. (2.6)-(2.8) with :math:`\\bar w_n` removed, as the collapsed Gibbs
   sampler of a mixture scores a point against the clusters without it (Neal, 2000,
   algorithm 3; here its argmax, with the plug-in covariance). With 8 demonstrations in
   ``Q`` = 80 dimensions a component's covariance is mostly its own scatter, so a foreign
   demonstration it holds widens it along the very direction the demonstration lies in
   and is then explained best by it: the plain rule keeps it for good (8 skills, tuning
   seeds 113, 117, 118: one or two demonstrations of a neighbour in a component of 8,
   whose robot regression they spoil: 1.25-2.9 x the labeled baseline's error; 5 skills
   at goal std 0.08, seed 102: a false split). Without itself the component explains it no
   better than its own skill's does. A singleton keeps the plain score (it has no
   statistics without its one member);
2. split: for each component, two-means of its members' gate weights whitened by the
   within-skill covariance pooled over the *other* components (:math:`\\Sigma_{pool}` as in
   the merge test; a component that mixes two skills would inflate it along the very
   direction that separates them), started on the main axis, parts of at least
   ``split_min_size``; the split is kept when the BIC of two Gaussians with the shared
   covariance beats one's: :math:`\\Delta\\mathrm{BIC} = T^2 - \\kappa (P + 1)\\log n > 0`,
   :math:`T^2 = \\frac{n_1 n_2}{n}(\\bar z_1 - \\bar z_2)^T(\\bar z_1 - \\bar z_2)` twice the
   log-likelihood gain of separate means, :math:`P + 1` the extra parameters (a mean and a
   weight), ``kappa`` = ``consolidation_bic_scale``. A split is made only once it has
   settled: hard E-steps between the two parts alone, each member scored as in step 1,
   until the partition repeats; the settled parts must still hold ``split_min_size``
   members each and not be joined by the merge test of step 3. Without that, a split of
   one skill whose statistic only just passed (a skill more spread along one line than
   the others, with many demonstrations: :math:`T^2` grows with ``n`` and the penalty
   with :math:`\\log n`) came back every round: re-assignment moved most of the smaller
   part's members back, the merge joined the rest, and the next round split again
   (generated salad weights, one subject, from the 191st demonstration on: a split and a
   merge at every update, 100-180 ms per update at 191-200 instead of 22-50 ms);
3. merge: the pair of components whose union the criterion prefers with the merge's
   scale :math:`\\kappa_m \\le \\kappa` (:math:`T^2_{ij} < \\kappa_m (P + 1)
   \\log(n_i + n_j)`, pooled over the others; ``consolidation_merge_bic_scale``) is merged
   with the pooled statistics of eq. (2.12) above (with ``learn_on_expert``, only when
   the expert means pass the same criterion in ``Q`` dims too);

repeated (at most ``consolidation_rounds``) until nothing changes. Between the two scales
nothing is changed (hysteresis), so a split is never undone by the next merge; and the
lower merge scale because BIC's :math:`\\log n` penalty under-fits small samples: a
singleton of a close skill (8 skills, tuning seed 102: :math:`T^2 \\approx 64` against
:math:`1.5 \\cdot 25 \\log 9 = 82`) was merged into its neighbour, and the skill's later
demonstrations then spread over two components that neither split separated (7
components for 8); a singleton of the same skill has :math:`T^2 \\approx P`. Under "one
skill" the
maximised two-means :math:`T^2` of ``n`` whitened samples in 24 dims lies below
:math:`(P + 1)\\log n` in 99 % of draws (simulated: 58 / 52 at n = 8, 69 / 69 at n = 16),
so with ``kappa`` = 1.5 a within-skill split is rare; two skills of the coupled generator
in one component give :math:`T^2 \\ge 160` at 8 + 8 demonstrations (tuning seeds
100-105, 28 pairs each) against a threshold of 104. Where this departs from the thesis:
Algorithm 1 never revisits a demonstration and keeps only running estimates; this keeps
the incremental update as the first step (a new demonstration is learned at once, as in
live teaching, and with well-separated skills consolidation changes nothing: it moves no
demonstration and splits or merges nothing), and adds a batch correction of the
structure over the absorbed demonstrations, like the split and merge moves of SMEM
(Ueda et al., 2000) with BIC in place of the EM likelihood, and the leave-one-out score of
step 1 in place of the E-step's. Components rebuilt by it hold
hard statistics (soft responsibilities of other demonstrations are dropped there). Its
cost grows with the number of remembered demonstrations (one expert log-density each,
vectorised per component, and one more ``Q x Q`` factor per component for the
leave-one-out score; two-means per component; a 24 x 24 factor per pair); a
library loaded from a file without them (``consolidatable`` False) is left as it is.
Aging out forgets the members of removed components; merges move them.

Opt-in variants (``LibraryConfig``; off by default, see :mod:`kobo.services.skills.config`
for where they were tried):

- ``learn_on_expert``: novelty asks the expert too, :math:`d^2_k` of :math:`\\bar w_n` under
  :math:`\\mathcal{N}(\\mu_k, \\Sigma_k)` against the chi-square quantile on ``Q`` dims, and
  a component explains the demonstration only if gate and expert both accept it; with
  ``merge_on_expert`` a merge also needs the two-sample test of the expert means under the
  pooled expert covariance (prior :math:`\\Sigma_{init}` worth
  ``merge_pool_prior_weight_expert`` demonstrations). Two skills whose human motions are
  within the omnibus test's reach in ``P`` dims (about 4 within-skill std apart in 24-D:
  :math:`d^2 \\approx P + \\delta^2` stays under the quantile) but whose robot responses
  differ are then kept apart; it assumes the robot's within-skill spread is of the order
  of ``sigma_init_robot_rad`` (a far larger one makes every demonstration novel).
- ``gate_pool_weight`` :math:`\\nu_g > 0` (with ``gate_covariance`` "component"): the
  run-time gate's covariance prior is
  :math:`\\Sigma_{pool}` worth :math:`\\nu_g` demonstrations, :math:`\\Sigma^g_k =
  (\\nu_g\\Sigma_{pool} + M^g_k)/(\\nu_g + s_k - 1)`, the Student-t dof
  :math:`\\nu_g + s_k + 1` (a shared within-skill spread, as linear discriminant analysis
  assumes, estimated from every component instead of 8 demonstrations in 24 dims).
- ``merge_new``: the merge pass also runs right after a new component (eq. 2.9), so a stray
  split is repaired at once rather than at the next update.
- ``split_on_expert`` (default since stop 25; opt-in at stop 24): consolidation's split
  and merge tests also run on the expert weights :math:`\\bar w_n` (``Q`` dims, human and
  robot), whitened by the pooled within-skill expert covariance over the other components
  (prior :math:`\\Sigma_{init}` worth ``merge_pool_prior_weight_expert``), with thresholds
  ``consolidation_expert_scale`` times the gate's (:math:`\\kappa (Q + 1) \\log n` and
  :math:`\\kappa_m (Q + 1) \\log n`). A component splits where either test says so (the
  larger margin decides the partition), two merge only where both agree, so neither undoes
  the other (a split on the expert test and a merge on the gate's alone, tried first,
  flipped back and forth: 170 splits and as many merges over one 12-skill library's 96
  steps). Two neighbouring skills whose people move alike but whose robot responses differ
  (handover configurations drawn per skill) then separate, where with 8 demonstrations in
  24 dims the gate's test cannot tell them apart (``skills_coupled.py --skills 12``: 12.0
  components for 12 instead of 10.6).

  The expert's split also needs a gap (``consolidation_expert_min_separation``
  :math:`g_{min}`): along the line through the two parts' whitened means, the squared
  distance of the means over the parts' pooled variance along that line,
  :math:`(\\bar p_1 - \\bar p_2)^2 (n - 2) / \\sum_i (p_i - \\bar p_{part(i)})^2
  \\ge g_{min}` (one Gaussian cut at its median gives 7). The pooled covariance of the
  other skills does not know a skill's own coupling: a skill whose robot part follows a
  widely spread hand with a large gain is long along one line of the whitened space
  (25-80 times the pooled variance there, scratch diagnosis of a 0.08 m goal std), and the
  two-means statistic of one long Gaussian is large without two skills in it (5.4
  components for 5 at goal std 0.08 m, 6.0 at sensitivity 3 rad/m, before the gap): its
  gap was 14. Two skills put together (scratch, every pair of one 5-skill seed, the merged
  pairs of 12-skill seeds) gave 11-470, the two lowest (11, 17) pairs that the gate's test
  separates anyway; single skills of 8 cut in two gave 5-76, but with a two-means
  statistic far under the threshold. So the gap decides only with the statistic, and
  :math:`g_{min}` = 48 sits in the range the tuning seeds allow (``config.py``).
  Keeping two skills apart needs a smaller gap than splitting one (the same hysteresis as
  :math:`\\kappa_m \\le \\kappa`): the merge's expert test counts only when the two
  components are further apart than the halves of one Gaussian
  (``consolidation_expert_merge_separation``, 7). Otherwise the gate's test decides alone,
  so two parts of one long skill (split by the gate's test) are not held apart by the
  expert's :math:`T^2` along the skill's own long line. With the split's 48 there too,
  true neighbours of 12-skill tuning seeds merged (``config.py``). Tried and rejected: testing the
  robot part's residual after a regression on the component's own leading human
  directions (2-6 of them), which would know each skill's coupling. Two neighbouring
  skills' goals differ along exactly those directions, so the regression explains their
  robot difference too (the true partition's statistic fell from about 1000 to 1-27).

Where this departs from the thesis, and why:

- Eq. (2.7)-(2.8) update a covariance :math:`C_k` recursively from :math:`\\Sigma_{init}`
  with the fast shift :math:`\\tilde\\gamma_k = \\gamma_k + e^{-s_k}\\lambda_{kn}`. That
  recursion mixes :math:`\\Sigma_{init}` in with a weight that depends on the order and the
  responsibilities of the early demonstrations, and rounding accumulates in the rank-one
  updates. Keeping :math:`M_k` instead makes the prior's weight explicit (:math:`\\nu_0`)
  and lets merging pool exactly; the mean and :math:`\\alpha_k` are the thesis' own. With
  :math:`\\nu_0 = 1` and no fast shift, the recursion of eq. (2.7) gives nearly the same
  estimate (:math:`\\Sigma_{init}` weighted as one demonstration).
- The expert's human part is not start-relative (the gate's is): the transform of
  eq. (2.15) makes motions of different people comparable, which is what recognition
  needs, but it throws away where the hand is, and a robot response that depends on
  where the person reaches (a handover) cannot be inferred from the shape of the reach
  alone. Conditioned on the start-relative motion, the response error on the coupled
  benchmark was about 0.5 of the prior's at best; with the hand's real position it is
  about 0.35 (``benchmarks/skills_coupled.py``).
- Learning's responsibilities use the expert density of the whole demonstration (human and
  robot), as the batch mixture of section 2.2.1 does on the augmented weights, not the
  gate's alone: a demonstration also shows the robot's part, and a reach that lands between
  two skills' goals (it happens: a 3-sigma goal) otherwise feeds the wrong expert a robot
  motion it never makes, which spoils its human-robot regression for good (seen on the
  coupled generator: 0.065 rad instead of 0.024 on that skill). Novelty and merging stay on
  the gate, as in Algorithm 1.
- The merge test (eq. 2.10-2.11) uses the pooled within-skill covariance, not
  :math:`\\Sigma^g_i` of one component: with 8 demonstrations in 24 dimensions a
  component's own covariance is mostly prior along the directions a stray lies in, and the
  chi-square test on it left stray singletons for good (coupled generator, tuning seeds:
  8 skills gave 9.7 components for 8, goal std 8 cm 9 for 5). The pooled covariance is
  the empirical Bayes estimate of the shared within-skill spread (eq. 2.9 starts
  every component from the same :math:`\\Sigma_{init}` too).
- Novelty by the predictive distribution (a Student-t / F bound, which grows with the
  estimation uncertainty) was tried and rejected: with :math:`\\nu_0 = 1` a singleton's
  predictive has 3 degrees of freedom and accepts nearly anything (the 1e-4 bound at
  24-D is about 160 times the chi-square one), and with a separate, larger prior weight
  for the gate (10-1000) or the pooled covariance the first demonstrations of two close
  skills already fall inside each other's predictive, so they merge and never split:
  2-4 components for 5-8 skills, recognition 0.2-0.8 on the tuning seeds.
- Eq. (2.12) as printed reduces to :math:`(s_i^2\\Sigma_i + s_j^2\\Sigma_j)/(s_i+s_j)^2`
  (its outer-product term equals :math:`\\mu_{ij}\\mu_{ij}^T`), which shrinks the merged
  covariance; the pooled scatter above is the moment-matched merge it is meant to be.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
from scipy import linalg, special

from kobo.common.gaussian import Gaussian, psd_floor, robust_cholesky
from kobo.services.skills.config import LibraryConfig

__all__ = ["Absorbed", "Component", "IncrementalMixture", "LearnResult", "pooled_statistics"]

Array = npt.NDArray[np.float64]
_SKIP_RESPONSIBILITY = 1e-12
# A singleton's spread is the prior's alone: it never absorbs another component.
_MIN_ABSORBING_SUPPORT = 2.0
# Hard E-steps that a split's two parts get to settle (consolidation, module doc).
_SETTLE_STEPS = 16
_LOG_2PI = math.log(2.0 * math.pi)


@dataclass(frozen=True, eq=False)
class Component:
    """One skill: expert and gate statistics, support, age, its expert and gate Gaussians."""

    id: int
    mean: Array  # (Q,) expert mean
    scatter: Array  # (Q, Q) M_k, the responsibility-weighted scatter about the mean
    support: float
    age: int
    expert: Gaussian  # N(mean, Sigma_k) with Sigma_k from the module docstring
    gating: Gaussian  # N(gate_mean, Sigma^g_k) on the gate weights
    gate_mean: Array  # (P,)
    gate_scatter: Array  # (P, P) M^g_k
    demo_ids: tuple[str, ...] = ()
    duration_s: float = 0.0  # responsibility-weighted mean duration of the demonstrations
    # Timing statistics (see library.py): mean (L,) and scatter (L, L) of the log times.
    timing: Array = field(default_factory=lambda: np.zeros(0))
    timing_scatter: Array = field(default_factory=lambda: np.zeros((0, 0)))
    # Responsibility-weighted mean (dead-banded) arc length of the demonstrations' human
    # paths, measured as an observation's is (library.py); 0: not known (an older file).
    path_length_nu: float = 0.0


def pooled_length(*weighted: tuple[float, float]) -> float:
    """Weighted mean of the known path lengths among ``(weight, length_nu)`` pairs (a
    length of 0 is unknown and takes no part), 0 when none is known."""
    known = [(w, x) for w, x in weighted if x > 0.0 and w > 0.0]
    total = sum(w for w, _ in known)
    return sum(w * x for w, x in known) / total if total > 0.0 else 0.0


@dataclass(frozen=True, eq=False)
class Absorbed:
    """One learned demonstration, kept for consolidation (module doc): its stacked weights
    ``(Q,)``, gate weights ``(P,)``, log times ``(L,)``, duration, the component that
    holds it (the one with the largest responsibility, then consolidation's choice) and
    its human path's arc length (0: not known)."""

    demo_id: str
    weights: Array
    gate: Array
    timing: Array
    duration_s: float
    component_id: int
    path_length_nu: float = 0.0


@dataclass(frozen=True)
class LearnResult:
    """What one call of :meth:`IncrementalMixture.learn` did."""

    kind: str  # "new" or "update"
    component_id: int  # the new component, or the one with the largest responsibility
    responsibilities: tuple[float, ...] = ()  # (K,) before the update (empty for "new")
    merged: tuple[tuple[int, int], ...] = ()  # (kept id, absorbed id)
    removed: tuple[int, ...] = ()
    min_mahalanobis_sq: float = math.inf  # smallest d^2 over the components before learning
    split: tuple[tuple[int, int], ...] = ()  # (split id, new id), by consolidation
    moved: int = 0  # demonstrations consolidation re-assigned


def pooled_statistics(weights: npt.ArrayLike) -> tuple[Array, Array, float]:
    """Mean ``(Q,)``, scatter ``(Q, Q)`` and count of samples ``(n, Q)`` (unit weights)."""
    w = np.atleast_2d(np.asarray(weights, dtype=np.float64))
    mean = w.mean(axis=0)
    e = w - mean
    return mean, e.T @ e, float(w.shape[0])


@dataclass
class IncrementalMixture:
    """The gating GMM + Interaction-ProMP experts, learned one demonstration at a time."""

    config: LibraryConfig
    n_gate: int  # P
    n_total: int  # Q
    components: list[Component] = field(default_factory=list)
    next_id: int = 0
    demonstrations: int = 0
    # Every absorbed demonstration (consolidation, module doc); ``consolidatable`` is False
    # for a library loaded without them (an older file): its statistics cannot be rebuilt.
    memory: list[Absorbed] = field(default_factory=list)
    consolidatable: bool = True

    def __post_init__(self) -> None:
        if not 0 < self.n_gate <= self.n_total:
            raise ValueError("need 0 < n_gate <= n_total")
        floor = np.full(self.n_total, self.config.floor_var_robot_rad2)
        floor[: self.n_gate] = self.config.floor_var_nu2
        init = np.full(self.n_total, self.config.sigma_init_robot_rad**2)
        init[: self.n_gate] = self.config.sigma_init_nu**2
        self._floor = floor
        self._response_floor = floor.copy()
        self._response_floor[: self.n_gate] = self.config.response_floor_var_nu2
        self._init = init
        self._gate_floor = np.full(self.n_gate, self.config.floor_var_nu2)
        self._gate_init = np.full(self.n_gate, self.config.sigma_init_nu**2)
        self._novelty_d2 = float(special.chdtri(self.n_gate, self.config.novelty_p))
        self._novelty_d2_expert = float(special.chdtri(self.n_total, self.config.novelty_p))
        # Novelty and merging also on the whole demonstration (human and robot): see the
        # module doc ("learning on the expert").
        self._joint = self.config.learn_on_expert and self.n_total > self.n_gate
        # Consolidation's split and merge tests on the expert weights too (module doc).
        self._split_joint = self.config.split_on_expert and self.n_total > self.n_gate
        # Pooled gate and expert scatter and count over all components, within one
        # consolidation step.
        self._pool_total: tuple[Array, float] | None = None
        self._pool_total_expert: tuple[Array, float] | None = None

    # --- derived quantities ----------------------------------------------------------------
    @property
    def novelty_threshold(self) -> float:
        """The chi-square quantile that the squared Mahalanobis distance is compared with."""
        return self._novelty_d2

    def covariance(self, scatter: npt.ArrayLike, support: float, *, gate: bool = False) -> Array:
        """:math:`\\Sigma_k` (or :math:`\\Sigma^g_k`) without the floor: the prior-weighted
        estimate (module doc)."""
        nu0 = self.config.prior_weight
        prior = np.diag(self._gate_init if gate else self._init)
        out: Array = (nu0 * prior + np.asarray(scatter)) / (nu0 + max(support - 1.0, 0.0))
        return out

    @staticmethod
    def _gaussian(mean: Array, cov: Array, floor: Array) -> Gaussian:
        full = cov + np.diag(floor)
        try:
            chol = robust_cholesky(full)
        except ValueError:
            # Rounding in the rank-one updates: lift the spectrum to the floor.
            chol = robust_cholesky(psd_floor(cov, float(floor.min())) + np.diag(floor))
        return Gaussian(mean, chol)

    def response_expert(self, c: Component) -> Gaussian:
        """The expert of eq. (2.14) at run time: :math:`\\Sigma_k` as in learning, but with
        the response's variance floor on the human weights (``response_floor_var_nu2``;
        ``c.expert`` itself when it equals the learning floor). The floor on the human block
        acts on the response like noise on the human weights: it shrinks the human-robot
        regression towards the prior mean (see :mod:`kobo.services.skills.config`)."""
        floor = self._response_floor
        if np.array_equal(floor, self._floor):
            return c.expert
        return self._gaussian(c.mean, self.covariance(c.scatter, c.support), floor)

    def make_component(
        self,
        id: int,
        mean: npt.ArrayLike,
        scatter: npt.ArrayLike,
        support: float,
        age: int,
        demo_ids: Sequence[str] = (),
        duration_s: float = 0.0,
        timing: npt.ArrayLike = (),
        gate_mean: npt.ArrayLike | None = None,
        gate_scatter: npt.ArrayLike | None = None,
        timing_scatter: npt.ArrayLike | None = None,
        path_length_nu: float = 0.0,
    ) -> Component:
        """A component from its statistics; without gate statistics the gate is the
        expert's human block (the same weights)."""
        m = np.array(mean, dtype=np.float64)
        c = np.array(scatter, dtype=np.float64)
        p = self.n_gate
        gm = np.array(m[:p] if gate_mean is None else gate_mean, dtype=np.float64)
        gc = np.array(c[:p, :p] if gate_scatter is None else gate_scatter, dtype=np.float64)
        if m.shape != (self.n_total,) or c.shape != (self.n_total, self.n_total):
            raise ValueError(f"component must have mean ({self.n_total},) and square scatter")
        if gm.shape != (p,) or gc.shape != (p, p):
            raise ValueError(f"component must have a gate mean ({p},) and square gate scatter")
        finite = all(bool(np.all(np.isfinite(x))) for x in (m, c, gm, gc))
        if not finite or not support > 0.0:
            raise ValueError("component statistics must be finite with a positive support")
        tau = np.array(timing, dtype=np.float64).reshape(-1)
        tc = np.array(
            np.zeros((tau.size, tau.size)) if timing_scatter is None else timing_scatter,
            dtype=np.float64,
        )
        if tc.shape != (tau.size, tau.size) or not (
            np.all(np.isfinite(tau)) and np.all(np.isfinite(tc))
        ):
            raise ValueError("component timing statistics must be finite and match in size")
        if not (math.isfinite(path_length_nu) and path_length_nu >= 0.0):
            raise ValueError("a component's path length must be finite and not negative")
        c, gc = 0.5 * (c + c.T), 0.5 * (gc + gc.T)
        for x in (m, c, gm, gc):
            x.setflags(write=False)
        expert = self._gaussian(m, self.covariance(c, support), self._floor)
        gating = self._gaussian(gm, self.covariance(gc, support, gate=True), self._gate_floor)
        return Component(
            id,
            m,
            c,
            float(support),
            int(age),
            expert,
            gating,
            gm,
            gc,
            tuple(demo_ids),
            float(duration_s),
            tau,
            0.5 * (tc + tc.T),
            float(path_length_nu),
        )

    @property
    def supports(self) -> Array:
        return np.array([c.support for c in self.components])

    @property
    def alphas(self) -> Array:
        """Mixture weights :math:`\\alpha_k = s_k / \\sum_j s_j` (eq. 2.7), shape ``(K,)``."""
        s = self.supports
        out: Array = s / s.sum()
        return out

    def log_gate(self, w_h: npt.ArrayLike, d2: Array | None = None) -> Array:
        """:math:`\\log\\alpha_k + \\log\\mathcal{N}(w_h|\\mu^g_k, \\Sigma^g_k)`, shape ``(K,)``.

        ``d2`` (the squared Mahalanobis distances, when already computed) saves the solves.
        """
        maha = self.mahalanobis_sq(w_h) if d2 is None else d2
        log_det = np.array([c.gating.log_det_cov for c in self.components])
        out: Array = np.log(self.alphas) - 0.5 * (self.n_gate * _LOG_2PI + log_det + maha)
        return out

    def responsibilities(self, w_h: npt.ArrayLike, d2: Array | None = None) -> Array:
        """Eq. (2.5) in log space: :math:`\\lambda_k`, shape ``(K,)``, sums to 1."""
        lg = self.log_gate(w_h, d2)
        e = np.exp(lg - lg.max())  # log-sum-exp: the largest term is exp(0) = 1
        out: Array = e / e.sum()
        return out

    def training_responsibilities(
        self, w_bar: npt.ArrayLike, w_h: npt.ArrayLike, d2: Array | None = None
    ) -> Array:
        """The E-step of learning, shape ``(K,)``: eq. (2.5) on the whole demonstration.

        A demonstration shows the robot's part as well, so its responsibilities use the
        expert densities :math:`\\alpha_k\\mathcal{N}(\\bar w_n|\\mu_k, \\Sigma_k)`, as the batch
        mixture of Interaction ProMPs does (section 2.2.1, on the augmented weights); the gate
        alone (human weights) decides only at run time, where nothing else is seen. Without
        robot dimensions this is the gate's eq. (2.5).
        """
        if self.n_total == self.n_gate:
            return self.responsibilities(w_h, d2)
        w = np.asarray(w_bar, dtype=np.float64)
        lg = np.log(self.alphas) + np.array([float(c.expert.logpdf(w)) for c in self.components])
        e = np.exp(lg - lg.max())
        out: Array = e / e.sum()
        return out

    def mahalanobis_sq(self, w_h: npt.ArrayLike) -> Array:
        """Squared Mahalanobis distance of ``w_h`` ``(P,)`` to every gating component, ``(K,)``."""
        w = np.asarray(w_h, dtype=np.float64)
        return np.array([float(c.gating.mahalanobis_sq(w)) for c in self.components])

    def is_novel(self, w_h: npt.ArrayLike) -> bool:
        """Novel for every component (Algorithm 1), by the chi-square test."""
        if not self.components:
            return True
        return bool(np.all(self.mahalanobis_sq(w_h) > self._novelty_d2))

    def component(self, component_id: int) -> Component:
        for c in self.components:
            if c.id == component_id:
                return c
        raise KeyError(f"no component {component_id}")

    # --- Algorithm 1 -----------------------------------------------------------------------
    def learn(
        self,
        w_bar: npt.ArrayLike,
        demo_id: str = "",
        duration_s: float = 0.0,
        timing: npt.ArrayLike = (),
        gate: npt.ArrayLike | None = None,
        path_length_nu: float = 0.0,
    ) -> LearnResult:
        """Integrate one demonstration's stacked weights ``(Q,)`` (Algorithm 1).

        ``gate`` ``(P,)``: its gate weights (default: the human block of ``w_bar``).
        ``duration_s``, ``timing`` (its log times, see ``library.py``) and
        ``path_length_nu`` (its human path's arc length, 0: not known) are averaged, and
        the timing's scatter kept, with the same weights as the mean.
        """
        w = np.asarray(w_bar, dtype=np.float64)
        w_h = np.asarray(w[: self.n_gate] if gate is None else gate, dtype=np.float64)
        tau = np.asarray(timing, dtype=np.float64).reshape(-1)
        if w.shape != (self.n_total,) or not np.all(np.isfinite(w)):
            raise ValueError(f"weights must be finite with shape ({self.n_total},)")
        if w_h.shape != (self.n_gate,) or not np.all(np.isfinite(w_h)):
            raise ValueError(f"gate weights must be finite with shape ({self.n_gate},)")
        if not (math.isfinite(path_length_nu) and path_length_nu >= 0.0):
            raise ValueError("a demonstration's path length must be finite and not negative")
        self.demonstrations += 1
        d2 = self.mahalanobis_sq(w_h) if self.components else np.array([])
        min_d2 = float(d2.min()) if d2.size else math.inf
        novel = d2 > self._novelty_d2
        if self._joint and self.components:
            # A component explains the demonstration only if its gate and its expert both do.
            d2e = np.array([float(c.expert.mahalanobis_sq(w)) for c in self.components])
            novel |= d2e > self._novelty_d2_expert
        if not self.components or bool(np.all(novel)):
            new = self.make_component(
                self.next_id,
                w,
                np.zeros((self.n_total, self.n_total)),
                1.0,
                1,
                (demo_id,) if demo_id else (),
                duration_s,
                tau,
                w_h,
                np.zeros((self.n_gate, self.n_gate)),
                path_length_nu=path_length_nu,
            )  # eq. (2.9)
            self.next_id += 1
            self.components.append(new)
            # The novelty test errs towards a new component (module doc): a stray is
            # repaired at once when the pooled tests take it for a neighbour's sample.
            merged = self._merge_all() if self.config.merge_new else ()
            cid = new.id
            for keep, gone in merged:
                cid = keep if gone == cid else cid
            removed = self._age_out()
            kind = "new" if cid == new.id else "update"
            result = LearnResult(kind, cid, (), merged, removed, min_d2)
            return self._after_learn(result, w, w_h, tau, duration_s, demo_id, path_length_nu)
        lam = self.training_responsibilities(w, w_h, d2)
        best = self.components[int(np.argmax(lam))].id
        updated = []
        for comp, lk in zip(self.components, lam, strict=True):
            updated.append(
                self._update(
                    comp,
                    w,
                    w_h,
                    float(lk),
                    demo_id if comp.id == best else None,
                    duration_s,
                    tau,
                    path_length_nu,
                )
            )
        self.components = updated
        merged = self._merge_all()
        removed = self._age_out()
        cid = best
        for keep, gone in merged:  # the component that holds it now, as for a new one above
            cid = keep if gone == cid else cid
        result = LearnResult("update", cid, tuple(float(x) for x in lam), merged, removed, min_d2)
        return self._after_learn(result, w, w_h, tau, duration_s, demo_id, path_length_nu)

    # --- consolidation (module doc) ----------------------------------------------------------
    def _after_learn(
        self,
        result: LearnResult,
        w: Array,
        w_g: Array,
        tau: Array,
        duration_s: float,
        demo_id: str,
        path_length_nu: float,
    ) -> LearnResult:
        """Keep the demonstration, follow the incremental merges and age-out, consolidate.

        The new record is kept before the merges and age-out are followed, so that it is
        moved (or forgotten) with its component like every other record.
        """
        if not self.consolidatable:
            self._follow(result.merged, result.removed)
            return result
        for x in (w, w_g, tau):
            x.setflags(write=False)
        self.memory.append(
            Absorbed(demo_id, w, w_g, tau, float(duration_s), result.component_id, path_length_nu)
        )
        self._follow(result.merged, result.removed)
        if not self.config.consolidate:
            return result
        before = {c.id for c in self.components}
        split, merged, moved = self.consolidate()
        # A component that re-assignment left without members is gone too.
        emptied = before - {c.id for c in self.components} - {gone for _, gone in merged}
        removed = tuple(sorted(emptied)) + self._age_out()
        self._follow((), removed)
        # The new record is the last one unless its component was forgotten; a record that
        # was moved is a new object with the same weights.
        last = self.memory[-1] if self.memory else None
        held = last.component_id if last is not None and last.weights is w else -1
        cid = held if held >= 0 else result.component_id
        kind = result.kind if cid == result.component_id else "update"
        return replace(
            result,
            kind=kind,
            component_id=cid,
            merged=result.merged + merged,
            removed=result.removed + removed,
            split=split,
            moved=moved,
        )

    def _follow(self, merged: Sequence[tuple[int, int]], removed: Sequence[int]) -> None:
        """The memory follows merges (absorbed -> kept) and forgets aged-out components."""
        where = {gone: keep for keep, gone in merged}
        out = []
        for a in self.memory:
            cid = a.component_id
            while cid in where:
                cid = where[cid]
            if cid in removed:
                continue
            out.append(a if cid == a.component_id else replace(a, component_id=cid))
        self.memory = out

    def _members(self) -> dict[int, list[Absorbed]]:
        out: dict[int, list[Absorbed]] = {c.id: [] for c in self.components}
        for a in self.memory:
            if a.component_id in out:
                out[a.component_id].append(a)
        return out

    def _rebuild(self, comp: Component, members: Sequence[Absorbed], new_id: int) -> Component:
        """A component's statistics from its members, each with responsibility 1 (hard EM)."""
        w = np.stack([a.weights for a in members])
        g = np.stack([a.gate for a in members])
        mean, scatter, n = pooled_statistics(w)
        g_mean, g_scatter, _ = pooled_statistics(g)
        timings = [a.timing for a in members if a.timing.shape == comp.timing.shape]
        tau, t_scatter = comp.timing, comp.timing_scatter
        if timings and comp.timing.size:
            tau, t_scatter, _ = pooled_statistics(timings)
        duration = float(np.mean([a.duration_s for a in members]))
        length = pooled_length(*((1.0, a.path_length_nu) for a in members))
        ids = tuple(a.demo_id for a in members if a.demo_id)
        return self.make_component(
            new_id, mean, scatter, n, comp.age, ids, duration, tau, g_mean, g_scatter, t_scatter,
            length,
        )  # fmt: skip

    def _whitener(self, exclude: Sequence[int], *, expert: bool = False) -> Array:
        """Lower Cholesky factor ``(P, P)`` of the pooled within-skill gate covariance over
        every component but ``exclude`` (a component that mixes two skills would otherwise
        inflate the very spread its split is tested against), with the floor; ``(Q, Q)`` of
        the expert covariance with ``expert``."""
        if expert:
            if self._pool_total_expert is None:
                self._pool_total_expert = self._pooled_scatter(expert=True)
            scatter, count = self._pool_total_expert
        else:
            if self._pool_total is None:
                self._pool_total = self._pooled_scatter(expert=False)
            scatter, count = self._pool_total
        for c in self.components:
            if c.id in exclude:
                scatter = scatter - (c.scatter if expert else c.gate_scatter)
                count -= max(c.support - 1.0, 0.0)
        floor = self._floor if expert else self._gate_floor
        return robust_cholesky(scatter / count + np.diag(floor))

    def split_penalty(self, n: float, dims: int = 0, *, merge: bool = False) -> float:
        """BIC threshold on :math:`T^2` for two components against one of ``n`` samples:
        ``kappa (P + 1) log n`` (P more mean parameters and one more weight; module doc);
        ``dims`` instead of ``P`` when given; ``merge``: the merge's ``kappa_m``."""
        d = dims or self.n_gate
        cfg = self.config
        kappa = cfg.consolidation_merge_bic_scale if merge else cfg.consolidation_bic_scale
        return kappa * (d + 1) * math.log(max(n, 2.0))

    def expert_split_penalty(self, n: float, *, merge: bool = False) -> float:
        """The split (merge) threshold of the expert weights' test, ``Q`` dims, with
        ``split_on_expert``: :meth:`split_penalty` times ``consolidation_expert_scale``."""
        scale = self.config.consolidation_expert_scale
        return scale * self.split_penalty(n, self.n_total, merge=merge)

    def _best_split(
        self, members: Sequence[Absorbed], chol: Array, *, expert: bool = False
    ) -> tuple[float, Array] | None:
        """Two-means of the whitened gate weights (expert weights with ``expert``; started
        on the main axis): the two-sample statistic
        :math:`T^2 = \\frac{n_1 n_2}{n} \\|\\bar z_1 - \\bar z_2\\|^2` and the boolean
        assignment ``(n,)``, or None when a part would be smaller than the minimum."""
        m = self.config.split_min_size
        if len(members) < 2 * m:
            return None
        z = self._whitened(members, chol, expert=expert)
        zc = z - z.mean(axis=0)
        axis = np.linalg.svd(zc, full_matrices=False)[2][0]
        part = zc @ axis > 0.0
        for _ in range(50):
            if part.sum() < m or (~part).sum() < m:
                return None
            m1, m0 = z[part].mean(axis=0), z[~part].mean(axis=0)
            new = ((z - m1) ** 2).sum(axis=1) < ((z - m0) ** 2).sum(axis=1)
            if np.array_equal(new, part):
                break
            part = new
        n1, n0 = int(part.sum()), int((~part).sum())
        if n1 < m or n0 < m:
            return None
        if expert and not self._gapped(
            z[part], z[~part], self.config.consolidation_expert_min_separation
        ):
            return None
        d = z[part].mean(axis=0) - z[~part].mean(axis=0)
        return float(n1 * n0 / (n1 + n0) * (d @ d)), part

    @staticmethod
    def _gapped(za: Array, zb: Array, min_separation: float) -> bool:
        """Whether two sets of whitened expert weights ``(n_a, Q)``, ``(n_b, Q)`` are apart
        by a gap, not only by a spread: along the line through their means, the squared
        distance of the means over the pooled within-set variance along that line is at
        least ``min_separation`` (module doc)."""
        d = za.mean(axis=0) - zb.mean(axis=0)
        norm = float(np.linalg.norm(d))
        if norm == 0.0:
            return False
        pa, pb = za @ (d / norm), zb @ (d / norm)
        within = float(((pa - pa.mean()) ** 2).sum() + ((pb - pb.mean()) ** 2).sum())
        dof = len(pa) + len(pb) - 2
        return norm * norm * dof >= min_separation * within

    @staticmethod
    def _whitened(members: Sequence[Absorbed], chol: Array, *, expert: bool = True) -> Array:
        """The members' expert weights ``(n, Q)`` (gate weights ``(n, P)`` without
        ``expert``) whitened by the lower factor ``chol``."""
        x = np.stack([a.weights if expert else a.gate for a in members])
        return np.asarray(linalg.solve_triangular(chol, x.T, lower=True).T)

    def _pair_t2(
        self, a: Sequence[Absorbed], b: Sequence[Absorbed], chol: Array, *, expert: bool = False
    ) -> float:
        """Two-sample statistic of two member sets' gate means (expert means with
        ``expert``) under the covariance factor ``chol``."""
        if expert:
            d = np.mean([x.weights for x in a], axis=0) - np.mean([x.weights for x in b], axis=0)
        else:
            d = np.mean([x.gate for x in a], axis=0) - np.mean([x.gate for x in b], axis=0)
        z = linalg.solve_triangular(chol, d, lower=True)
        return float(len(a) * len(b) / (len(a) + len(b)) * (z @ z))

    def consolidate(
        self,
    ) -> tuple[tuple[tuple[int, int], ...], tuple[tuple[int, int], ...], int]:
        """One consolidation over the absorbed demonstrations (module doc): re-assign each to
        the component with its largest training responsibility, then split or merge
        components by the BIC criterion, until nothing changes (bounded). Returns the
        splits (split id, new id), merges (kept id, absorbed id) and the number of moves."""
        if not self.consolidatable or not self.memory:
            return (), (), 0
        splits: list[tuple[int, int]] = []
        merges: list[tuple[int, int]] = []
        moved = 0
        for _ in range(self.config.consolidation_rounds):
            changed = False
            n_moved = self._reassign()
            self._pool_total = self._pool_total_expert = None
            moved += n_moved
            changed |= n_moved > 0
            members = self._members()
            # Split: the component with the most decisive split first, of those whose
            # parts survive re-assignment (module doc).
            candidates: list[tuple[float, int, Array]] = []
            for c in self.components:
                mem = members[c.id]
                if not mem:
                    continue
                # Each test's margin over its threshold; with split_on_expert the component
                # splits where either test says so, by the larger margin.
                tests = []
                found = self._best_split(mem, self._whitener((c.id,)))
                if found is not None:
                    tests.append((found[0] - self.split_penalty(len(mem)), found[1]))
                if self._split_joint:
                    found = self._best_split(mem, self._whitener((c.id,), expert=True), expert=True)
                    if found is not None:
                        tests.append((found[0] - self.expert_split_penalty(len(mem)), found[1]))
                if not tests:
                    continue
                margin, part = max(tests, key=lambda test: test[0])
                if margin > 0.0:
                    candidates.append((margin, c.id, part))
            for _, cid, part in sorted(candidates, key=lambda x: -x[0]):
                mem = members[cid]
                comp = self.component(cid)
                settled = self._settled_split(comp, mem, part)
                if settled is None:
                    continue
                keep, other = settled
                new_id = self.next_id
                self.next_id += 1
                kept, split_off = self._rebuild(comp, keep, cid), self._rebuild(comp, other, new_id)
                moved_ids = {id(a) for a in other}
                self.memory = [
                    replace(a, component_id=new_id) if id(a) in moved_ids else a
                    for a in self.memory
                ]
                out = []
                for c in self.components:
                    if c.id == cid:
                        out += [kept, split_off]
                    else:
                        out.append(c)
                self.components = out
                splits.append((cid, new_id))
                changed = True
                members = self._members()
                self._pool_total = self._pool_total_expert = None
                break
            # Merge: the pair whose union the criterion prefers most.
            chol_e = self.pooled_expert() if self._joint and self.config.merge_on_expert else None
            best_m: tuple[float, int, int] | None = None
            for i, ci in enumerate(self.components):
                for cj in self.components[i + 1 :]:
                    a, b = members[ci.id], members[cj.id]
                    if not a or not b:
                        continue
                    margin = self._merge_margin(a, b, (ci.id, cj.id), chol_e)
                    if margin > 0.0 and (best_m is None or margin > best_m[0]):
                        best_m = (
                            (margin, ci.id, cj.id) if len(a) >= len(b) else (margin, cj.id, ci.id)
                        )
            if best_m is not None:
                _, keep_id, gone_id = best_m
                joined = self._merge_pair(self.component(keep_id), self.component(gone_id))
                self.components = [
                    joined if c.id == keep_id else c for c in self.components if c.id != gone_id
                ]
                self._follow(((keep_id, gone_id),), ())
                merges.append((keep_id, gone_id))
                changed = True
            if not changed:
                break
        return tuple(splits), tuple(merges), moved

    def _merge_margin(
        self,
        a: Sequence[Absorbed],
        b: Sequence[Absorbed],
        exclude: Sequence[int],
        chol_e: Array | None = None,
    ) -> float:
        """Consolidation's merge test of two member sets, pooled over every component but
        ``exclude``: the margin of the merge threshold over :math:`T^2` (positive: merge).
        With ``split_on_expert`` the expert's test must agree, when the two are apart by a
        gap; ``chol_e``: the pooled expert factor of ``learn_on_expert``'s test."""
        t2 = self._pair_t2(a, b, self._whitener(exclude))
        n = len(a) + len(b)
        margin = self.split_penalty(n, merge=True) - t2
        if margin > 0.0 and self._split_joint:
            # split_on_expert: merge only when the expert test agrees too, with the
            # whitener its split used (so a split is never undone). It keeps two
            # components apart only when they are further apart than the halves of one
            # Gaussian (a smaller gap than a split needs: the hysteresis of
            # kappa_m <= kappa; module doc).
            whitener = self._whitener(exclude, expert=True)
            if self._gapped(
                self._whitened(a, whitener),
                self._whitened(b, whitener),
                self.config.consolidation_expert_merge_separation,
            ):
                t2e = self._pair_t2(a, b, whitener, expert=True)
                margin = min(margin, self.expert_split_penalty(n, merge=True) - t2e)
        elif margin > 0.0 and chol_e is not None:
            # learn_on_expert: the same skill also in the robot's part.
            t2e = self._pair_t2(a, b, chol_e, expert=True)
            margin = min(margin, self.split_penalty(n, self.n_total, merge=True) - t2e)
        return margin

    def _settled_split(
        self, comp: Component, members: Sequence[Absorbed], part: Array
    ) -> tuple[list[Absorbed], list[Absorbed]] | None:
        """The two member sets of a split of ``comp`` once re-assignment has settled them,
        or None when the split does not hold (module doc): hard E-steps between the two
        parts only, each member scored as :meth:`_reassign` scores it
        (:meth:`_hard_scores`), until the partition repeats (no member moves, or members on the
        boundary flip back and forth; a split still drifting after 16 steps is not made);
        the parts must still have ``split_min_size`` members and not be joined by the merge
        test (:meth:`_merge_margin`). Otherwise the next re-assignment moves the members
        back and the merge joins what is left: a split and a merge in every round."""
        m = self.config.split_min_size
        x = np.stack([a.weights for a in members])
        side = np.asarray(part, dtype=bool).copy()
        seen = {side.tobytes()}
        for _ in range(_SETTLE_STEPS):
            if side.sum() < m or (~side).sum() < m:
                return None
            one = self._rebuild(comp, [a for a, p in zip(members, side, strict=True) if p], -1)
            two = self._rebuild(comp, [a for a, p in zip(members, side, strict=True) if not p], -1)
            new = np.argmax(self._hard_scores((one, two), x, (~side).astype(np.intp)), 0) == 0
            if new.tobytes() in seen:
                # Settled, or members flip back and forth: a few on the boundary are
                # tolerated, a part that swaps wholesale is not a partition.
                if np.count_nonzero(new != side) >= m:
                    return None
                break
            seen.add(new.tobytes())
            side = new
        else:
            return None  # still drifting
        ones = [a for a, p in zip(members, side, strict=True) if p]
        rest = [a for a, p in zip(members, side, strict=True) if not p]
        chol_e = self.pooled_expert() if self._joint and self.config.merge_on_expert else None
        if len(ones) < m or len(rest) < m or self._merge_margin(ones, rest, (comp.id,), chol_e) > 0:
            return None
        return (ones, rest) if len(ones) >= len(rest) else (rest, ones)

    def _hard_scores(self, comps: Sequence[Component], w: Array, owner: Array) -> Array:
        """The hard E-step's score ``(K, n)`` of members ``w`` ``(n, Q)`` under ``comps``:
        :math:`\\log s_k + \\log\\mathcal{N}(\\bar w_n | \\mu_k, \\Sigma_k)`, and under its own
        component (index ``owner`` ``(n,)`` into ``comps``) without itself with
        ``reassign_leave_one_out`` (:meth:`_leave_one_out`; module doc, consolidation)."""
        lg: Array = np.log(np.array([c.support for c in comps]))[:, None] + np.stack(
            [np.asarray(c.expert.logpdf(w)) for c in comps]
        )
        if self.config.reassign_leave_one_out:
            for k, c in enumerate(comps):
                own = np.flatnonzero(owner == k)
                if own.size and c.support >= _MIN_ABSORBING_SUPPORT:
                    lg[k, own] = self._leave_one_out(c, w[own])
        return lg

    def _reassign(self) -> int:
        """Hard E-step: every remembered demonstration to the component of its largest
        training responsibility; the components whose members changed are rebuilt."""
        if len(self.components) < 2:
            return 0
        members = self._members()
        hard = {c.id for c in self.components if members[c.id]}
        if len(hard) < 2:
            return 0
        comps = [c for c in self.components if c.id in hard]
        idx = [i for i, a in enumerate(self.memory) if a.component_id in hard]
        w = np.stack([self.memory[i].weights for i in idx])  # (n, Q)
        slot = {c.id: k for k, c in enumerate(comps)}
        owner = np.array([slot[self.memory[i].component_id] for i in idx])
        lg = self._hard_scores(comps, w, owner)
        targets = [comps[int(k)].id for k in np.argmax(lg, axis=0)]
        touched: set[int] = set()
        out = list(self.memory)
        moves = 0
        for i, target in zip(idx, targets, strict=True):
            a = out[i]
            if target != a.component_id:
                touched |= {target, a.component_id}
                moves += 1
                out[i] = replace(a, component_id=target)
        if not moves:
            return 0
        self.memory = out
        members = self._members()
        self.components = [
            (self._rebuild(c, members[c.id], c.id) if c.id in touched else c)
            for c in self.components
            if c.id not in touched or members[c.id]
        ]
        return moves

    def _leave_one_out(self, c: Component, w: Array) -> Array:
        """:math:`\\log s'_k + \\log\\mathcal{N}(\\bar w_n | \\mu^{-n}_k, \\Sigma^{-n}_k)`
        ``(m,)`` of members ``w`` ``(m, Q)`` of ``c``, each under the component's statistics
        without it (module doc, consolidation): :math:`s' = s - 1`, :math:`\\mu^{-n} = \\mu -
        u / s'`, :math:`M^{-n} = M - (s / s') u u^T` with :math:`u = \\bar w_n - \\mu`; by the
        matrix determinant lemma and Sherman-Morrison on one factor per component."""
        s = c.support
        s1 = s - 1.0
        nu0 = self.config.prior_weight
        n0 = nu0 + max(s1 - 1.0, 0.0)  # the downdated covariance's denominator
        a = (nu0 * np.diag(self._init) + c.scatter) / n0 + np.diag(self._floor)
        chol = robust_cholesky(a)
        u = w - c.mean  # (m, Q)
        z = linalg.solve_triangular(chol, u.T, lower=True)  # (Q, m)
        q = np.einsum("qm,qm->m", z, z)
        kappa = s / s1
        beta = kappa / n0
        det = np.maximum(1.0 - beta * q, 1e-12)
        d2 = kappa**2 * q / det  # (w - mu')^T Sigma'^-1 (w - mu'), w - mu' = kappa u
        log_det = 2.0 * float(np.log(np.diag(chol)).sum()) + np.log(det)
        out: Array = math.log(s1) - 0.5 * (self.n_total * _LOG_2PI + log_det + d2)
        return out

    def _update(
        self,
        comp: Component,
        w: Array,
        w_g: Array,
        lam: float,
        demo_id: str | None,
        duration_s: float,
        timing: Array,
        path_length_nu: float = 0.0,
    ) -> Component:
        """Eq. (2.6)-(2.8) for one component, on its sufficient statistics."""
        age = comp.age + 1
        ids = comp.demo_ids + ((demo_id,) if demo_id else ())
        if lam < _SKIP_RESPONSIBILITY:
            return replace(comp, age=age, demo_ids=ids)
        support = comp.support + lam
        gamma = lam / support
        mean = comp.mean + gamma * (w - comp.mean)
        scatter = comp.scatter + lam * np.outer(w - comp.mean, w - mean)
        g_mean = comp.gate_mean + gamma * (w_g - comp.gate_mean)
        g_scatter = comp.gate_scatter + lam * np.outer(w_g - comp.gate_mean, w_g - g_mean)
        duration = comp.duration_s + gamma * (duration_s - comp.duration_s)
        tau, t_scatter = comp.timing, comp.timing_scatter
        if timing.size and timing.shape == comp.timing.shape:
            tau = comp.timing + gamma * (timing - comp.timing)
            t_scatter = comp.timing_scatter + lam * np.outer(timing - comp.timing, timing - tau)
        length = pooled_length((comp.support, comp.path_length_nu), (lam, path_length_nu))
        return self.make_component(
            comp.id, mean, scatter, support, age, ids, duration, tau, g_mean, g_scatter, t_scatter,
            length,
        )  # fmt: skip

    def pooled_gate(self) -> tuple[Array, float]:
        """Lower Cholesky factor ``(P, P)`` of :math:`\\Sigma_{pool} + \\mathrm{diag}(f_h)`
        and its count :math:`\\nu_p + \\sum_k (s_k - 1)` (module doc, merging)."""
        cov, count = self._pooled(expert=False)
        return robust_cholesky(cov + np.diag(self._gate_floor)), count

    def equal_means_tail(
        self, a: Component, b: Component, pool_chol: Array, *, expert: bool = False
    ) -> float:
        """:math:`P(\\chi^2_P \\ge T^2)` of the two-sample statistic of the gate means (of the
        expert means, ``Q`` dims, with ``expert``)."""
        diff = a.mean - b.mean if expert else a.gate_mean - b.gate_mean
        z = linalg.solve_triangular(pool_chol, diff, lower=True)
        t2 = float(z @ z) / (1.0 / a.support + 1.0 / b.support)
        return float(special.chdtrc(diff.size, t2))

    def pooled_expert(self) -> Array:
        """Lower Cholesky factor ``(Q, Q)`` of the pooled within-skill expert covariance
        (the gate's rule on the expert statistics, with the expert floor)."""
        cov, _ = self._pooled(expert=True)
        return robust_cholesky(cov + np.diag(self._floor))

    def _pooled(self, *, expert: bool) -> tuple[Array, float]:
        """The pooled within-skill covariance (module doc, merging) and its count: the prior
        ``nu diag(Sigma_init)`` plus every component's scatter, over
        ``nu + sum_k (s_k - 1)``; of the gate statistics, or the expert ones."""
        scatter, count = self._pooled_scatter(expert=expert)
        return scatter / count, count

    def _pooled_scatter(self, *, expert: bool) -> tuple[Array, float]:
        """:meth:`_pooled`'s numerator ``nu diag(Sigma_init) + sum_k S_k`` and its count."""
        if expert:
            nu, prior = self.config.merge_pool_prior_weight_expert, self._init
        else:
            nu, prior = self.config.merge_pool_prior_weight, self._gate_init
        scatter = np.zeros((prior.size, prior.size))
        count = 0.0
        for c in self.components:
            scatter += c.scatter if expert else c.gate_scatter
            count += max(c.support - 1.0, 0.0)
        return nu * np.diag(prior) + scatter, nu + count

    def _merge_all(self) -> tuple[tuple[int, int], ...]:
        """Eq. (2.10)-(2.12) with the two-sample test (module doc): merge pairs until none
        passes the consolidating threshold."""
        merged: list[tuple[int, int]] = []
        log_p = math.log(self.config.merge_p)
        while True:
            chol, _ = self.pooled_gate()
            chol_e = self.pooled_expert() if self._joint and self.config.merge_on_expert else None
            best: tuple[float, int, int] | None = None
            for i, ci in enumerate(self.components):
                # The absorbing component: old enough, and with a spread of its own.
                if ci.age <= self.config.merge_min_age or ci.support < _MIN_ABSORBING_SUPPORT:
                    continue
                for j, cj in enumerate(self.components):
                    if j == i or cj.support > ci.support:
                        continue  # the smaller one is absorbed (ties: both orders tried)
                    threshold = log_p + self.config.merge_beta * math.log(cj.support)
                    if threshold >= 0.0:
                        continue  # consolidated: a tail probability never exceeds 1
                    tail = self.equal_means_tail(ci, cj, chol)
                    if chol_e is not None and tail > 0.0:
                        # The same skill: the same human motion and the same robot response.
                        tail = min(tail, self.equal_means_tail(ci, cj, chol_e, expert=True))
                    if tail <= 0.0:
                        continue
                    margin = math.log(tail) - threshold
                    if margin > 0.0 and (best is None or margin > best[0]):
                        best = (margin, i, j)
            if best is None:
                return tuple(merged)
            _, i, j = best
            keep, gone = self.components[i], self.components[j]
            joined = self._merge_pair(keep, gone)
            self.components = [
                joined if c.id == keep.id else c for c in self.components if c.id != gone.id
            ]
            merged.append((keep.id, gone.id))

    def pooled_gate_covariance(self) -> Array:
        """:math:`\\Sigma_{pool}` ``(P, P)`` without the floor (module doc, merging)."""
        cov, _ = self._pooled(expert=False)
        return cov

    def gate_predictive(self, c: Component, pool: Array | None = None) -> tuple[Array, float]:
        """The gate's Student-t posterior predictive (module doc): the lower Cholesky factor
        ``(P, P)`` of its scale :math:`\\Lambda_k` (with the floor) and its dof.

        ``pool``: :math:`\\Sigma_{pool}` ``(P, P)``; given (and ``gate_pool_weight`` > 0),
        the prior of the component's covariance is the pooled within-skill covariance worth
        :math:`\\nu_g` demonstrations instead of :math:`\\Sigma^g_{init}` worth
        :math:`\\nu_0` (module doc, run-time gate)."""
        s = max(c.support, 1.0)
        nu_g = self.config.gate_pool_weight
        if pool is not None and nu_g > 0.0:
            nu = nu_g
            cov = (nu * pool + c.gate_scatter) / (nu + s - 1.0)
        else:
            nu = self.config.prior_weight
            cov = self.covariance(c.gate_scatter, c.support, gate=True)
        dof = nu + s + 1.0
        factor = (s + 1.0) * (nu + s - 1.0) / (s * dof)
        return self._gaussian(c.gate_mean, factor * cov, self._gate_floor).chol, dof

    def shared_gate_covariance(self) -> tuple[Array, float]:
        """The run-time gate's shared covariance ``(P, P)`` without the floor and its count
        (module doc, ``gate_covariance`` "shared"): the within-skill gate scatter pooled
        over every component with :math:`\\Sigma^g_{init}` worth :math:`\\nu_0`,
        :math:`(\\nu_0\\Sigma^g_{init} + \\sum_k M^g_k) / (\\nu_0 + \\sum_k (s_k - 1))`."""
        nu0 = self.config.prior_weight
        scatter = nu0 * np.diag(self._gate_init)
        count = nu0
        for c in self.components:
            scatter = scatter + c.gate_scatter
            count += max(c.support - 1.0, 0.0)
        out: Array = scatter / count
        return out, count

    def gate_predictive_shared(
        self, c: Component, shared: Array, count: float
    ) -> tuple[Array, float]:
        """The Student-t predictive of a new gate vector of ``c`` under the shared
        covariance (module doc): the factor ``(P, P)`` of its scale
        :math:`\\Sigma_{sh}(s_k + 1)/s_k` (with the floor) and its dof, ``count + 1``."""
        s = max(c.support, 1.0)
        return self._gaussian(c.gate_mean, shared * (1.0 + 1.0 / s), self._gate_floor).chol, (
            count + 1.0
        )

    def _merge_pair(self, a: Component, b: Component) -> Component:
        s = a.support + b.support
        mean = (a.support * a.mean + b.support * b.mean) / s
        d = a.mean - b.mean
        scatter = a.scatter + b.scatter + (a.support * b.support / s) * np.outer(d, d)
        g_mean = (a.support * a.gate_mean + b.support * b.gate_mean) / s
        dg = a.gate_mean - b.gate_mean
        g_scatter = a.gate_scatter + b.gate_scatter + (a.support * b.support / s) * np.outer(dg, dg)
        # Durations are support-weighted means too: pool them with the same weights.
        duration = (a.support * a.duration_s + b.support * b.duration_s) / s
        tau, t_scatter = a.timing, a.timing_scatter
        if a.timing.shape == b.timing.shape:
            tau = (a.support * a.timing + b.support * b.timing) / s
            dt = a.timing - b.timing
            t_scatter = (
                a.timing_scatter + b.timing_scatter + (a.support * b.support / s) * np.outer(dt, dt)
            )
        return self.make_component(
            a.id,
            mean,
            scatter,
            s,
            max(a.age, b.age),
            a.demo_ids + b.demo_ids,
            duration,
            tau,
            g_mean,
            g_scatter,
            t_scatter,
            pooled_length((a.support, a.path_length_nu), (b.support, b.path_length_nu)),
        )

    def _age_out(self) -> tuple[int, ...]:
        cfg = self.config
        gone = tuple(
            c.id
            for c in self.components
            if c.age > cfg.prune_min_age and c.support < cfg.prune_min_support
        )
        if gone:
            self.components = [c for c in self.components if c.id not in gone]
        return gone
