"""Does the robot response use the human-robot coupling? (issue 9, thesis eq. 2.14)

Data: a coupled generator of its own (not the salad one): ``--skills`` reaching skills with
their own goal regions, vias and durations; per demonstration the hand's end point varies
(``--goal-std`` metres per axis), the start jitters, the speed varies (log-std 0.1), 1 cm
marker noise at 100 Hz. The robot's handover configuration is a *linear function of the
hand's end point*, ``q_goal = Q_k + A_k (g - g_k)`` with a random sensitivity ``A_k``
(7 x 3, entries N(0, ``--sensitivity``^2) rad/m), reached with a minimum-jerk profile after
a 10 % reaction lag, plus a small smooth deviation (kinesthetic teaching is never the same).

Per ``--seeds`` seed: ``--per-skill`` training demonstrations per skill (8 as in the issue)
and ``--tests`` test ones; each test observed up to ``--observe`` of its samples. Figures
(``kobo.services.skills.evaluation``): ``robot_rmse`` (ours, conditioned), the same without
conditioning, the labeled ML ProMP baseline (same basis, ridge, covariance rule, observed
fraction, conditioning), recognition. Targets (issue 9):

- at observe 1.0: ``robot_rmse / robot_rmse_unconditioned <= 0.6`` and
  ``robot_rmse <= 1.1 x robot_rmse_labeled``;
- at observe 0.5: conditioning never worse than the prior (ratio <= 1);
- recognition correct >= 0.9, wrong <= 0.05.

``goal_separation_min_std`` is the closest two skills' goal centres apart in goal std:
below about 4 (``--goal-std 0.08``: 3.9-4.7; ``--skills 8 --seed-offset 300``: 3.9-5.3;
the default: 6.3-7.6) even a gate from the true labels errs on a few percent of the tests
of that pair, and "wrong <= 0.05" on 20-32 tests per seed is one or two of them. That is a
gate from the same 8 demonstrations per skill: one from 100 per skill (the true within-skill
spread) made no wrong answer at observe 1.0 on those rows (8 skills offset 300, 10 skills
offsets 0 and 300, 5 skills at goal std 0.08), and fewer at 0.5, so most of the wrong
answers at full observation are the covariance estimate's from 8 demonstrations in 24 dims.

Hyperparameters were chosen on seeds 100-104 of this generator and on salad seeds 100-102
(see ``kobo.services.skills.config``); the reported seeds are 0 .. seeds-1.

``--write DIR`` also writes ``DIR/train`` and ``DIR/test`` (``<label>/*.csv`` and a
``calibration.csv``) of the first seed for ``kobo skills eval``. ``--plot FILE`` draws the
robot error against the observed fraction (0.1 ... 1.0) for ours, ours without
conditioning and the labeled baseline.

Fairness: the labeled baseline is *given* each test's true label, ours must recognise it,
so a wrong answer of ours (another skill's expert conditioned) counts against the
"1.1 x labeled" check as if it were a regression error. Reported beside the checks, not
part of them: ``ratio_conditioned_prior_correct_max`` and ``ratio_labeled_correct_max``
(the two observe-1.0 ratios on the tests ours recognised correctly: the regression
alone) and ``labeled_gate_correct_min`` / ``labeled_gate_wrong_max`` (the labeled
baseline's components recognising with their own gate: what a gate from the true
labels, on the same demonstrations, achieves). ``--oracle-per-skill N`` adds
``oracle_gate_{full,half}_correct_min`` / ``..._wrong_max`` (observe 1.0 and 0.5): the
same from N fresh demonstrations per skill of the same skills (100: the within-skill
spread nearly known).

Every check is on the worst seed, as the issue's figures are per run. With ``--tests`` 4
per skill one wrong answer is 1/16 of a seed's tests at 4 skills and 1/20 at 5, so there
"wrong <= 0.05" allows none, and in ``--family lift`` (random handover configurations per
skill) one wrong answer also fails both observe-1.0 ratios. Not checks, to read the
verdict by: ``seeds_passing`` (seeds passing all five checks) and ``seeds_failing``, and
``recognition_pooled`` / ``labeled_gate_pooled`` / ``oracle_gate_pooled`` (ours, the gate
from the true labels of the same demonstrations, the one from ``--oracle-per-skill``):
correct / wrong / unknown counts pooled over the seeds at observe 1.0 ("full") and 0.5
("half"), with the wrong answers' rate and its exact (Clopper-Pearson) 95 % interval.

``--set KEY=VALUE`` overrides a ``LibraryConfig`` field (e.g. ``--set
gate_covariance=component``, the gate before stop 23).

``--family lift`` swaps the generator for one of another kind, to check that the figures do
not hold on one family only: lift-and-place arcs from a common start to goals on a table
grid (two rows), a smoothstep profile, a 20 % robot lag, 6 mm white marker noise at 60 Hz,
and no calibration (the workspace is the training demonstrations' bounding box, as ``kobo
skills eval`` takes it without a ``calibration.csv``). The robot goal is again linear in the
hand's end point. It found that the phase window of a partial observation was centred by
the length of a component's smooth mean path, about half of what the noisy samples measure
(see ``kobo.services.skills.library``), and that the response's timing, read off the raw
samples' progress, erred more than its spatial part (``timing_smoothing_s`` in
``kobo.services.skills.config``), and that the phase of raw noisy samples read a slow
motion's speed as a difference of shape (``phase_smoothing_s``).

``--family via`` (added at stop 24, after every hyperparameter was chosen, so none was
tuned on it) pairs skills that share a goal region and differ only in the path there, over
or under it (0.12 m in height; demonstrations as in the reach family, with its
calibration): the hand's end point cannot tell such a pair apart, the shape of the path
must, and at half observation only its first half is seen. Its
``goal_separation_min_std`` is near 0 by construction. ``--time-scale F`` multiplies every
skill's duration (0.4: reaches of 0.4-0.7 s) and ``--rate-hz R`` samples the
demonstrations at ``R`` Hz instead of the family's (30: a webcam tracker, 240: optical
mocap); neither changes a random draw, so the same seed gives the same skills and people.

``--family minjerk`` (stop 26) ports a generator written from the issue's text and the CSV
format alone, without reading this file; it is what found that the response under-used the
coupling. A person (shoulder 0.95 m out from the robot base, facing it, 0.72 m reach)
reaches from a start region near the hip to goal centres drawn at random at least 0.22 m
apart: minimum-jerk with a bulge, 1.1-2.4 s per skill times 0.8-1.25 per demonstration,
rests of 0.05-0.25 s before and after, start scatter 1.2 cm, goal scatter ``--goal-std``
(default 0.03 m for this family), 3 mm white sensor noise at 100 Hz. The robot goes from a
start configuration of its own per skill to ``q_goal + A (g - g_k)`` (rows of ``A`` 2.5-5
rad/m RMS, drawn per skill: ``--sensitivity`` is not used) with a minimum-jerk profile
after a lag of 0-0.25 s (scaled with the duration, ``--time-scale`` included), a joint-space
bulge and 5 mrad noise. The workspace is the person's calibration recording's (half
circles at 5 elevations, at 0.4 m and at full reach; ``Workspace.from_recording`` with
``z_range_fraction``, as ``kobo skills eval`` reads the ``calibration.csv`` that
``--write`` writes). Stop 26 chose ``observation_noise_var_nu2`` and
``response_floor_var_nu2`` on data of the original generator (seed 1 of its 12 settings;
see ``kobo.services.skills.config``). This port draws other numbers from a seed, so none
of its seeds took part; the design did.

Usage: ``.venv/bin/python benchmarks/skills_coupled.py [--quick] [--json] [--plot FILE]``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import stats
from threadpoolctl import threadpool_limits

from kobo.common.config import load_config
from kobo.common.formats import Demonstration, WristStream, write_demonstration, write_stream
from kobo.scenarios.motion import MarkerNoise, min_jerk
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.evaluation import (
    evaluate,
    labeled_library,
    observe_curve,
    observe_prefix,
)
from kobo.services.skills.library import bounding_workspace
from kobo.services.skills.normalize import Workspace

RATE_HZ = 100.0
REST_M = np.array([0.9, 0.0, 0.1])
HOME_RAD = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
WORKSPACE_M = (REST_M + np.array([-0.6, -0.5, -0.05]), REST_M + np.array([0.1, 0.5, 0.6]))


def make_skills(
    n: int, rng: np.random.Generator, sensitivity: float
) -> list[dict[str, np.ndarray]]:
    """``n`` skills: goal centre, via, duration, handover configuration and sensitivity."""
    skills = []
    # Goals on a half ring in front of the person (about 0.3 m apart for 5 skills, like
    # the salad task's objects), heights alternating low / high.
    angles = np.linspace(-0.45 * math.pi, 0.45 * math.pi, n) + rng.normal(0.0, 0.05, n)
    for k in range(n):
        radius = rng.uniform(0.38, 0.48)
        height = (0.05 if k % 2 == 0 else 0.3) + rng.uniform(0.0, 0.1)
        goal = REST_M + np.array(
            [-radius * math.cos(angles[k]), radius * math.sin(angles[k]), height]
        )
        skills.append(
            {
                "goal": goal,
                "via": rng.normal(0.0, 0.06, 3),
                "duration": np.array(rng.uniform(1.0, 1.8)),
                "q_goal": HOME_RAD + rng.normal(0.0, 0.5, 7),
                "A": rng.normal(0.0, sensitivity, (7, 3)),
            }
        )
    return skills


def coupled_demo(
    skill: dict[str, np.ndarray],
    rng: np.random.Generator,
    *,
    demo_id: str,
    subject: str,
    goal_std_m: float = 0.05,
    rate_hz: float = RATE_HZ,
) -> Demonstration:
    goal = skill["goal"] + rng.normal(0.0, goal_std_m, 3)
    start = REST_M + rng.normal(0.0, 0.01, 3)
    reach_s = float(skill["duration"]) * math.exp(rng.normal(0.0, 0.1))
    lag_s = 0.1 * reach_s
    total_s = reach_s * 1.15  # the robot finishes a little after the hand
    t = np.arange(0.0, total_s, 1.0 / rate_hz)
    s = min_jerk(np.clip(t / reach_s, 0.0, 1.0))
    via = skill["via"] * (1.0 + rng.normal(0.0, 0.1))
    human = start + np.outer(s, goal - start) + np.outer(np.sin(np.pi * s), via)
    human = human + MarkerNoise(rng, std_m=0.01, rate_hz=rate_hz).sample(t.size)
    q_goal = skill["q_goal"] + skill["A"] @ (goal - skill["goal"]) + rng.normal(0.0, 0.005, 7)
    q0 = HOME_RAD + rng.normal(0.0, 0.005, 7)
    sr = np.clip((t - lag_s) / (total_s - lag_s), 0.0, 1.0)
    wobble = np.outer(16 * sr**2 * (1 - sr) ** 2, rng.normal(0.0, 0.01, 7))
    robot = q0 + np.outer(min_jerk(sr), q_goal - q0) + wobble
    return Demonstration(
        times_s=t,
        human=human,
        human_columns=("x", "y", "z"),
        robot=robot,
        robot_columns=tuple(f"q{i}" for i in range(1, 8)),
        demo_id=demo_id,
        subject=subject,
    )


LIFT_RATE_HZ = 60.0
LIFT_START_M = np.array([0.3, -0.2, 0.9])


def make_lift_skills(
    n: int, rng: np.random.Generator, sensitivity: float
) -> list[dict[str, np.ndarray]]:
    """``--family lift``: goals on a table grid (2 rows), lift height, duration, robot."""
    skills = []
    columns = max(1, (n - 1) // 2)
    for k in range(n):
        goal = np.array([0.5 + 0.35 * (k % 2), -0.4 + 0.8 * (k // 2) / columns, 0.75])
        skills.append(
            {
                "goal": goal + rng.normal(0.0, 0.03, 3),
                "lift": np.array(rng.uniform(0.1, 0.3)),
                "duration": np.array(rng.uniform(0.8, 2.5)),
                "q_goal": rng.uniform(-1.5, 1.5, 7),
                "A": rng.normal(0.0, sensitivity, (7, 3)),
                "q0": rng.uniform(-0.5, 0.5, 7),
            }
        )
    return skills


def lift_demo(
    skill: dict[str, np.ndarray],
    rng: np.random.Generator,
    *,
    demo_id: str,
    subject: str,
    goal_std_m: float = 0.05,
    rate_hz: float = LIFT_RATE_HZ,
) -> Demonstration:
    goal = skill["goal"] + rng.normal(0.0, goal_std_m, 3)
    start = LIFT_START_M + rng.normal(0.0, 0.015, 3)
    reach_s = float(skill["duration"]) * math.exp(rng.normal(0.0, 0.12))
    total_s = 1.2 * reach_s
    t = np.arange(0.0, total_s, 1.0 / rate_hz)
    u = np.clip(t / reach_s, 0.0, 1.0)
    s = u * u * (3.0 - 2.0 * u)
    human = start + np.outer(s, goal - start)
    human[:, 2] += float(skill["lift"]) * (1.0 + rng.normal(0.0, 0.1)) * np.sin(np.pi * s)
    human = human + rng.normal(0.0, 0.006, human.shape)
    q_goal = skill["q_goal"] + skill["A"] @ (goal - skill["goal"]) + rng.normal(0.0, 0.01, 7)
    q0 = skill["q0"] + rng.normal(0.0, 0.01, 7)
    v = np.clip((t - 0.2 * reach_s) / (total_s - 0.2 * reach_s), 0.0, 1.0)
    robot = q0 + np.outer(v * v * (3.0 - 2.0 * v), q_goal - q0)
    return Demonstration(
        times_s=t,
        human=human,
        human_columns=("x", "y", "z"),
        robot=robot,
        robot_columns=tuple(f"q{i}" for i in range(1, 8)),
        demo_id=demo_id,
        subject=subject,
    )


VIA_M = 0.12  # the via family's over / under height (m)


def make_via_skills(
    n: int, rng: np.random.Generator, sensitivity: float
) -> list[dict[str, np.ndarray]]:
    """``--family via``: skills in pairs that share a goal region and differ in the path
    there, over or under (a via of +-``VIA_M`` in height), so that the hand's end point
    alone cannot tell the two apart; demonstrations as in the reach family."""
    skills = []
    n_goals = -(-n // 2)
    angles = np.linspace(-0.35 * math.pi, 0.35 * math.pi, n_goals) + rng.normal(0.0, 0.05, n_goals)
    for k in range(n):
        angle = angles[k // 2]
        goal = REST_M + np.array(
            [-0.42 * math.cos(angle), 0.42 * math.sin(angle), 0.15 + rng.uniform(0.0, 0.05)]
        )
        side = 1.0 if k % 2 == 0 else -1.0
        skills.append(
            {
                "goal": goal,
                "via": np.array([0.0, 0.0, side * VIA_M]) + rng.normal(0.0, 0.02, 3),
                "duration": np.array(rng.uniform(1.0, 1.8)),
                "q_goal": HOME_RAD + rng.normal(0.0, 0.5, 7),
                "A": rng.normal(0.0, sensitivity, (7, 3)),
            }
        )
    return skills


# --family minjerk: a port of a generator written for stop 26 from the text alone,
# without reading the three above (module doc). A person stands facing the robot and
# reaches from a rest near the hip to targets in front of them; coordinates are the robot
# base frame, the person faces -x.
MJ_SHOULDER_M = np.array([0.95, 0.0, 0.45])
MJ_REACH_M = 0.72  # the arm's full reach from the shoulder (the calibration's outer sweep)
MJ_HIP_M = MJ_SHOULDER_M + np.array([-0.22, 0.0, -0.38])  # centre of the skills' starts
MJ_SEPARATION_M = 0.22  # the least distance between two skills' goal centres
MJ_GOAL_STD_M = 0.03  # the family's goal scatter when --goal-std is not given
MJ_RATE_HZ = 100.0
# The arm's joint limits: start configurations are drawn 0.3 rad inside them, nominal goal
# configurations clipped to them (a demonstration's coupled goal may leave them slightly).
MJ_Q_LOW_RAD = np.array([-2.5, -1.6, -2.5, -2.8, -2.5, 0.3, -2.5])
MJ_Q_HIGH_RAD = np.array([2.5, 1.6, 2.5, -0.4, 2.5, 3.0, 2.5])


def arm_direction(azimuth_rad: npt.ArrayLike, elevation_rad: npt.ArrayLike) -> np.ndarray:
    """Unit vectors from the shoulder of a person facing -x, shape ``(..., 3)``: azimuth
    positive to the robot's +y, elevation positive up."""
    az, el = np.broadcast_arrays(np.asarray(azimuth_rad, float), np.asarray(elevation_rad, float))
    return np.stack([-np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1)


def minjerk_target(rng: np.random.Generator) -> np.ndarray:
    """A goal centre in front of the person, 0.35-0.62 m from the shoulder (within reach),
    +-1 rad left / right, from 0.55 rad below the shoulder to 0.25 rad above it."""
    radius_m = rng.uniform(0.35, 0.62)
    azimuth_rad = rng.uniform(-1.0, 1.0)
    elevation_rad = rng.uniform(-0.55, 0.25)
    return MJ_SHOULDER_M + radius_m * arm_direction(azimuth_rad, elevation_rad)


def make_minjerk_skills(
    n: int, rng: np.random.Generator, sensitivity: float
) -> list[dict[str, np.ndarray]]:
    """``--family minjerk``: goal centres drawn at random at least ``MJ_SEPARATION_M``
    apart, a start region near the hip, a bulge, a duration, and a robot of its own (start
    and nominal goal configurations, coupling ``A``, joint-space bulge, reaction lag).

    ``sensitivity`` is not used: the generator draws its own coupling scale, the rows of
    ``A`` with an RMS norm of 2.5-5 rad/m per skill (about 1.4-2.9 rad/m per entry, near
    ``--sensitivity``'s default 1.5), and the port keeps that design."""
    del sensitivity
    skills: list[dict[str, np.ndarray]] = []
    for _ in range(20000):
        if len(skills) == n:
            break
        goal_m = minjerk_target(rng)
        if any(np.linalg.norm(goal_m - sk["goal"]) < MJ_SEPARATION_M for sk in skills):
            continue
        start_m = MJ_HIP_M + rng.uniform([-0.06, -0.12, -0.04], [0.06, 0.12, 0.04])
        if np.linalg.norm(goal_m - start_m) < 0.2:  # a reach, not a twitch
            continue
        # The bulge at mid-motion: a random direction across the straight path.
        across = np.cross(goal_m - start_m, rng.normal(size=3))
        via_m = across / np.linalg.norm(across) * rng.uniform(0.03, 0.12)
        duration_s = rng.uniform(1.1, 2.4)
        q_start_rad = rng.uniform(MJ_Q_LOW_RAD + 0.3, MJ_Q_HIGH_RAD - 0.3)
        q_goal_rad = np.clip(q_start_rad + rng.uniform(-1.2, 1.2, 7), MJ_Q_LOW_RAD, MJ_Q_HIGH_RAD)
        a_rad_per_m = rng.normal(size=(7, 3))
        a_rad_per_m *= rng.uniform(2.5, 5.0) / np.sqrt((a_rad_per_m**2).sum(axis=1).mean())
        skills.append(
            {
                "goal": goal_m,
                "start": start_m,
                "via": via_m,
                "duration": np.array(duration_s),
                "q0": q_start_rad,
                "q_goal": q_goal_rad,
                "A": a_rad_per_m,
                "q_via": rng.normal(0.0, 0.15, 7),
                # The robot starts 0-0.25 s after the hand; kept as a fraction of the
                # duration so that --time-scale stretches it too (and the robot's own
                # reach, duration minus lag, stays positive at any scale).
                "lag": np.array(rng.uniform(0.0, 0.25) / duration_s),
            }
        )
    if len(skills) < n:
        raise SystemExit(f"--family minjerk: cannot place {n} goals {MJ_SEPARATION_M} m apart")
    return skills


def minjerk_demo(
    skill: dict[str, np.ndarray],
    rng: np.random.Generator,
    *,
    demo_id: str,
    subject: str,
    goal_std_m: float = MJ_GOAL_STD_M,
    rate_hz: float = MJ_RATE_HZ,
) -> Demonstration:
    # The person rests 0.05-0.25 s before and after the reach (the recording is not cut at
    # the motion's ends) and moves at 0.8-1.25 x the skill's duration.
    speed_scale = rng.uniform(0.8, 1.25)
    reach_s = float(skill["duration"]) * speed_scale
    rest_before_s = rng.uniform(0.05, 0.25)
    rest_after_s = rng.uniform(0.05, 0.25)
    total_s = rest_before_s + reach_s + rest_after_s
    t = np.arange(round(total_s * rate_hz) + 1) / rate_hz
    start_m = skill["start"] + rng.normal(0.0, 0.012, 3)
    end_m = skill["goal"] + rng.normal(0.0, goal_std_m, 3)
    via_m = skill["via"] * rng.uniform(0.7, 1.3) + rng.normal(0.0, 0.01, 3)
    s = min_jerk((t - rest_before_s) / reach_s)  # clipped: still during the rests
    human = start_m + np.outer(s, end_m - start_m) + np.outer(np.sin(np.pi * s) ** 2, via_m)
    human = human + rng.normal(0.0, 0.003, human.shape)  # white sensor noise
    # The robot: its goal linear in where the hand ended, reached with its own minimum-jerk
    # profile that starts after the lag and ends with the hand.
    q_start_rad = skill["q0"] + rng.normal(0.0, 0.01, 7)
    q_goal_rad = skill["q_goal"] + skill["A"] @ (end_m - skill["goal"])
    lag_s = float(skill["lag"]) * reach_s
    sr = min_jerk((t - rest_before_s - lag_s) / (reach_s - lag_s))
    robot = (
        q_start_rad
        + np.outer(sr, q_goal_rad - q_start_rad)
        + np.outer(np.sin(np.pi * sr) ** 2, skill["q_via"])
    )
    robot = robot + rng.normal(0.0, 0.005, robot.shape)
    return Demonstration(
        times_s=t,
        human=human,
        human_columns=("x", "y", "z"),
        robot=robot,
        robot_columns=tuple(f"q{i}" for i in range(1, 8)),
        demo_id=demo_id,
        subject=subject,
    )


def minjerk_calibration(
    rng: np.random.Generator, rate_hz: float = MJ_RATE_HZ
) -> tuple[np.ndarray, np.ndarray]:
    """The person's calibration recording, times ``(T,)`` s and wrist ``(T, 3)`` m: half
    circles (+-1.45 rad, 2.5 s each) at 5 elevations from -0.8 to 0.6 rad, at 0.4 m and at
    full reach, with the demonstrations' 3 mm sensor noise. Always at 100 Hz, as the
    generator records it, whatever ``--rate-hz`` (that is the demonstrations')."""
    times_s: list[np.ndarray] = []
    points_m: list[np.ndarray] = []
    t0_s = 0.0
    for elevation_rad in np.linspace(-0.8, 0.6, 5):
        for radius_m in (0.4, MJ_REACH_M):
            azimuth_rad = np.linspace(-1.45, 1.45, int(2.5 * rate_hz))
            sweep_m = MJ_SHOULDER_M + radius_m * arm_direction(azimuth_rad, elevation_rad)
            points_m.append(sweep_m + rng.normal(0.0, 0.003, sweep_m.shape))
            times_s.append(t0_s + np.arange(azimuth_rad.size) / rate_hz)
            t0_s = float(times_s[-1][-1]) + 1.0 / rate_hz
    return np.concatenate(times_s), np.vstack(points_m)


FAMILIES = {
    "reach": (make_skills, coupled_demo),
    "lift": (make_lift_skills, lift_demo),
    "via": (make_via_skills, coupled_demo),
    "minjerk": (make_minjerk_skills, minjerk_demo),
}
CALIBRATED = ("reach", "via")  # families recorded with a calibration (the reach workspace)
# Families with a calibration recording of their own (the workspace read from it as kobo
# skills eval reads calibration.csv).
RECORDINGS: dict[str, Callable[[np.random.Generator], tuple[np.ndarray, np.ndarray]]] = {
    "minjerk": minjerk_calibration
}
SAMPLE_RATE_HZ = {"reach": RATE_HZ, "lift": LIFT_RATE_HZ, "via": RATE_HZ, "minjerk": MJ_RATE_HZ}
GOAL_STD_M = {"minjerk": MJ_GOAL_STD_M}  # --goal-std when not given; the others' 0.05
SkillsOf = Callable[[int, np.random.Generator, float], list[dict[str, np.ndarray]]]
DemoOf = Callable[..., Demonstration]


def generator(
    family: str, time_scale: float = 1.0, rate_hz: float | None = None
) -> tuple[SkillsOf, DemoOf]:
    """The family's skill and demonstration makers, every skill's duration scaled by
    ``time_scale`` (``--time-scale``) and the demonstrations sampled at ``rate_hz``
    (``--rate-hz``; default: the family's). Neither changes a random draw."""
    skills_of, demo_of = FAMILIES[family]
    rate = SAMPLE_RATE_HZ[family] if rate_hz is None else rate_hz

    def skills(n: int, rng: np.random.Generator, sensitivity: float) -> list[dict[str, np.ndarray]]:
        out = skills_of(n, rng, sensitivity)
        if time_scale != 1.0:
            for skill in out:
                skill["duration"] = skill["duration"] * time_scale
        return out

    def demo(skill: dict[str, np.ndarray], rng: np.random.Generator, **kw: Any) -> Demonstration:
        return demo_of(skill, rng, rate_hz=rate, **kw)

    return skills, demo


def dataset(
    seed: int,
    n_skills: int,
    per_skill: int,
    tests: int,
    sensitivity: float,
    goal_std_m: float,
    family: str = "reach",
    time_scale: float = 1.0,
    rate_hz: float | None = None,
) -> tuple[list[tuple[str, Demonstration]], list[tuple[str, Demonstration]]]:
    skills_of, demo_of = generator(family, time_scale, rate_hz)
    skill_rng, data_rng = np.random.default_rng(seed).spawn(2)
    skills = skills_of(n_skills, skill_rng, sensitivity)
    train: list[tuple[str, Demonstration]] = []
    test: list[tuple[str, Demonstration]] = []
    for k, skill in enumerate(skills):
        label = f"skill{k}"
        for i in range(per_skill + tests):
            d = demo_of(skill, data_rng, demo_id=f"{label}/{i}", subject="p", goal_std_m=goal_std_m)
            (train if i < per_skill else test).append((label, d))
    return train, test


def oracle_recognition(
    seed: int,
    args: argparse.Namespace,
    config: LibraryConfig,
    test: list[tuple[str, Demonstration]],
    workspaces: dict[str, Workspace],
) -> list[dict[str, int]]:
    """Correct / wrong / unknown counts at observe 1.0 and 0.5 of a gate from the true labels
    built from ``--oracle-per-skill`` fresh demonstrations of the same skills (the
    within-skill spread nearly known, unlike from 8)."""
    skills_of, demo_of = generator(args.family, args.time_scale, args.rate_hz)
    skills = skills_of(args.skills, np.random.default_rng(seed).spawn(2)[0], args.sensitivity)
    rng = np.random.default_rng([seed, 1])  # not the dataset's draws
    demos = [
        (f"skill{k}", demo_of(sk, rng, demo_id=f"o{k}/{i}", subject="p", goal_std_m=args.goal_std))
        for k, sk in enumerate(skills)
        for i in range(args.oracle_per_skill)
    ]
    lib, ids = labeled_library(demos, config, workspaces)
    out = []
    for fraction in (1.0, 0.5):
        counts = dict.fromkeys(("correct", "wrong", "unknown"), 0)
        for label, d in test:
            t, h = observe_prefix(d, fraction)
            dec = lib.decide(t, h, d.subject, complete=t.size == d.times_s.size)
            if dec.state == "unknown":
                counts["unknown"] += 1
            else:
                counts["correct" if dec.component_id == ids[label] else "wrong"] += 1
        out.append(counts)
    return out


def pooled_recognition(per_seed: list[list[dict[str, int]]]) -> dict[str, dict[str, object]]:
    """Counts ``[seed][full, half]`` pooled over the seeds, at observe 1.0 ("full") and 0.5
    ("half"), with the wrong answers' rate and its exact (Clopper-Pearson) 95 % interval."""
    out: dict[str, dict[str, object]] = {}
    for i, name in enumerate(("full", "half")):
        c = {k: sum(seed[i][k] for seed in per_seed) for k in ("correct", "wrong", "unknown")}
        n = sum(c.values())
        w = c["wrong"]
        lo = float(stats.beta.ppf(0.025, w, n - w + 1)) if w > 0 else 0.0
        hi = float(stats.beta.ppf(0.975, w + 1, n - w)) if w < n else 1.0
        out[name] = {
            "tests": n,
            **c,
            "wrong_rate": w / n if n else math.nan,
            "wrong_rate_95": [lo, hi],
        }
    return out


CHECKS = (
    "observe 1.0: robot_rmse / unconditioned <= 0.6",
    "observe 1.0: robot_rmse <= 1.1 x labeled",
    "observe 0.5: conditioned <= prior",
    "recognition correct >= 0.9",
    "recognition wrong <= 0.05",
)


def ratio(r: dict[str, Any], a: str, b: str) -> float:
    """``r[a] / r[b]`` of one seed's results; NaN when either is missing (no decided test)."""
    return float(r[a] / r[b]) if r[a] is not None and r[b] else math.nan


def seed_checks(full: dict[str, Any], half: dict[str, Any]) -> dict[str, bool]:
    """Issue 9's five checks on one seed's results at observe 1.0 and 0.5."""
    return {
        CHECKS[0]: ratio(full, "robot_rmse", "robot_rmse_unconditioned") <= 0.6,
        CHECKS[1]: ratio(full, "robot_rmse", "robot_rmse_labeled") <= 1.1,
        CHECKS[2]: ratio(half, "robot_rmse", "robot_rmse_unconditioned") <= 1.0,
        CHECKS[3]: min(full["overall"]["correct"], half["overall"]["correct"]) >= 0.9,
        CHECKS[4]: max(full["overall"]["wrong"], half["overall"]["wrong"]) <= 0.05,
    }


def goal_separation(
    seed: int, n_skills: int, sensitivity: float, goal_std_m: float, family: str = "reach"
) -> float:
    """The closest two skills' goal centres apart, in units of the goal std (per axis).

    Two isotropic Gaussians of hand end points that far apart are told apart from the end
    point alone with error Phi(-sep / 2) at best (2 % at 4, 7 % at 3): below about 4 a
    "wrong" answer at the 0.05 limit is the data's ambiguity, not the estimator's."""
    skills = FAMILIES[family][0](n_skills, np.random.default_rng(seed).spawn(2)[0], sensitivity)
    goals = np.array([sk["goal"] for sk in skills])
    d = np.linalg.norm(goals[:, None] - goals[None], axis=2)
    return float(d[np.triu_indices(n_skills, 1)].min() / goal_std_m)


def workspace() -> Workspace:
    lo, hi = WORKSPACE_M
    return Workspace(tuple(float(x) for x in lo), tuple(float(x) for x in hi))


def calibration_recording(family: str, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The family's own calibration recording at ``seed`` (times s, wrist m), or None."""
    record = RECORDINGS.get(family)
    # A stream of its own: neither the skills' nor the demonstrations' draws (nor the
    # oracle's, [seed, 1]), so adding it moved no other figure.
    return None if record is None else record(np.random.default_rng([seed, 2]))


def write_dirs(
    root: Path,
    train: list[tuple[str, Demonstration]],
    test: list[tuple[str, Demonstration]],
    calibrated: bool = True,
    recording: tuple[np.ndarray, np.ndarray] | None = None,
) -> None:
    lo, hi = WORKSPACE_M
    corners = np.array([lo, hi, [lo[0], hi[1], lo[2]], [hi[0], lo[1], hi[2]]])
    # calibration.csv: the workspace box's corners (eq. 2.15 takes min / max, z at 90 %
    # of a range whose top is stretched by 1/0.9).
    corners[:, 2] = np.where(corners[:, 2] > lo[2], lo[2] + (hi[2] - lo[2]) / 0.9, lo[2])
    for name, items in (("train", train), ("test", test)):
        folder = root / name
        if recording is not None:  # the family's own recording, as it was recorded
            write_stream(folder / "calibration.csv", WristStream(*recording))
        elif calibrated:
            write_stream(folder / "calibration.csv", WristStream(np.arange(4) / 10.0, corners))
        for label, d in items:
            write_demonstration(folder / label / f"{d.demo_id.split('/')[-1]}.csv", d)


def run(args: argparse.Namespace, config: LibraryConfig) -> dict[str, object]:
    rows = []
    curve_rows = []
    oracle: list[list[dict[str, int]]] = []
    first = args.seed_offset
    for seed in range(first, first + args.seeds):
        train, test = dataset(
            seed, args.skills, args.per_skill, args.tests, args.sensitivity, args.goal_std,
            args.family, args.time_scale, args.rate_hz,
        )  # fmt: skip
        # lift: no calibration, the training bounding box (as kobo skills eval without one);
        # minjerk: its calibration.csv's, read as kobo skills eval reads it.
        recording = calibration_recording(args.family, seed)
        if recording is not None:
            recorded = Workspace.from_recording(
                recording[1], z_range_fraction=config.z_range_fraction
            )
            ws = {"p": recorded}
        else:
            ws = {
                "p": workspace()
                if args.family in CALIBRATED
                else bounding_workspace([d for _, d in train])
            }
        full = evaluate(train, test, config, observe=1.0, seed=seed, workspaces=ws)
        half = evaluate(train, test, config, observe=0.5, seed=seed, workspaces=ws)
        rows.append((full, half))
        if args.oracle_per_skill:
            oracle.append(oracle_recognition(seed, args, config, test, ws))
        if args.plot:
            fr = [round(0.1 * i, 1) for i in range(1, 11)]
            curve_rows.append(observe_curve(train, test, fr, config, seed=seed, workspaces=ws))
        if seed == first and args.write:
            write_dirs(
                args.write, train, test, calibrated=args.family in CALIBRATED, recording=recording
            )

    def mean(key: str, which: int) -> float:
        vals = [r[which][key] for r in rows if r[which][key] is not None]
        return float(np.mean(vals)) if vals else math.nan

    def ratios(which: int, a: str, b: str) -> list[float]:
        return [x for r in rows if not math.isnan(x := ratio(r[which], a, b))]

    out: dict[str, object] = {
        "family": args.family,
        "time_scale": args.time_scale,
        "rate_hz": SAMPLE_RATE_HZ[args.family] if args.rate_hz is None else args.rate_hz,
        "seeds": args.seeds,
        "per_skill": args.per_skill,
        "robot_rmse": mean("robot_rmse", 0),
        "robot_rmse_unconditioned": mean("robot_rmse_unconditioned", 0),
        "robot_rmse_labeled": mean("robot_rmse_labeled", 0),
        "ratio_conditioned_prior_max": max(ratios(0, "robot_rmse", "robot_rmse_unconditioned")),
        "ratio_labeled_max": max(ratios(0, "robot_rmse", "robot_rmse_labeled")),
        "half_ratio_conditioned_prior_max": max(
            ratios(1, "robot_rmse", "robot_rmse_unconditioned")
        ),
        "correct_min": min(
            min(r[0]["overall"]["correct"], r[1]["overall"]["correct"]) for r in rows
        ),
        "wrong_max": max(max(r[0]["overall"]["wrong"], r[1]["overall"]["wrong"]) for r in rows),
        "components_mean": float(np.mean([r[0]["components"] for r in rows])),
        # Not checks (see the module doc): recognition and regression apart.
        "ratio_conditioned_prior_correct_max": max(
            ratios(0, "robot_rmse_correct", "robot_rmse_unconditioned_correct"), default=math.nan
        ),
        "ratio_labeled_correct_max": max(
            ratios(0, "robot_rmse_correct", "robot_rmse_labeled_correct"), default=math.nan
        ),
        "labeled_gate_correct_min": min(
            min(r[0]["labeled_gate"]["correct"], r[1]["labeled_gate"]["correct"]) for r in rows
        ),
        "labeled_gate_wrong_max": max(
            max(r[0]["labeled_gate"]["wrong"], r[1]["labeled_gate"]["wrong"]) for r in rows
        ),
        "goal_separation_min_std": min(
            goal_separation(seed, args.skills, args.sensitivity, args.goal_std, args.family)
            for seed in range(first, first + args.seeds)
        ),
    }
    # A check passes when it passes on every seed (on the worst seed's figure above).
    per_seed = [seed_checks(full, half) for full, half in rows]
    checks = {name: all(c[name] for c in per_seed) for name in CHECKS}
    # Not checks (module doc): how many seeds pass all five, and the recognition pooled.
    verdicts = [all(c.values()) for c in per_seed]
    out["seeds_passing"] = sum(verdicts)
    out["seeds_failing"] = [first + i for i, ok in enumerate(verdicts) if not ok]
    out["recognition_pooled"] = pooled_recognition(
        [[r[0]["overall_counts"], r[1]["overall_counts"]] for r in rows]
    )
    out["labeled_gate_pooled"] = pooled_recognition(
        [[r[0]["labeled_gate_counts"], r[1]["labeled_gate_counts"]] for r in rows]
    )
    for i, name in enumerate(("full", "half") if oracle else ()):
        out[f"oracle_gate_{name}_correct_min"] = min(
            o[i]["correct"] / sum(o[i].values()) for o in oracle
        )
        out[f"oracle_gate_{name}_wrong_max"] = max(
            o[i]["wrong"] / sum(o[i].values()) for o in oracle
        )
    if oracle:
        out["oracle_gate_pooled"] = pooled_recognition(oracle)
    out["checks"] = {k: bool(v) for k, v in checks.items()}
    out["pass"] = all(checks.values())
    if args.plot:
        out["curve"] = _curve(curve_rows)
        plot(out["curve"], args.plot)  # type: ignore[arg-type]
    return out


def _curve(curve_rows: list[list[dict[str, object]]]) -> list[dict[str, float]]:
    out = []
    for i in range(len(curve_rows[0])):
        entry: dict[str, float] = {"observe": float(curve_rows[0][i]["observe"])}  # type: ignore[arg-type]
        for key in ("robot_rmse", "robot_rmse_unconditioned", "robot_rmse_labeled"):
            vals = [r[i][key] for r in curve_rows if r[i][key] is not None]
            entry[key] = float(np.mean(vals)) if vals else math.nan  # type: ignore[arg-type]
        out.append(entry)
    return out


def plot(curve: list[dict[str, float]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [c["observe"] for c in curve]
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    ax.plot(x, [c["robot_rmse"] for c in curve], "o-", label="ours (conditioned, eq. 2.14)")
    ax.plot(
        x, [c["robot_rmse_unconditioned"] for c in curve], "s--", label="ours without conditioning"
    )
    ax.plot(
        x, [c["robot_rmse_labeled"] for c in curve], "^:", label="labeled ML ProMP (conditioned)"
    )
    ax.set_xlabel("observed fraction of the human motion")
    ax.set_ylabel("robot joint RMSE (rad)")
    ax.set_ylim(bottom=0.0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("robot response error vs observed fraction (coupled generator)", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--skills", type=int, default=5)
    parser.add_argument("--per-skill", type=int, default=8)
    parser.add_argument("--tests", type=int, default=4)
    parser.add_argument(
        "--sensitivity", type=float, default=1.5, help="rad/m (not used by --family minjerk)"
    )
    parser.add_argument(
        "--goal-std", type=float, default=None, help="m per axis (default 0.05; minjerk 0.03)"
    )
    parser.add_argument(
        "--family", choices=sorted(FAMILIES), default="reach", help="generator (module doc)"
    )
    parser.add_argument(
        "--time-scale", type=float, default=1.0, help="every skill's duration times F"
    )
    parser.add_argument(
        "--rate-hz", type=float, default=None, help="sample rate (default: the family's)"
    )
    parser.add_argument("--write", type=Path, default=None)
    parser.add_argument("--plot", type=Path, default=None)
    parser.add_argument(
        "--seed-offset", type=int, default=0, help="first seed (tuning: 100; reported: 0)"
    )
    parser.add_argument(
        "--oracle-per-skill",
        type=int,
        default=0,
        help="also recognise with a gate from the true labels of N fresh demos per skill",
    )
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="LibraryConfig key=value"
    )
    args = parser.parse_args()
    if args.seeds is None:
        args.seeds = 2 if args.quick else 5
    if args.goal_std is None:
        args.goal_std = GOAL_STD_M.get(args.family, 0.05)
    rate = 1.0 if args.rate_hz is None else args.rate_hz
    for flag, value in (("--time-scale", args.time_scale), ("--rate-hz", rate)):
        if not (math.isfinite(value) and value > 0.0):
            parser.error(f"{flag} must be a positive number, got {value}")
    with threadpool_limits(1):
        out = run(args, load_config(LibraryConfig, None, args.overrides))
    sensitivity = (
        "not used (rows of A 2.5-5 rad/m)"
        if args.family == "minjerk"
        else f"{args.sensitivity} rad/m"
    )
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"coupled generator ({args.family}), {args.seeds} seeds x {args.skills} skills, "
            f"{args.per_skill} train + {args.tests} test per skill, sensitivity "
            f"{sensitivity}, goal std {args.goal_std} m, durations x "
            f"{args.time_scale}, {out['rate_hz']} Hz"
        )
        print(
            f"  observe 1.0: robot RMSE {out['robot_rmse']:.4f} rad conditioned, "
            f"{out['robot_rmse_unconditioned']:.4f} prior, {out['robot_rmse_labeled']:.4f} labeled"
        )
        print(f"  components {out['components_mean']:.1f} (true {args.skills})")
        if "oracle_gate_full_correct_min" in out:
            print(
                f"  a gate from the true labels of {args.oracle_per_skill} demonstrations per "
                f"skill (worst seed): correct / wrong {out['oracle_gate_full_correct_min']:.3f}"
                f" / {out['oracle_gate_full_wrong_max']:.3f} at observe 1.0, "
                f"{out['oracle_gate_half_correct_min']:.3f} / "
                f"{out['oracle_gate_half_wrong_max']:.3f} at 0.5"
            )
        print(
            f"  not checked: on the tests ours recognised, "
            f"{out['ratio_conditioned_prior_correct_max']:.3f} x prior and "
            f"{out['ratio_labeled_correct_max']:.3f} x labeled (worst seed); a gate from the "
            f"true labels: correct {out['labeled_gate_correct_min']:.3f}, wrong "
            f"{out['labeled_gate_wrong_max']:.3f}"
        )
        print(
            f"  closest goals {out['goal_separation_min_std']:.1f} goal std apart "
            "(below ~4 the end point alone is ambiguous at the 0.05 level)"
        )
        targets = {
            "observe 1.0: robot_rmse / unconditioned <= 0.6": out["ratio_conditioned_prior_max"],
            "observe 1.0: robot_rmse <= 1.1 x labeled": out["ratio_labeled_max"],
            "observe 0.5: conditioned <= prior": out["half_ratio_conditioned_prior_max"],
            "recognition correct >= 0.9": out["correct_min"],
            "recognition wrong <= 0.05": out["wrong_max"],
        }
        for name, value in targets.items():
            word = "PASS" if out["checks"][name] else "FAIL"  # type: ignore[index]
            print(f"  {word} {name}: worst seed {value:.3f}")
        print(
            f"  not checked: seeds passing every check {out['seeds_passing']}/{args.seeds}"
            f" (failing: {out['seeds_failing'] or 'none'}); wrong answers pooled over the seeds:"
        )
        pools = {"ours": "recognition_pooled", "gate from the true labels": "labeled_gate_pooled"}
        if "oracle_gate_pooled" in out:
            pools[f"gate from {args.oracle_per_skill} per skill"] = "oracle_gate_pooled"
        for who, key in pools.items():
            cells = []
            for name, observe in (("full", "1.0"), ("half", "0.5")):
                p = out[key][name]  # type: ignore[index]
                lo, hi = p["wrong_rate_95"]
                cells.append(
                    f"{p['wrong']}/{p['tests']} at {observe} ({100 * lo:.1f}-{100 * hi:.1f} %)"
                )
            print(f"    {who}: {', '.join(cells)}")
        if args.plot:
            print(f"  plot: {args.plot}")
    return 0 if out["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
