"""Speed of the lockstep (vectorised) MINT-RL experiments against one seed at a time.

The baseline runs the same experiment seed by seed (``N`` batches of one learner, the shape
a plain Python loop would have); the lockstep run trains all ``N`` seeds as one
:class:`MintBatch`. Both evaluate 20 runs after every episode.

Target: the lockstep run is at least 5x faster than one seed at a time (PASS / FAIL).

    .venv/bin/python benchmarks/rl_speed.py [--quick] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from kobo.services.learner.evaluation import Experiment, run_experiment
from kobo.services.learner.oracles import parse_oracle

TARGET_SPEED_UP = 5.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    out = sys.stderr if args.json else sys.stdout
    figures = []
    cases: list[tuple[str, tuple[str, ...], int, int]] = [
        ("kitchen", (), 20 if args.quick else 50, 100 if args.quick else 400),
        ("sorting", ("wrong-advice:1",), 20 if args.quick else 100, 80),
    ]
    print(
        f"{'task':8s} {'input':16s} {'seeds':>5s} {'episodes':>8s} {'one-by-one s':>13s} "
        f"{'lockstep s':>11s} {'speed-up':>9s}  medians (one-by-one / lockstep)",
        file=out,
    )
    for task, oracles, runs, episodes in cases:
        specs = tuple(parse_oracle(o) for o in oracles)
        start = time.perf_counter()
        singles = [
            run_experiment(
                Experiment(task=task, oracles=specs, runs=1, episodes=episodes, seed=seed)
            )
            for seed in range(runs)
        ]
        single_s = time.perf_counter() - start
        start = time.perf_counter()
        batch = run_experiment(Experiment(task=task, oracles=specs, runs=runs, episodes=episodes))
        batch_s = time.perf_counter() - start
        firsts = np.asarray([r.episodes_to_threshold[0] for r in singles])
        hit = firsts[firsts > 0]
        single_median = float(np.median(hit)) if hit.size else float("nan")
        print(
            f"{task:8s} {'+'.join(oracles) or 'none':16s} {runs:5d} {episodes:8d} "
            f"{single_s:13.2f} {batch_s:11.2f} {single_s / batch_s:8.1f}x  "
            f"{single_median:g} / {batch.summary()['median']}",
            file=out,
        )
        figures.append(
            {
                "task": task,
                "input": "+".join(oracles) or "none",
                "seeds": runs,
                "episodes": episodes,
                "one_by_one_s": round(single_s, 3),
                "lockstep_s": round(batch_s, 3),
                "speed_up": round(single_s / batch_s, 2),
                "pass": single_s / batch_s >= TARGET_SPEED_UP,
            }
        )
    for f in figures:
        verdict = "PASS" if f["pass"] else "FAIL"
        print(
            f"target: {f['task']} lockstep >= {TARGET_SPEED_UP:g}x one-by-one: "
            f"{f['speed_up']}x  {verdict}",
            file=out,
        )
    if args.json:
        print(json.dumps({"target_speed_up": TARGET_SPEED_UP, "cases": figures}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
