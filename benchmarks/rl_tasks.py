"""R6-R9: MINT-RL on the kitchen and sorting tasks with simulated humans (thesis 4.3).

Runs the panels of thesis fig. 4.3 (kitchen: subgoals, advice / rejection, feedback) and
fig. 4.10 (sorting: structure input, wrong box input, self-confidence), prints episodes to
80 % (kitchen) / 100 % (sorting) of the maximum reward side by side with the no-input
baseline of the same run and the thesis' figures (both evaluations: the shared control of
Alg. 5 with eps = 0, and greedy Q), runs the simulated user studies per subject of fig. 4.6
/ 4.11 (:mod:`kobo.services.learner.study`), writes the PNG panels and prints each target
with PASS / FAIL.

    .venv/bin/python benchmarks/rl_tasks.py [--quick] [--out runs/rl] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from kobo.services.learner.choices import params_for
from kobo.services.learner.evaluation import Experiment, ExperimentResult, run_experiment
from kobo.services.learner.mintrl import Confidence
from kobo.services.learner.oracles import parse_oracle
from kobo.services.learner.plots import plot_panels
from kobo.services.learner.study import draw_subjects, plot_study, run_study

THESIS = {  # median episodes to threshold reported in section 4.3 (or the stated speed-up)
    ("kitchen", "none", "off"): "111",
    ("kitchen", "advice:1", "off"): "~11 (up to 10x)",
    ("sorting", "none", "off"): "16.5",
}

KITCHEN_PANELS = [
    (
        "fig. 4.3 (a) subgoals",
        [("none", "off"), ("subgoals", "off"), ("subgoals+feedback:1+advice:1", "off")],
    ),
    (
        "fig. 4.3 (b) advice",
        [("none", "off"), ("reject", "off"), ("advice:1", "off"), ("advice:0.2", "off")],
    ),
    ("fig. 4.3 (c) feedback", [("none", "off"), ("feedback:1", "off"), ("feedback:0.2", "off")]),
]
SORTING_PANELS = [
    (
        "fig. 4.10 (a) structure",
        [("none", "off"), ("structure", "off"), ("structure-feedback", "off")],
    ),
    (
        "fig. 4.10 (b) wrong box input",
        [("none", "off"), ("wrong-advice:1", "off"), ("wrong-feedback:1", "off")],
    ),
    (
        "fig. 4.10 (c) self-confidence",
        [
            ("none", "off"),
            ("wrong-advice:1", "heuristic"),
            ("wrong-feedback:1", "heuristic"),
            ("wrong-advice:1", "state"),
            ("wrong-feedback:1", "state"),
        ],
    ),
]


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="fewer seeds and episodes")
    parser.add_argument("--out", type=Path, default=Path("runs/rl"), help="directory for PNGs")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    out = sys.stderr if args.json else sys.stdout
    cache: dict[tuple[str, str, str], ExperimentResult] = {}

    def run(task: str, oracle: str, confidence: str) -> ExperimentResult:
        key = (task, oracle, confidence)
        if key not in cache:
            params = params_for(task)
            runs = 20 if args.quick else params.default_runs
            episodes = params.default_episodes // 2 if args.quick else params.default_episodes
            specs = tuple(parse_oracle(o) for o in oracle.split("+") if o != "none")
            sys.stderr.write(f"{task:8s} {oracle:28s} {confidence:9s} ...\r")
            sys.stderr.flush()
            cache[key] = run_experiment(
                Experiment(
                    task=task,
                    oracles=specs,
                    confidence=Confidence(confidence),
                    runs=runs,
                    episodes=episodes,
                    seed=args.seed,
                )
            )
        return cache[key]

    start = time.perf_counter()
    rows: list[tuple[tuple[str, str, str], ExperimentResult]] = []
    for task, panels, stem in (
        ("kitchen", KITCHEN_PANELS, "fig4_3_kitchen"),
        ("sorting", SORTING_PANELS, "fig4_10_sorting"),
    ):
        drawn = []
        for title, curves in panels:
            drawn.append(
                (title, [(f"{o} ({c})" if c != "off" else o, run(task, o, c)) for o, c in curves])
            )
        path = plot_panels(drawn, args.out / f"{stem}.png", title=f"{task}: mean +- std over seeds")
        print(f"wrote {path}", file=sys.stderr)
        for (t, o, c), result in cache.items():
            if t == task and (t, o, c) not in {r[0] for r in rows}:
                rows.append(((t, o, c), result))
    total = time.perf_counter() - start
    print(file=out)
    columns = ["task", "human input", "conf", "median", "q25", "q75", "never", "mdn_all"]
    columns += ["q mdn", "vs none", "r@10", "r@20", "r@40", "s", "thesis"]
    widths = (8, 30, 9, 7, 6, 6, 5, 7, 6, 8, 7, 7, 7, 5, 0)
    header = " ".join(
        f"{c:{w}s}" if i < 3 else f"{c:>{w}s}"
        for i, (c, w) in enumerate(zip(columns, widths, strict=True))
    )
    print(header, file=out)
    print("-" * len(header), file=out)

    def fmt(v: float | int | None, width: int) -> str:
        return f"{v:{width}.1f}" if v is not None else f"{'-':>{width}s}"

    experiments = []
    for (task, oracle, conf), result in rows:
        s = result.summary()
        q = result.summary("q")
        base = cache[(task, "none", "off")].summary()
        curve = result.rewards.mean(axis=0)
        speed = f"{base['median'] / s['median']:.1f}x" if s["median"] and base["median"] else "-"
        cells = [f"{task:8s}", f"{oracle:30s}", f"{conf:9s}", fmt(s["median"], 7), fmt(s["q25"], 6)]
        cells += [fmt(s["q75"], 6), f"{s['never']:5d}", fmt(s["median_all"], 7)]
        cells += [fmt(q["median"], 6), f"{speed:>8s}"]
        cells += [f"{curve[min(e, curve.size) - 1]:7.2f}" for e in (10, 20, 40)]
        cells += [f"{result.seconds:5.1f}", THESIS.get((task, oracle, conf), "")]
        print(" ".join(cells), file=out)
        experiments.append(
            {
                "task": task,
                "oracle": oracle,
                "confidence": conf,
                "shared": s,
                "q": q,
                "seconds": round(result.seconds, 2),
            }
        )
    n_k, e_k = rows[0][1].rewards.shape
    print(
        f"\n{len(rows)} experiments in {total:.1f} s (kitchen: {n_k} seeds x {e_k} episodes;",
        file=out,
    )
    print(
        "20 evaluation runs after every episode). median/q25/q75: over the seeds that reach",
        file=out,
    )
    print(
        "the threshold; never: seeds that do not; mdn_all: median with never = infinitely late;",
        file=out,
    )
    print(
        "q mdn: the median of the greedy-Q evaluation (the others: shared control, Alg. 5);",
        file=out,
    )
    print("vs none: speed-up of the median over the no-input baseline of this run;", file=out)
    print("r@E: mean evaluation reward after episode E.", file=out)

    # Simulated user studies per subject (fig. 4.6 / 4.11).
    studies = {}
    for task, confidence in (("kitchen", "off"), ("sorting", "heuristic")):
        people_rng = np.random.default_rng(args.seed)
        drawn = []
        for mode in ("A", "B"):
            subjects = draw_subjects(10 if args.quick else 20, mode, people_rng)  # type: ignore[arg-type]
            drawn.append(
                (
                    f"{task}, Mode {mode}",
                    run_study(task, subjects, seed=args.seed, confidence=Confidence(confidence)),
                )
            )
        figure = "fig4_6_kitchen_subjects" if task == "kitchen" else "fig4_11_sorting_subjects"
        print(f"wrote {plot_study(drawn, str(args.out / (figure + '.png')))}", file=sys.stderr)
        for title, study in drawn:
            final = study.rewards[:, -1]
            studies[title] = {
                "subjects": len(study.subjects),
                "episodes": int(study.rewards.shape[1]),
                "median_final": float(np.median(final)),
                "at_max": int((final >= study.max_reward - 1e-9).sum()),
            }
            print(
                f"study {title}: median reward after the last episode "
                f"{np.median(final):.1f}, {studies[title]['at_max']}/{len(study.subjects)} "
                f"subjects at the maximum",
                file=out,
            )

    # Targets: the thesis' findings this implementation must reproduce.
    k_none = cache[("kitchen", "none", "off")].summary()["median"]
    k_adv = cache[("kitchen", "advice:1", "off")].summary()["median"]
    s_none = cache[("sorting", "none", "off")].summary()["median"]
    wrong = cache[("sorting", "wrong-advice:1", "off")].summary()["never"]
    conf = cache[("sorting", "wrong-advice:1", "heuristic")].summary()["never"]
    sorting_a = studies["sorting, Mode A"]
    targets = [
        (
            "kitchen without input: median episodes to 80 % within 111 +- 30 % (thesis 111)",
            k_none,
            k_none is not None and 78 <= k_none <= 144,
        ),
        (
            "kitchen advice:1 speeds the median up >= 5x (thesis: up to 10x)",
            None if not (k_none and k_adv) else round(k_none / k_adv, 1),
            bool(k_none and k_adv and k_none / k_adv >= 5.0),
        ),
        (
            "sorting without input: median episodes to 100 % within 10-25 (thesis 16.5)",
            s_none,
            s_none is not None and 10 <= s_none <= 25,
        ),
        (
            "sorting, wrong box advice: self-confidence leaves no more seeds short (fig. 4.10 c)",
            f"{conf} vs {wrong} never",
            conf <= wrong,
        ),
        (
            "sorting study Mode A: every subject at the maximum within 20 episodes (fig. 4.11)",
            f"{sorting_a['at_max']}/{sorting_a['subjects']}",
            sorting_a["at_max"] == sorting_a["subjects"],
        ),
    ]
    print(file=out)
    for text, value, ok in targets:
        print(f"target: {text}: {value}  {'PASS' if ok else 'FAIL'}", file=out)
    if args.json:
        print(
            json.dumps(
                {
                    "experiments": experiments,
                    "studies": studies,
                    "targets": [
                        {"target": t, "value": v, "pass": bool(ok)} for t, v, ok in targets
                    ],
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
