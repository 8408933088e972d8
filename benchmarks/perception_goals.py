"""Learned motion goals vs the true goals of the pick-and-place task (thesis table 3.1, R4).

For several seeds a pick-and-place wrist stream (thesis fig. 3.5: goals D, E, B, C; 10
task repetitions ~ 100 s at 150 Hz) is generated with 1 cm marker noise, and goals are
learned online. Per true goal the error is the distance to the nearest learned goal; the
table gives mean +- std and max over seeds, in cm, for:

- ours: online, K unknown (zero-velocity points -> incremental GMM, eq. 3.9-3.11);
- batch EM: scikit-learn's GaussianMixture on all the same zero-velocity points at once,
  K chosen by BIC over 2..7 (an offline reference that sees the whole recording);
- unsmoothed: the same pipeline with a two-sample finite-difference speed (the naive
  velocity estimate the smoothing replaces).

Two noise models: the generator's marker noise (1 cm, mostly slow drift, 2 mm white) and
i.i.d. white 1 cm noise. Pass criterion (R4): every goal of "ours" within 5 cm.

    .venv/bin/python benchmarks/perception_goals.py [--quick] [--seeds N]
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import msgspec
import numpy as np
import numpy.typing as npt
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits

from kobo.bench.report import Report
from kobo.scenarios.motion import MarkerNoise, StreamSampler
from kobo.scenarios.pickplace import GOALS, LAYOUT, PickPlaceHuman
from kobo.services.perception import Perception, TrackerConfig
from kobo.services.perception.config import ZeroVelocityConfig

Array = npt.NDArray[np.float64]
TRUE_GOALS: dict[str, Array] = LAYOUT.goals()


def stream(seed: int, duration_s: float, white: bool) -> tuple[Array, Array]:
    gen = np.random.default_rng(seed)
    motion_rng, noise_rng = gen.spawn(2)
    human = PickPlaceHuman(motion_rng)
    noise = MarkerNoise(noise_rng, std_m=0.01, white_std_m=0.01 if white else 0.002)
    sampled = StreamSampler(noise).collect(human.segments(), duration_s)
    return sampled.stream.times_s, sampled.stream.positions_m


def run(config: TrackerConfig, times: Array, positions: Array) -> tuple[Perception, list[Array]]:
    tracker = Perception(config)
    points: list[Array] = []
    for t, x in zip(times.tolist(), positions, strict=True):
        u = tracker.update(t, x)
        if u.zero_velocity_point_m is not None:
            points.append(u.zero_velocity_point_m)
    return tracker, points


def errors_of(means: Array) -> dict[str, float]:
    """Per true goal: distance (cm) to the nearest learned mean (inf with none)."""
    if means.shape[0] == 0:
        return {g: math.inf for g in GOALS}
    return {g: 100.0 * float(np.min(np.linalg.norm(means - TRUE_GOALS[g], axis=1))) for g in GOALS}


def ours(config: TrackerConfig) -> Callable[[Array, Array, int], tuple[dict[str, float], int]]:
    def method(times: Array, positions: Array, seed: int) -> tuple[dict[str, float], int]:
        tracker, _ = run(config, times, positions)
        snap = tracker.goals
        established = snap.means_m[snap.supports >= config.goals.min_support]
        return errors_of(established), int(established.shape[0])

    return method


def batch_em(times: Array, positions: Array, seed: int) -> tuple[dict[str, float], int]:
    """Offline EM on all zero-velocity points, K chosen by BIC over 2..7."""
    _, points = run(TrackerConfig(), times, positions)
    x = np.array(points)
    fits = [
        GaussianMixture(k, covariance_type="full", n_init=3, random_state=seed).fit(x)
        for k in range(2, min(8, len(x)))
    ]
    best = min(fits, key=lambda g: float(g.bic(x)))
    return errors_of(np.asarray(best.means_)), int(best.n_components)


def fmt(values: list[float]) -> str:
    finite = [v for v in values if math.isfinite(v)]
    if len(finite) < len(values):
        return f"{'missed ' + str(len(values) - len(finite)):>20}"
    return f"{np.mean(finite):5.1f} +- {np.std(finite):3.1f} (max {max(finite):4.1f})"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--duration-s", type=float, default=100.0)
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("perception_goals", json_output=args.json)
    seeds = range(3 if args.quick else args.seeds)
    duration = 40.0 if args.quick else args.duration_s
    unsmoothed = msgspec.structs.replace(
        TrackerConfig(),
        zero_velocity=ZeroVelocityConfig(window_s=1.5 / 150.0, min_window_samples=2),
    )
    methods = {
        "ours (online, K unknown)": ours(TrackerConfig()),
        "batch EM, K by BIC (offline)": batch_em,
        "unsmoothed speed (naive)": ours(unsmoothed),
    }
    report.out(
        f"learned goals vs true goals: pick-and-place, {len(seeds)} seeds x {duration:.0f} s "
        "at 150 Hz, 1 cm marker noise; error [cm] mean +- std (max) over seeds"
    )
    worst = 0.0
    with threadpool_limits(1):
        for white in (False, True):
            errors: dict[str, dict[str, list[float]]] = {
                name: {g: [] for g in GOALS} for name in methods
            }
            counts: dict[str, list[int]] = {name: [] for name in methods}
            cost: dict[str, float] = dict.fromkeys(methods, 0.0)
            frames = 0
            for seed in seeds:
                times, positions = stream(seed, duration, white)
                frames += len(times)
                for name, method in methods.items():
                    start = time.perf_counter()
                    errs, k = method(times, positions, seed)
                    cost[name] += time.perf_counter() - start
                    counts[name].append(k)
                    for g in GOALS:
                        errors[name][g].append(errs[g])
            label = "i.i.d. white 1 cm" if white else "generator (1 cm drift + 2 mm white)"
            report.out(f"\nnoise: {label}")
            report.out(f"{'goal':<10}" + "".join(f"{name:>34}" for name in methods))
            for g in GOALS:
                report.out(
                    f"{'goal ' + g:<10}" + "".join(f"{fmt(errors[n][g]):>34}" for n in methods)
                )
            report.out(
                f"{'goals K':<10}"
                + "".join(
                    f"{f'{np.mean(c):.1f} (min {min(c)}, max {max(c)})':>34}"
                    for c in counts.values()
                )
            )
            report.out(
                f"{'us/frame':<10}"
                + "".join(
                    f"{'-' if n.startswith('batch') else f'{1e6 * cost[n] / frames:.1f}':>34}"
                    for n in methods
                )
            )
            for g in GOALS:
                worst = max(worst, *errors["ours (online, K unknown)"][g])
    report.figure("worst_goal_error_cm", worst)
    report.target("R4 worst goal error of ours (all seeds, goals)", worst, "<", 5.0, "cm")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
