"""Typed configuration of the skill library (thesis ch. 2) and of the skills service.

:class:`LibraryConfig` holds every hyperparameter of Algorithm 1 with the defaults found to
work on the generated salad data and on LASA letters (both normalised to ``[0, 10]``).

Where the hyperparameters were chosen (issue 9), and where they are reported: chosen on
seeds 100-104 of ``benchmarks/skills_coupled.py`` (5 skills, 8 training + 4 test
demonstrations each), on the same generator with seeds 200-204 and its sensitivity halved
(0.75 rad/m), and on salad seeds 100-102 (one subject each, 8 + 4 demonstrations per skill);
the figures in the issue's report are on coupled seeds 0-4 and salad seeds 0-4, which took
no part in the choice. What was chosen there: the timing prior (``timing_speed_log_std``,
``timing_noise_log_std``), the learning E-step on the whole demonstration and the experts'
absolute human coordinates (``mixture.py``); ``prior_weight``, ``floor_var_nu2``,
``observation_noise_var_nu2``, ``sigma_init_nu`` and ``phase_grid_size`` were checked there
(about half or a third, and twice or three times, each) and kept: the other values made
recognition or the ratio to the labeled baseline worse, or moved the coupled figure by
less than 0.05. ``phase_window`` (0.2; 0.3 and the whole grid compared) was chosen on
coupled seeds 100-104 and 200-202 (half sensitivity) at observed fractions 0.3, 0.5, 0.8.
``sigma_init_robot_rad`` (0.2, was 0.05) on coupled seeds 300-302 with the sensitivity
doubled (3 rad/m), checked on seeds 100-104 and 300-302 of the default generator; on the
same seeds ``sigma_init_nu`` 0.8 and 1.2 merged distinct skills (recognition 0.4-0.6) and
``novelty_p`` 1e-6 was worse, so they stay.
The merge test on the pooled within-skill covariance (``merge_pool_prior_weight`` 48;
24, 96 compared, and ``merge_p`` 0.02, 0.05, 0.1) and the Student-t gate
(``gate_predictive``) were chosen on coupled seeds 100-104 (default generator),
seeds 200-202 with ``--skills 8`` and seeds 200-202 with ``--goal-std 0.08``; the
issue's figures are on seeds 0-4 and on seeds 300-302 of the same three generators.
The reject option ``ambiguity_log_odds`` (1.0; 2.0 compared) was chosen on coupled seeds
202-211 (3, 5, 8 and 10 skills, goal std 0.05 and 0.08, 4, 8 and 12 demonstrations per
skill): at 1.0 it turned a third of the wrong answers into "unknown" and kept correct >= 0.9
except at 8 skills with goal std 0.08 at half observation, where a gate from the true
labels errs as often (0.28 wrong): those goals are closer than the noise lets a half
motion tell apart. 2.0 cost up to 0.06 correct for little. ``learn_on_expert`` with
``merge_pool_prior_weight_expert`` 4 (8, 16, 48 compared), ``gate_pool_weight`` 8 (4, 16
compared) and ``merge_new`` were tried on the same seeds: together they removed every
component that mixed two skills (coupled seeds 202-213; 8 skills at goal std 0.08 had three
such pairs) and lowered wrong answers there, but they leave a stray singleton on some seeds
(seeds 0-4 of the default generator: 5.2 components, labeled ratio 1.11) and did not help
the salad subjects, so they stayed off by default (``gate_pool_weight`` is on since
consolidation, below). That last look was at reported seeds: it decided only to keep the
shipped behaviour, not a value.
Consolidation (issue 9, generalisation; ``consolidate``, ``consolidation_bic_scale``,
``split_min_size``, mixture.py) and ``gate_pool_weight`` 8 (on by default since): chosen on
coupled seeds 100-107 with ``--skills 8``, 100-104 with 5 skills at goal std 0.05 and
0.08, 100-103 with 10 skills and 110-113 with 8 skills at sensitivity 3 rad/m;
``consolidation_bic_scale`` 1.5 was set beforehand from a simulation (the 99 % point of
the maximised two-means statistic of one Gaussian is about 1.0 x the BIC threshold) and
compared there with 1.0 (false splits: 6 components for 5 skills at goal std 0.08) and
2.0 (true skills merged: 7.5 components for 8); ``consolidation_merge_bic_scale`` 1.0
(merging at 1.5 too left 7.9 components for 8 skills and 9.75 for 10, tuning seeds
100-107 and 100-103: a singleton of a close skill merged into its neighbour; at 1.0, 8.0
and 10.0; 0.75 gave the same or worse); ``gate_pool_weight`` 8 against 0 and 16 (16
within 0.01 of 8 everywhere; 0: wrong answers 0.023 / 0.055 instead of 0.012 / 0.039 at
full / half observation, 8 skills). The issue's figures for this change are on seeds 0-4
and 300-305 (``benchmarks/skills_coupled.py``, 5, 8 and 10 skills, goal std 0.08) and
salad seeds 0-4, none of which took part.
Leave-one-out re-assignment (``reassign_leave_one_out``, mixture.py; no value to choose)
and the shared gate covariance (``gate_covariance`` "shared", mixture.py): decided on
coupled seeds 100-119 with ``--skills 8``, 100-109 with 10 skills and 100-104 with 5
skills at goal std 0.05 and 0.08. Leave-one-out removed every component that held
another skill's demonstrations there (8 skills, seeds 113, 117, 118; 10 skills, seeds
100, 102, 103) and the false split of 5 skills at goal std 0.08 (seed 102), and changed
nothing where there was none; after it, every wrong answer left on the failing rows was
one a gate built from the true labels gave too. The shared gate then lowered the wrong
answers (summed over seeds, the worse of full and half observation; seeds 100-107 with 8
skills 0.28 to 0.16, 100-103 with 10 skills 0.28 to 0.18, 5 skills at goal std 0.08
0.10 to 0.05, 5 skills at 0.05 none either way) for about one more "unknown" per seed at
10 skills (mean correct 0.91 to 0.89); on seeds 100-119 (8 skills) and 100-109 (10
skills) the seeds failing a check went from 5 to 3 each. It stayed opt-in then: on the salad
benchmark (seed 0) subject 4 went from 0.98 / 0.01 correct / wrong to 0.97 / 0.03 (full)
and from 1.00 / 0.00 to 0.97 / 0.02 (half), and the library test's tomato / bowl pair
(synthetic salad skills, 0.6 observed) was wrong on another draw (2 wrong in 20 draws
either way); on a setting it was not tuned on (6 skills at goal std 0.065, seeds 0-3,
looked at after the choice) it made the robot error 4.1 x the labeled baseline's instead
of 1.0. ``ambiguity_log_odds`` 0.5 and 2.0 were compared with it (coupled tuning
seeds 100-107 / 100-103): 0.5 let more wrong answers through at 8 skills (0.125 worst
seed), 2.0 cost correct answers at 10 skills (0.68), so 1.0 stays. Tried on the same
seeds and not adopted: the pooled scatter shrunk by the closed-form OAS (Chen et al., 2010) or
Ledoit-Wolf (2004) rule (with 56-90 pooled degrees of freedom in 24 dims the shrinkage
is small: the same or one more failing seed), Sigma_pool with its merge prior (48
demonstrations of Sigma_init: 0.22 instead of 0.16 at 8 skills), ``gate_pool_weight``
16 and 32 (0.22 against 0.28); a timing term in the gate's evidence (the log
density of the observed progress intervals under each component's timing model: seeds
100-107 better, 108-119 worse, 0.53 against 0.44); the phase end marginalised over its
candidates instead of maximised (no change). The wrong answers left at full observation
end 3.4-4.4 goal std from their own skill's goal and about as far from, or nearer to,
the chosen one's; about half of those at half observation would be right at the true
phase end (the estimate was off by 0.1-0.25).
The gate's own observation noise (``gate_observation_noise_var_nu2``, opt-in, 0 = Sigma_o;
issue 9, generalisation) was compared at 0.01, 0.03 and 0.1 (against Sigma_o = 0.3) on
coupled tuning seeds 100-111 with ``--skills 8``, 100-107 with 10 skills, 100-104 with 5
skills at goal std 0.08 and 100-103 with 6 skills at goal std 0.065, and on salad seeds
100 and 101. Why: the evidence of the true skill's component is far inside its noise
(squared Mahalanobis distance 0.04-0.06 x M at observe 0.5 and 1.0; 8 skills, seeds
100-105), the demonstrations' residual about their own ridge fit is 0.004 nu^2, and a
Sigma_o of 0.3 discounts the differences of path shape outside a component's few spread
directions. Wrong answers at observe 0.5 summed over those coupled seeds (8, 10, 5 @ 0.08,
6 @ 0.065 skills): 14 / 16 / 2 / 5 at 0.3, 12 / 14 / 2 / 2 at 0.1, 8 / 10 / 2 / 3 at 0.03,
8 / 10 / 1 / 1 at 0.01 (0.01: the half-observation ratio 1.02 > 1 on 8-skill seeds, so
0.03); salad seeds 100 and 101 the same within one test (subject 2 at 0.6 observed, 101:
one more wrong). On the settings it was not chosen on (offsets 0 and 300, looked at after
the choice) it passed two more rows (8 skills offset 300; 5 skills at goal std 0.08,
offset 0) and lowered the wrong answers at 10 and 12 skills, but on 6 skills at goal std
0.065 (offset 0, seeds 0-3) it gave seed 1 a wrong answer it had not made (half-observation
ratio 0.93 -> 1.07: passing seeds 2 -> 1 of 4), so it stays off by default; the figures
are in the issue's report. Tried on the same tuning seeds and not adopted: a prior on each
component's path length for the phase end of a partial observation (a log-normal on
(observed length) / z from the lengths of its demonstrations, measured as an
observation's: wrong answers at observe 0.5, 8 skills seeds 100-111, 14 -> 17; 10 skills
100-105, 12 -> 11; 5 skills at goal std 0.08, 2 -> 2; at the true phase end the true
skill's component still lost every one of those wrong answers), the gate's pooled-prior
weight chosen by the marginal likelihood of each component's scatter (an inverse-Wishart
centred on the pool without it: the smallest weight of the grid 1 ... 1024 on every seed,
so no pooling) and the gate's pool with a prior of 1 or 8 demonstrations of Sigma_init
instead of 48 (wrong answers 12 / 14 and 14 / 14 against 14 / 16, 8 / 10 skills, no
seed more passing). For scale: a gate from the true labels built from 100 demonstrations
per skill makes no wrong answer at observe 1.0 on any of the failing rows (8 skills
offset 300, 10 skills offsets 0 and 300, 5 skills at goal std 0.08) where the one from
the same 8 demonstrations makes ours, and still some at observe 0.5.
Tried (issue 9, stop 19) and not adopted: the gate's covariance chosen per library by
leave-one-out recognition of the absorbed demonstrations (each removed from its component's
statistics by rank-one downdates, scored under each candidate's Student-t predictive at
observed fractions 1.0 and 0.5; candidates pool weight 2 and 8 and the shared covariance,
log-posterior criterion, chosen on coupled tuning seeds 100-109 and 200-205 with 8 skills,
100-105 with 10, 100-103 with 12, 100-109 with 5 at goal std 0.08, 100-107 with 6 at 0.065,
salad 100-101). On the reported seeds (offsets 0 and 300 of the same generators, salad 0-4)
it passed no failing row and failed a passing one (8 skills, offset 0: wrong 0.031 -> 0.062
at half observation, seed 0 chose pool 2); salad wrong answers 67 -> 78 (full) and 75 -> 86
(half) of 4500; 10-12 skills chose "shared" nearly always (wrong answers summed over seeds
3/11 -> 2/8 and 26/38 -> 25/30, full/half, at offset 0); the decision cache's rebuild went
from 3 to 76 ms at 10 skills. A left-out demonstration's pseudo-observation is cleaner than
a test motion (no marker noise, the true phase end), which rewards a sharper gate than the
tests want; scoring held-out observations would need them kept with the library. The
implementation and its tests are on branch ``gatecv`` (1341423), not merged.
No value chosen (issue 9, stop 20): the phase window of a partial observation is centred
by the component's whole path length measured on its demonstrations' samples
(``Component.path_length_nu``, library.py), no longer by its smooth mean path's. Found on
a generator of another family (``benchmarks/skills_coupled.py --family lift``: lift-and-place
arcs, 6 mm white marker noise at 60 Hz, no calibration), where the mean path measured 0.5-0.65
x what the samples measure and the window's centre sat near twice the true phase. Worst
seed at observe 0.5 over seeds 0-4 (4, 5 and 6 skills) and 300-304 (4 skills), before ->
after: conditioned / prior 1.03-1.11 -> 0.97-1.00; correct 0.65-0.88 -> 0.88-0.96; wrong
0.125-0.350 -> 0.042-0.062 (the wrong answers left are those at full observation, which
this does not touch). On the reach family it changed no row's verdict (wrong answers at 10
skills 0.125 -> 0.100, at 12 skills 0.229 -> 0.271; 6 skills at goal std 0.065, half
observation ratio 1.01 -> 1.07, a row that fails on recognition either way); salad seed 0
the same within one test of 150.
``timing_smoothing_s`` (issue 9, stop 21): 0.1 s chosen on lift seeds 100-104 (4 and 6
skills) and reach seeds 100-104 (5 and 8 skills). Found by timing the offline responses by
the true onset and duration instead of the estimated ones (a diagnosis on the reported
seeds 0-4, no value chosen there): on the lift family that lowered robot error / prior at
full observation from 0.66-0.87 to 0.40-0.53 (seeds 1-3), on the reach family by at most
0.04, so the timing, not the coupling, was what the lift family lacked. Worst tuning seed,
conditioned / prior at observe 1.0, for 0 / 0.05 / 0.1 / 0.15 / 0.3 s: lift 4 skills
0.75 / 0.58 / 0.56 / 0.56 / 0.56, lift 6 skills 0.70 / 0.53 / 0.54 / 0.52 / 0.52, reach 5
skills 0.50 / 0.48 / 0.49 / 0.48 / 0.48. A Savitzky-Golay filter was no better: order 2
(0.1-0.3 s) 0.58-0.60 on lift 4 skills; order 1 (a line fitted at the ends, which a
partial observation's moving end might want) 0.55, and worse on salad. Salad seeds 100 /
101 (1 cm of noise correlated over 0.2 s, which a 0.1 s mean does not remove), mean robot
error over subjects at full observation: 0.0299 / 0.0310 rad raw, 0.0313 / 0.0322 with
the 0.1 s mean, 0.0330 / 0.0314 with a 0.05 s one, 0.0324 / 0.0327 with order 1; at
observe 0.5 raw and the 0.1 s mean within 0.0002, order 1 0.0333 / 0.0362 against 0.0321 /
0.0354. A little worse there, and not monotonic in the window; kept for the lift family's
gain. On the reported salad seed 0 it cost 3 % at full observation and 7 % at 0.5 (0.0352
-> 0.0363 and 0.0361 -> 0.0387 rad; recognition identical).
``phase_smoothing_s`` (issue 9, stop 22): the human phase and the path lengths read the
path smoothed as the timing's is. Found by looking at a wrong answer and a false split of the
lift-and-place family: on raw samples white noise adds arc length at every sample, so the
gate weights of one noisy path (1 cm at 60 Hz) walked at 1 s and at 3 s differed by 1.21 nu
(0.47 smoothed, 0.17 without noise): the person's speed read as shape. Tuning seeds, worst
seed conditioned / prior at observe 1.0, raw -> 0.1 s: lift 4 skills (100-109) 0.94 -> 0.50
(the one wrong answer at 1.0 gone, and a false split, 5 components for 4); lift 6 skills
(100-104) 0.54 -> 0.48; reach 5 skills (100-104) 0.49 -> 0.50; reach 8 skills (100-107)
0.86 -> 0.86, wrong answers at 0.5 10 -> 11 of 256; 10 skills (100-103) and 6 skills at
goal std 0.065 (100-103) one more wrong answer at 0.5 each; salad seeds 100 / 101, mean
robot error at full observation 0.0313 / 0.0322 -> 0.0315 / 0.0322 rad, at 0.5 0.0320 /
0.0356 -> 0.0309 / 0.0357, correct within 0.006 either way. 0.05 s and 0.2 s gave
the same on lift (0.50 / 0.49); on reach 8 skills 0.05 s made one wrong answer fewer at 1.0
(of 256), 0.2 s the same as 0.1 s. 0.1 s, the timing's window: one smoothed path for both.
``timing_within_step`` (stop 22, no value): the timing's arc length counts, between the dead
band's steps, how far the hand has got from the last kept sample. Found by the live test
of re-conditioning, whose last revision (the whole motion, complete) was timed 1.36 s for a
motion of 1.67 s when every revision before had 1.38-1.71 s: the segmented motion began 4
resting samples early, and one resting sample more or less moved where the steps fell and
the levels read at them (1.56 s offline without them). With it, on the tuning seeds above
(with the 0.1 s phase smoothing): lift 4 skills 0.50 -> 0.49, lift 6 skills 0.48 -> 0.43,
reach 5 skills 0.50 -> 0.49, reach 8 skills 0.86 -> 0.85; salad seeds 100 / 101, mean
robot error over subjects at full observation 0.0313 / 0.0322 -> 0.0295 / 0.0287 rad and
at 0.5 0.0320 / 0.0356 -> 0.0310 / 0.0350 (both changes together; recognition within a test
of 750). Reading each level's time by interpolating within its step, tried first, timed the
live motion as well but made salad worse (0.0335 rad at full observation, seed 100): a step
that began at rest was interpolated from the start of the rest.
``motion_rest_speed_m_s`` and ``motion_lookback_s`` (segment.py, stop 21) were set, not
tuned: 0.1 m/s is the salad noise's 90 % point at rest, and 1 s looks back far enough for
the slowest reaches of both coupled families (lift seed 2: the start found 0.5-1.1 s late
and 7-41 % of the path missed before, 0.1-0.3 s and 1-6 % after).
``motion_rest_hold_s`` (segment.py, stop 22): the look back ends at a run of slow samples
lasting 0.1 s, not at one slow sample. Found by ``benchmarks/skills_live.py --family lift``,
seed 2 (live 1.29 x offline): a motion of the slowest skill hovered at 0.06-0.16 m/s for a
second, dipped below the rest speed at 0.98 s and was begun 0.78 s late. Chosen on lift
seeds 100-109 and reach seeds 100-104 (the held-out motions streamed with rests, as the
live benchmark does; latest begin, path missed) and on salad streams 100-104 (120 s each;
begin against the true reach starts): lift 0 / 0.05 / 0.1 / 0.2 / 0.3 s, latest begin
0.43 / 0.20 / 0.12 / 0.12 / 0.12 s and up to 11.5 / 4.3 / 3.8 / 3.8 / 3.8 % of the path
missed; reach the same at 0, 0.1 and 0.2 s (0.29 s, 4.3 %); salad 5th / 95th percentile of the
begin -0.11 / +0.15 s at 0, -0.14 / +0.12 s at 0.1, -0.25 / +0.07 s at 0.2 with the earliest
0.82 s early (a run that long is rare in its rest noise, so the look back goes to its end).
``gate_covariance`` "shared" is the default (issue 9, stop 23; opt-in since stop 19, above).
Found by a diagnosis of the lift family's wrong answers at full observation (a look, no
value chosen there): a gate from the true labels with each skill's mean from the same 8
demonstrations but the covariance of a gate from 100 per skill made 1 wrong answer where
the one from the same 8 made 6, and the 8-demonstration covariance with the 100's means 3
(lift, 4 skills, seeds 0, 3, 4, 10, 129, 158; the one left, seed 4, ends nearer the other
skill's goal than its own). A component's own
covariance has the pooled one as its prior, and that pool holds Sigma^g_init worth 48
demonstrations (``merge_pool_prior_weight``, which merging needs), so it blurs the
directions in which skills differ in shape while people vary little in them
(``test_the_shared_gate_tells_apart_skills_that_differ_where_people_vary_little``: 87
against 20 wrong of 2400). Chosen on tuning seeds, seeds passing all five checks of
``benchmarks/skills_coupled.py``, component -> shared (wrong answers full / half): lift 4
skills 120-159 35 -> 34 of 40 (1/3 -> 2/4 of 640 tests), lift 6 skills 100-119 19 -> 20 of
20 (1/1 -> 0/1), reach 5 skills 100-109 8 -> 10 (0/4 -> 0/3), 8 skills 100-109 7 -> 9 (1/14
-> 1/7 of 320), 10 skills 100-105 3 -> 3 (1/12 -> 1/8 of 240, "unknown" at 0.5 3 -> 11), 6
skills at goal std 0.065 100-105 2 -> 4 (4/9 -> 1/2 of 144): 74 -> 80 of 102. Salad seeds 100
/ 101: at full observation the same but one "unknown" of 900 (101); at 0.5 the worst cell
0.87 -> 0.97 / 0.90 -> 0.87 correct, mean robot error 0.0310 / 0.0350 -> 0.0313 / 0.0340
rad. Compared on the same seeds and not adopted: the component gate with a pool holding
Sigma^g_init worth 8 or 0 demonstrations (77 and 77 of 102), or worth 1 with
``gate_pool_weight`` 32 or 100 (78, 79). The cost is more "unknown", so more "show me"
requests, where two neighbouring skills explain a partial motion about equally well.
Looked at after the choice, on the reported seeds (15 rows of ``skills_coupled.py``, offsets
0 and 300): seeds passing every check 44 -> 54 of 75, wrong answers 52 / 114 -> 42 / 91
(full / half), "unknown" 27 -> 74; 6 skills at goal std 0.065 kept its one wrong answer at
full observation, on a costlier skill (1.63 -> 4.13 x labeled); salad seed 0, correct at
full observation and at 0.5, 0.968 / 0.970 -> 0.963 / 0.961.
Units: human quantities are in normalised workspace units ("nu", the ``[0, 10]`` range of
eq. 2.15); robot quantities in radians.

Mapping of the thesis' thresholds to dimension-aware tests
(see :mod:`kobo.services.skills.mixture`):

- ``T_nov`` ("p(w|k) < T_nov for all k", Algorithm 1): a raw density is useless at 24-80 D
  (it flags ~100 % of inliers). For a Gaussian component the density is a monotone function
  of the squared Mahalanobis distance d^2, and d^2 ~ chi^2_D for samples of the component.
  We therefore call ``w`` novel for ``k`` when ``P(chi^2_D >= d^2) < novelty_p``, i.e. when
  ``w`` lies outside the ``1 - novelty_p`` highest-density region of ``k``:
  ``T_nov`` <-> ``novelty_p`` (a tail probability, the same meaning at every D).
- ``T_merge^k = T_merge s_k^beta`` (eq. 2.10-2.11): the smaller ``j`` merges into ``i``
  when ``P(chi^2_D >= T^2_ij) > merge_p * s_j^merge_beta``, ``T^2_ij`` the two-sample
  statistic of the gate means under the pooled within-skill covariance (mixture.py);
  consolidated components (large ``s_j``) need ever closer means, and never merge once
  ``merge_p s_j^beta >= 1``.
Consolidation on the expert weights too (``split_on_expert``, ``consolidation_expert_scale``
2, mixture.py; issue 9), opt-in at stop 24, the default since stop 25 with the gaps
``consolidation_expert_min_separation`` 48 (split) and ``consolidation_expert_merge_separation``
7 (merge). Chosen on the tuning seeds (coupled lift 120-159 with 4 skills and 100-119
with 6, reach 100-109 with 5 and 8, 100-105 with 10 and with 6 at goal std 0.065, 102
seeds, plus reach 100-124 with 12 skills, reach 100-129 with 5 at goal std 0.08 m and
100-139 at sensitivity 3 rad/m with 0.08 m, salad 100 and 101).

- Stop 24, scale 2 without the gap: the six rows identical to the default's (80 seeds of 102
  passing every check), 12 skills (100-104) from 37 / 42 wrong answers of 240 (full / half
  observation) to 1 / 7. Compared there: the expert test alone deciding splits, with merges
  needing both tests (68 of 102 at scale 1, lift 4 skills 25 of 40; at scale 2, 80 but 10
  skills 13 / 18 wrong instead of 1 / 8). On the reported seeds (18 rows, 5 seeds each) it
  split one skill whose robot follows a widely spread hand (goal std 0.08 m: 5.4
  components for 5), so it stayed opt-in.
- Stop 25, the gap, seeds passing every check (the six rows stay at 80 at gaps 16, 32
  and 48; "-": not run):

  | gap | 0.08 m, 10 seeds | 0.08 m at 3 rad/m | 12 skills 100-104, wrong |
  |---|---|---|---|
  | gate test alone | 8 | 9 | 37 / 42 |
  | 0 (stop 24) | 7 (seed 102: 6 components) | 7 (102: 7, 108, 109: 6) | 1 / 7 |
  | 16 | 8 | 8 (109: 6) | 1 / 7 |
  | 32, 48 | 8 | 9 | 1 / 7 |
  | 64 | - | 9 | 1 / 7 |
  | 128 | - | 9 | 5 / 11 |

  48 is in the middle of the range that keeps both. Checked after, on more tuning seeds
  (the gate test alone / 48, without a merge gap): 12 skills 105-114 wrong 42 / 59 ->
  11 / 34 of 480, 115-124 70 / 85 -> 4 / 29; goal std 0.08 m 110-129 15 -> 15 of 20 seeds
  passing; at 3 rad/m 110-139 22 -> 21 of 30 (one seed's skill in two parts that the
  expert's merge test kept apart: the merge gap below). Salad 100 and 101 pass as before
  (worst cell at half observation 0.87 -> 0.97 and 0.90 -> 0.87).
- The merge's expert test has a gap of its own, ``consolidation_expert_merge_separation``
  7 (one Gaussian cut in two, mixture.py), set a priori; 16 and the split's 48 were tried
  against it. At 7: 3 rad/m 110-139 22 of 30 seeds passing instead of 21 (without a merge
  gap), every other tuning row above the same totals (12 skills 115-124: 4 / 29 wrong, 43
  unknown at half observation instead of 41). At 16: 12 skills 115-124 8 / 30 wrong. At
  48: 12 / 34 (true skills merge).

The response's own noise and floor (issue 9, stop 26): ``observation_noise_var_nu2``, the
:math:`\\Sigma_o` of eq. (2.14), 0.1 (it was 0.3, shared with the gate);
``gate_observation_noise_var_nu2`` 0.3 (the gate's, so recognition is unchanged); and
``response_floor_var_nu2`` 0.01, the floor on the human block of the experts' covariance in
eq. (2.14) (it was the learning floor ``floor_var_nu2``, 0.05, which learning keeps). Why:
a coupled generator written for this stop from the issue's text and the CSV format alone,
without reading ours (minimum-jerk reaches with a bulge and rests of 0.05-0.25 s, 7 joints,
the robot goal linear in the hand's end point, 3 cm goal scatter; ported as
``benchmarks/skills_coupled.py --family minjerk``) gave ``robot_rmse / robot_rmse_unconditioned`` of
0.50-0.72 at observe 1.0, the labeled baseline the same, where a least-squares fit of the
robot weights on the hand's end point from the same 8 demonstrations gets 0.35-0.45
(scratch, in weight space). With 8 demonstrations the response is a regression of the
robot weights on 24 human weights, and its ridge is the prior (:math:`\\nu_0\\Sigma_{init}`),
the floor and :math:`\\Sigma_o` together: at 0.3 and 0.05 it was as large as the spread that
the goal puts into the human weights, so conditioning kept about half of what the data
allow. Chosen on seed 1 of that generator's 12 settings (4-8 skills, goal scatter 3 and 7
cm, 60 and 200 Hz, goals 10 cm apart, robot timing jitter, rests fixed or none) and on
our tuning rows (reach 5 and 8 skills 100-105, lift 4 skills 120-129, via 6 skills
100-105), over :math:`\\Sigma_o` 0.3 / 0.1 / 0.03 / 0.01 and floor 0.05 / 0.01 / 0.003.
Cells: the other generator's settings passing <= 0.6 at observe 1.0 and <= 1 at 0.5 (of
12) and their mean ratios; ours, the mean ratio at observe 1.0 on each row (reach 5, reach 8,
lift 4, via 6):

  | Sigma_o / floor | other: passing 1.0, 0.5 | other: mean 1.0 / 0.5 | ours: r5, r8, l4, v6 |
  |---|---|---|---|
  | 0.3 / 0.05 (before) | 10, 12 | 0.521 / 0.923 | 0.420, 0.482, 0.515, 0.452 |
  | 0.1 / 0.05 | 10, 12 | 0.487 / 0.912 | 0.407, -, 0.497, 0.433 |
  | **0.1 / 0.01** | **12, 12** | **0.448 / 0.909** | **0.385, 0.452, 0.476, 0.403** |
  | 0.03 / 0.05 | 11, 12 | 0.475 / 0.907 | 0.403, 0.472, 0.489, 0.427 |
  | 0.03 / 0.01 | 12, 10 | 0.436 / 0.905 | 0.387, 0.457, 0.469, 0.403 |
  | 0.03 / 0.003 | 12, 10 | 0.428 / 0.906 | 0.385, -, 0.466, 0.398 |
  | 0.01 / 0.003 | 12, 10 | 0.426 / 0.905 | 0.388, 0.455, 0.464, 0.398 |

  Less noise and floor than 0.1 / 0.01 lowered the ratio at observe 1.0 a little more but
  took two settings of the other generator over 1 at half observation (1.002-1.023: the
  first half of a reach says little about where it ends, and the regression then follows
  the demonstrations' chance correlations). Recognition is the same in every cell (the gate
  and learning do not read these), as are the seeds passing on our rows. A dash: a run
  lost to a race with an edit of the tree.

The start term (``gate_start_term``, issue 9, stop 26; decision.py): on the same other
generator, recognition at half observation answered "unknown" on a third of the tests of
some settings (6 skills, seed 2: 10 of 30), with a gate from the true labels alike. Not
novelty (squared distances 1-8 against 149): the reject option, between skills that make
almost the same reach relative to where it starts (end displacement (-1.5, -2.2, 2.9)
against (-1.7, -2.3, 3.6) nu) from places 14 cm apart, which the start-relative gate
(eq. 2.15) cannot see. Nothing to choose: the start's covariance is the pooled expert's
at phase 0 (floor included; with one sample's noise of the gate's 0.3 added, the term was
too weak to separate two reaches 20 cm apart in ``test_library.py``). On that generator's
seed 1 (12 settings) every test was then right at both observed fractions; on our tuning
rows (the eight of ``consolidation_expert_min_separation`` above) the seeds passing were
the same in total (88; 12 skills 100-104 one more, 6 skills at goal std 0.065 one fewer),
and salad seed 100 the same with and without it. Salad's subjects each start from their
own rest place; learned on three subjects and tested on a fourth (seeds 100-102, scratch),
every test was right with and without it.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from kobo.common.config import Config

__all__ = ["LibraryConfig", "SkillsConfig"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Probability = Annotated[float, msgspec.Meta(gt=0.0, lt=1.0)]


class LibraryConfig(Config, frozen=True, kw_only=True):
    """Hyperparameters of the incremental mixture of Interaction ProMPs (Algorithm 1)."""

    # --- representation (eq. 1.1-1.3, 2.3-2.4) --------------------------------------------
    n_basis: Annotated[int, msgspec.Meta(ge=2, le=50)] = 8  # N RBFs per dimension
    basis_width: Positive = 0.5  # RBF width h in units of the centre spacing
    ridge: Annotated[float, msgspec.Meta(ge=0.0)] = 1e-6  # beta of eq. 2.3
    # "time": phase = time fraction; "arclength": equidistant spatial re-sampling (2.3.1),
    # the human phase of a sample is its arc-length fraction along the (dead-banded) human
    # path, which makes the gate blind to speed and to rests; robot weights keep the time
    # phase (the robot keeps moving while the hand rests) and each component tracks the
    # mean duration to time the response.
    phase_mode: Literal["time", "arclength"] = "arclength"
    arclength_min_step_nu: Annotated[float, msgspec.Meta(ge=0.0)] = 0.3  # dead band
    # --- personal workspace (eq. 2.15) ----------------------------------------------------
    normalised_range: Positive = 10.0  # the thesis' [0, 10]
    z_range_fraction: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.9
    start_relative: bool = True  # subtract the normalised start point (eq. 2.15)
    # --- components (eq. 2.9) -------------------------------------------------------------
    sigma_init_nu: Positive = 0.5  # std of Sigma_init on human weights
    # std of Sigma_init on robot weights: not tighter than a coupled response varies, or
    # learning's E-step (on the whole demonstration) assigns by the robot part (0.05 rad:
    # recognition 0.8 at 3 rad/m sensitivity, coupled seeds 300-302; 0.2: 1.0, and the same
    # figures on seeds 100-104)
    sigma_init_robot_rad: Positive = 0.2
    # nu_0: Sigma_init counts as this many demonstrations (see mixture.py); its share of a
    # component's covariance after n demonstrations is nu_0 / (nu_0 + n - 1).
    prior_weight: Positive = 1.0
    # Prior of the timing statistics (library.py): log-std of the speed from one
    # demonstration to the next, and of the noise on the time a progress level is reached.
    timing_speed_log_std: Positive = 0.1
    timing_noise_log_std: Positive = 0.2
    # The timing statistics read progress off the human path smoothed by a centred moving
    # mean of this many seconds (library.py): white marker noise moves the times at which
    # the dead-banded arc length of raw samples reaches a level. 0.1 s chosen on lift and
    # reach seeds 100-104 (0.05-0.3 s within 0.02 of it in the observe-1.0 ratio; 0 off).
    timing_smoothing_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.1
    # ... and count their arc length within the dead band's steps too (kobo.common.promp's
    # arclength): read at the sample completing each step, the levels' times moved with
    # where the steps fell, which one more resting sample before a motion changes (the
    # duration of a complete motion 12 % short). False: files from before it.
    timing_within_step: bool = True
    # The human phase of a sample (its arc-length fraction) and the path lengths that centre
    # a partial observation's phase window read the path smoothed the same way; the values
    # the gate and the experts fit stay the raw samples. White noise adds arc length at
    # every sample, so on raw samples a slow motion's phase is more linear in time than a
    # fast one's, and its speed leaks into the shape the gate compares (module doc).
    # 0: raw samples, as files from before it were learned.
    phase_smoothing_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.1
    floor_var_nu2: Positive = 0.05  # variance floor added to human-weight covariances
    # The same floor on the human block of the experts' covariance in eq. (2.14) at run time
    # (the response; learning keeps floor_var_nu2): see the module doc.
    response_floor_var_nu2: Positive = 0.01
    floor_var_robot_rad2: Positive = 1e-5  # variance floor on robot-weight covariances
    # --- novelty, merging, aging (Algorithm 1, eq. 2.10-2.12) -------------------------------
    novelty_p: Probability = 1e-4  # T_nov as a chi^2 tail probability (see module doc)
    merge_p: Probability = 0.05  # T_merge as a chi^2 tail probability
    # nu_p: Sigma_init's weight, in demonstrations, in the pooled within-skill gate
    # covariance of the merge test (mixture.py).
    merge_pool_prior_weight: Positive = 48.0
    merge_beta: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0  # consolidation exponent beta
    merge_min_age: Annotated[int, msgspec.Meta(ge=0)] = 3  # v_min^merge
    prune_min_support: Annotated[float, msgspec.Meta(ge=0.0)] = 1.5  # s_min
    prune_min_age: Annotated[int, msgspec.Meta(ge=1)] = 40  # v_min^del
    # --- run time (eq. 2.13-2.14) ---------------------------------------------------------
    # Sigma_o = I sigma_o of the response, eq. (2.14) (0.3 until stop 26, see the module doc)
    observation_noise_var_nu2: Positive = 0.1
    # The gate's own observation noise (evidence and "unknown" test of eq. 2.13 on a partial
    # observation; the response, eq. 2.14, has Sigma_o); 0: Sigma_o (see the module doc).
    gate_observation_noise_var_nu2: Annotated[float, msgspec.Meta(ge=0.0)] = 0.3
    # The responsibilities also weigh where a motion began (its first sample against each
    # component's start, decision.py): the gate's evidence is start-relative (eq. 2.15).
    gate_start_term: bool = True
    # The gate's evidence: the Student-t posterior predictive of each component (True) or
    # the Gaussian with the plug-in covariance (False; mixture.py).
    gate_predictive: bool = True
    # The run-time gate's covariance: "component", each component's own with the pooled one
    # as its prior (gate_pool_weight), or "shared", one within-skill covariance pooled over
    # all components (linear discriminant analysis; with gate_predictive a Student-t whose
    # scale also counts each mean's uncertainty; the default since stop 23, see the module
    # doc; mixture.py).
    gate_covariance: Literal["component", "shared"] = "shared"
    # With gate_covariance "component", nu_g > 0: the run-time gate's covariance prior is the
    # pooled within-skill covariance worth nu_g demonstrations instead of Sigma_init worth
    # nu_0 (mixture.gate_predictive); 0: off. 8 since consolidation (see the module doc).
    gate_pool_weight: Annotated[float, msgspec.Meta(ge=0.0)] = 8.0
    # Consolidation's hard re-assignment scores each demonstration under its own component
    # without it (leave-one-out, mixture.py); False: with it.
    reassign_leave_one_out: bool = True
    # Novelty on the gate and the expert (a component explains a demonstration only if both
    # accept it) and, with merge_on_expert, merging only when the expert means agree too
    # (pooled expert covariance, Sigma_init worth merge_pool_prior_weight_expert); opt-in.
    learn_on_expert: bool = False
    merge_on_expert: bool = True
    merge_pool_prior_weight_expert: Positive = 4.0
    # Try the merge at once after a new component too (not only after updates); opt-in.
    merge_new: bool = False
    # Consolidation over the absorbed demonstrations after each one (mixture.py): hard
    # re-assignment, split and merge by the BIC criterion T^2 > kappa (P + 1) log n.
    consolidate: bool = True
    consolidation_bic_scale: Positive = 1.5  # kappa: split when T^2 > kappa (P + 1) log n
    # kappa_m <= kappa: merge when T^2 < kappa_m (P + 1) log n (a band between the two keeps
    # what the last step decided; BIC's log n under-fits a singleton of a close skill).
    consolidation_merge_bic_scale: Positive = 1.0
    # The split and merge tests on the expert weights too (Q dims, human and robot): split
    # where the gate's or the expert's test says so, merge only where both agree; the
    # expert's kappa and kappa_m are consolidation_expert_scale times the gate's. The
    # expert's split also needs a gap along the split line: squared distance of the parts'
    # means over their within-part variance there (one Gaussian cut in two: 7); 0: no gap.
    # See the module doc (issue 9, stops 24-25).
    split_on_expert: bool = True
    consolidation_expert_scale: Positive = 2.0
    consolidation_expert_min_separation: Annotated[float, msgspec.Meta(ge=0.0)] = 48.0
    # The expert's merge test keeps two components apart only above this gap (one Gaussian
    # cut in two: 7; 0: always).
    consolidation_expert_merge_separation: Annotated[float, msgspec.Meta(ge=0.0)] = 7.0
    split_min_size: Annotated[int, msgspec.Meta(ge=2)] = 3  # demonstrations per part
    consolidation_rounds: Annotated[int, msgspec.Meta(ge=1)] = 4
    runtime_novelty_p: Probability = 1e-4  # "unknown" when the observation is novel for all k
    # "unknown" too when the best skill's posterior log-odds against the runner-up are below
    # this (a reject option for ambiguous motions); 0: off.
    ambiguity_log_odds: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    # Candidate phase ends: a grid on [phase_grid_min, 1]; the leading component's best is
    # refined to the vertex of the parabola through it and its neighbours.
    phase_grid_size: Annotated[int, msgspec.Meta(ge=1, le=200)] = 7
    phase_grid_min: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.1
    # In arc-length mode the phase end is the fraction of a component's path the hand has
    # covered: its 3 candidates span this relative half-width around (observed path length)
    # / (length of the component's mean path), instead of the whole grid (library.py);
    # 0: the grid.
    phase_window: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = 0.2
    max_observation_samples: Annotated[int, msgspec.Meta(ge=2)] = 30  # subsampling at run time
    trajectory_samples: Annotated[int, msgspec.Meta(ge=2)] = 50  # robot trajectory length

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.consolidation_merge_bic_scale > self.consolidation_bic_scale:
            raise ValueError(
                "consolidation_merge_bic_scale must not exceed consolidation_bic_scale "
                "(a merge the next split would undo)"
            )


class SkillsConfig(Config, frozen=True, kw_only=True):
    """The skills service (``kobo skills serve``)."""

    library_path: str = "runs/skills/library.kobo"  # persisted library (msgpack, atomic)
    demo_log_path: str = "runs/skills/demonstrations.log"  # append-only, before learning
    learn_dir: str = ""  # optional directory of demonstration CSVs learned on start
    calibration_dir: str = ""  # DIR/<subject>/calibration.csv workspaces ("" = none)
    command_sim: bool = True  # also send the robot trajectory to the sim as a command
    subjects: tuple[str, ...] = ()  # serve only these people's wrist streams; () = everyone
    # Workspace of anyone without a calibration recording (robot base frame, metres): the
    # hyperparameters live in normalised units (eq. 2.15), so raw metres would break them.
    # The default is a seated adult across the table; () serves calibrated subjects only.
    default_workspace_lower_m: tuple[float, ...] = (0.3, -0.5, 0.0)
    default_workspace_upper_m: tuple[float, ...] = (1.0, 0.55, 0.7)
    # Segmentation by speed over a window. Measured on the salad generator's marker noise
    # (1 cm, 0.2 s correlation + 2 mm white, 150 Hz): the apparent speed at rest is
    # 0.06 / 0.10 / 0.14 m/s (median / 90 % / 99 %), reaches have a median of 0.3 m/s.
    motion_start_speed_m_s: Positive = 0.2  # start when faster than this
    motion_stop_speed_m_s: Positive = 0.15  # ... and stop when slower for stop_hold_s
    # A motion begins where the hand left rest: after the last sample slower than this, at
    # most motion_lookback_s before the start (segment.py; 0 s: at the start's window).
    # 0.1 m/s: the salad noise's 90 % point at rest.
    motion_rest_speed_m_s: Positive = 0.1
    motion_lookback_s: Annotated[float, msgspec.Meta(ge=0.0)] = 1.0
    # ... the last sample of a run slower than that lasting motion_rest_hold_s: under white
    # marker noise a slow start dips below the rest speed for a sample or two (0 s: the
    # last slow sample, as before; see the module doc for where it was set).
    motion_rest_hold_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.1
    stop_hold_s: Positive = 0.25
    speed_window_s: Positive = 0.2  # speed is estimated over this window
    min_motion_s: Positive = 0.3  # shorter motions are ignored
    min_observed_s: Positive = 0.25  # first decision after this much of a motion
    decide_every_samples: Annotated[int, msgspec.Meta(ge=1)] = 15  # activation rate
    # Re-conditioning while a motion unfolds: a new revision of the robot response when the
    # conditioned goal (the last sample of the response) moved by more than
    # replan_goal_rad on some joint, or the estimated duration by replan_duration_fraction,
    # at most replan_rate_hz (on the mocap clock, so a replayed stream replans the same).
    replan_goal_rad: Positive = 0.01
    replan_duration_fraction: Positive = 0.03
    replan_rate_hz: Positive = 5.0
    max_pending_demonstrations: Annotated[int, msgspec.Meta(ge=1)] = 1000  # logged, not learned
    trajectory_stale_after_s: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    library: LibraryConfig = msgspec.field(default_factory=LibraryConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        lower, upper = self.default_workspace_lower_m, self.default_workspace_upper_m
        if len(lower) != len(upper):
            raise ValueError("default_workspace_lower_m and _upper_m must have equal length")
        if any(not hi > lo for lo, hi in zip(lower, upper, strict=True)):
            raise ValueError("default_workspace_upper_m must exceed default_workspace_lower_m")
