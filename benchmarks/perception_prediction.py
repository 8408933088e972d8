"""How well belief and particles anticipate the person (thesis section 3.2.3, fig. 3.7 b).

As in the thesis' first mode, the model is learned from a recording of the task without
the robot (``--train-s`` of pick-and-place, 1 cm marker noise), then evaluated on a fresh
recording of the same person (other seed). Figures per reach of the evaluation stream:

- belief: share of reach time in which the most likely goal is the reach's true goal, and
  the share of the path after which it stays right (median, p90);
- prediction: every 0.1 s, M = 50 particles x S = 20 steps of 0.05 s; at horizons 0.25,
  0.5 and 1.0 s the distance from the true (noise-free) wrist position to the nearest
  particle (median, p90) and the share of true positions within 10 cm of some particle.

Baselines in the same run: belief = the goal nearest to the wrist; prediction = constant
velocity extrapolation with the same particle noise (the tracker with no goals).

    .venv/bin/python benchmarks/perception_prediction.py [--quick] [--seeds N]
"""

from __future__ import annotations

import argparse

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from kobo.bench.report import Report
from kobo.scenarios.motion import Segment
from kobo.scenarios.pickplace import GOALS, pickplace_stream
from kobo.services.perception import Perception, TrackerConfig
from kobo.services.perception.config import ZeroVelocityConfig

Array = npt.NDArray[np.float64]
HORIZONS_S = (0.25, 0.5, 1.0)
PREDICT_EVERY = 15  # frames (0.1 s at 150 Hz)
M, S, DT = 50, 20, 0.05


def evaluate(seed: int, train_s: float, test_s: float) -> dict[str, list[float]]:
    train = pickplace_stream(seed, train_s).sampled.stream
    learner = Perception(TrackerConfig(seed=seed))
    for t, x in zip(train.times_s.tolist(), train.positions_m, strict=True):
        learner.update(t, x)
    ours = Perception(TrackerConfig(seed=seed))
    ours.restore(learner.state())
    # never a zero-velocity point -> never a goal -> constant-velocity particles
    no_stops = ZeroVelocityConfig(min_duration_s=1e9)
    cv = Perception(TrackerConfig(seed=seed, zero_velocity=no_stops))
    scenario = pickplace_stream(10_000 + seed, test_s)
    stream, clean = scenario.sampled.stream, scenario.sampled.clean_positions_m
    times = stream.times_s
    goal_ids = ours.goal_ids
    means = ours.goals.means_m
    # which learned goal is each true goal (nearest mean)
    true_id = {
        g: goal_ids[int(np.argmin(np.linalg.norm(means - p, axis=1)))]
        for g, p in scenario.goals_m.items()
    }
    reach_of = np.full(len(times), -1)
    reaches = [s for s in scenario.sampled.segments if isinstance(s, Segment)]
    labels: list[str] = []
    for seg in reaches:
        if seg.kind == "reach":
            inside = (times >= seg.t_start_s) & (times < seg.t_end_s)
            reach_of[inside] = len(labels)
            labels.append(seg.label)
    out: dict[str, list[float]] = {
        k: [] for k in ("ours_right", "near_right", "ours_settle", "near_settle")
    }
    for name in ("ours", "cv"):
        for h in HORIZONS_S:
            out[f"{name}_d{h}"] = []
    ml_ours = np.full(len(times), -1)
    ml_near = np.full(len(times), -1)
    for i, (t, x) in enumerate(zip(times.tolist(), stream.positions_m, strict=True)):
        u = ours.update(t, x)
        cv.update(t, x)
        ml_ours[i] = u.most_likely
        ml_near[i] = goal_ids[int(np.argmin(np.linalg.norm(means - u.position_m, axis=1)))]
        if i % PREDICT_EVERY or t + HORIZONS_S[-1] > times[-1]:
            continue
        for name, tracker in (("ours", ours), ("cv", cv)):
            particles, ptimes = tracker.predict(t, M, S, DT)
            for h in HORIZONS_S:
                step = round(h / DT) - 1
                truth = clean[int(np.searchsorted(times, ptimes[step]))]
                out[f"{name}_d{h}"].append(
                    float(np.min(np.linalg.norm(particles[:, step] - truth, axis=1)))
                )
    for r, label in enumerate(labels):
        idx = np.flatnonzero(reach_of == r)
        if len(idx) < 10:
            continue
        path = np.linalg.norm(clean[idx] - clean[idx[0]], axis=1)
        for name, ml in (("ours", ml_ours), ("near", ml_near)):
            right = ml[idx] == true_id[label]
            out[f"{name}_right"].append(float(right.mean()))
            wrong = np.flatnonzero(~right)
            first = 0 if len(wrong) == 0 else int(wrong[-1]) + 1
            out[f"{name}_settle"].append(
                1.0 if first >= len(idx) else float(path[first] / max(path[-1], 1e-9))
            )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--train-s", type=float, default=80.0)
    parser.add_argument("--test-s", type=float, default=60.0)
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("perception_prediction", json_output=args.json)
    seeds = range(2 if args.quick else args.seeds)
    test_s = 20.0 if args.quick else args.test_s
    total: dict[str, list[float]] = {}
    with threadpool_limits(1):
        for seed in seeds:
            for key, values in evaluate(seed, args.train_s, test_s).items():
                total.setdefault(key, []).extend(values)
    n_reaches = len(total["ours_right"])
    report.out(
        f"pick-and-place ({', '.join(GOALS)}), trained on {args.train_s:.0f} s, tested on "
        f"{test_s:.0f} s x {len(seeds)} seeds ({n_reaches} reaches), 1 cm marker noise"
    )
    report.out(
        f"\n{'belief on the true goal':<40} {'ours (eq. 3.12-3.15)':>22} {'nearest goal':>14}"
    )
    for label, key in (("share of reach time right", "right"),):
        a, b = np.mean(total[f"ours_{key}"]), np.mean(total[f"near_{key}"])
        report.out(f"{label:<40} {100 * a:21.1f}% {100 * b:13.1f}%")
    for q in (50, 90):
        a = np.percentile(total["ours_settle"], q)
        b = np.percentile(total["near_settle"], q)
        report.out(
            f"{f'stays right after share of path, p{q}':<40} {100 * a:21.1f}% {100 * b:13.1f}%"
        )
    report.out(
        f"\n{'nearest particle to the true wrist':<40} {'ours (goal-directed)':>22} "
        f"{'const. velocity':>16}"
    )
    for h in HORIZONS_S:
        da, db = np.array(total[f"ours_d{h}"]), np.array(total[f"cv_d{h}"])
        report.out(
            f"{f'h = {h:.2f} s: median / p90 [cm]':<40} "
            f"{100 * np.median(da):10.1f} / {100 * np.percentile(da, 90):5.1f}    "
            f"{100 * np.median(db):8.1f} / {100 * np.percentile(db, 90):5.1f}"
        )
        report.out(
            f"{f'h = {h:.2f} s: within 10 cm':<40} {100 * np.mean(da < 0.1):21.1f}% "
            f"{100 * np.mean(db < 0.1):15.1f}%"
        )
        report.figure(f"median_error_cm[h={h:.2f}]", 100 * float(np.median(da)))
    right = 100 * float(np.mean(total["ours_right"]) - np.mean(total["near_right"]))
    report.figure("belief_right_share_pct", 100 * float(np.mean(total["ours_right"])))
    # the goal-directed model must beat its baselines in the same run
    report.target("belief right, ours - nearest goal", right, ">=", 0.0, "points")
    h = HORIZONS_S[-1]
    gain = 100 * float(np.median(total[f"cv_d{h}"]) - np.median(total[f"ours_d{h}"]))
    report.target(f"h = {h:.2f} s median error, const. velocity - ours", gain, ">=", 0.0, "cm")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
