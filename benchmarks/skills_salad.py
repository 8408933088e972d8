"""(R2) salad skills per generated subject (Table 2.1 form) and (R3) components per skill
across subjects with and without the start-relative transform (Table 2.3 form).

Data: ``kobo.scenarios.salad`` (board, tomato, bowl, dressing, standup; each
subject with its own workspace, start, speed, 1 cm marker noise) and each subject's
calibration recording (eq. 2.15). Hyperparameters: the defaults of ``LibraryConfig``,
identical for all subjects (as in the thesis).

- R2: per subject, ``--trials`` random splits of 4 training + 1 test demonstration per
  skill; training order shuffled; each test motion observed up to ``--observe`` of its
  samples. Cells: ``correct (wrong unknown)``; plus the components learned (Table 2.2) and
  the joint-space RMSE of the conditioned vs the prior robot mean.
- R3: per skill, 4 demonstrations per subject of all subjects learned incrementally (one
  library per skill, shuffled by seed); fraction of seeds giving 1, 2, 3, 4, 5, >= 6
  components, with (and without) the start-relative transform.

Usage: ``.venv/bin/python benchmarks/skills_salad.py [--quick]``; PNG under ``runs/``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import msgspec
import numpy as np
from threadpoolctl import threadpool_limits

from kobo.common.config import load_config
from kobo.common.formats import Demonstration
from kobo.scenarios.salad import (
    SKILLS,
    calibration_stream,
    salad_demonstrations,
    salad_subjects,
)
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.evaluation import evaluate
from kobo.services.skills.library import SkillLibrary
from kobo.services.skills.normalize import Workspace


def generate(n_subjects: int, per_skill: int, seed: int):  # type: ignore[no-untyped-def]
    profile_rng, data_rng = np.random.default_rng(seed).spawn(2)
    subjects = {}
    for profile, rng in zip(
        salad_subjects(n_subjects, profile_rng), data_rng.spawn(n_subjects), strict=True
    ):
        demo_rng, cal_rng = rng.spawn(2)
        labeled = salad_demonstrations(profile, per_skill, demo_rng)
        demos = [
            (
                ld.label,
                Demonstration(
                    demo_id=f"{profile.name}/{ld.label}/{ld.index}",
                    times_s=np.asarray(ld.demo.times_s),
                    human=np.asarray(ld.demo.human),
                    human_columns=tuple(ld.demo.human_columns),
                    robot=np.asarray(ld.demo.robot),
                    robot_columns=tuple(ld.demo.robot_columns),
                    subject=profile.name,
                ),
            )
            for ld in labeled
        ]
        cal = calibration_stream(profile, cal_rng).positions_m
        subjects[profile.name] = (demos, Workspace.from_recording(cal))
    return subjects


def r2(subjects, trials: int, observe: float, config: LibraryConfig):  # type: ignore[no-untyped-def]
    rows = {}
    for name, (demos, ws) in subjects.items():
        by_label: dict[str, list[tuple[str, Demonstration]]] = {}
        for label, d in demos:
            by_label.setdefault(label, []).append((label, d))
        counts: dict[str, Counter[str]] = {s: Counter() for s in SKILLS}
        comps, rmse_c, rmse_u = [], [], []
        for trial in range(trials):
            rng = np.random.default_rng(1000 + trial)
            train, test = [], []
            for items in by_label.values():
                idx = rng.permutation(len(items))
                test.append(items[idx[0]])
                train += [items[i] for i in idx[1:5]]
            res = evaluate(train, test, config, observe=observe, seed=trial, workspaces={name: ws})
            for label, f in res["per_label"].items():
                for k in ("correct", "wrong", "unknown"):
                    counts[label][k] += f[k]
            comps.append(res["components"])
            if res["robot_rmse"] is not None:
                rmse_c.append(res["robot_rmse"])
                rmse_u.append(res["robot_rmse_unconditioned"])
        rows[name] = (
            {
                s: {k: counts[s][k] / trials for k in ("correct", "wrong", "unknown")}
                for s in SKILLS
            },
            float(np.mean(comps)),
            float(np.mean(rmse_c)) if rmse_c else float("nan"),
            float(np.mean(rmse_u)) if rmse_u else float("nan"),
        )
    return rows


def r3(subjects, seeds: int, config: LibraryConfig, start_relative: bool):  # type: ignore[no-untyped-def]
    cfg = msgspec.structs.replace(config, start_relative=start_relative)
    hist = {}
    for skill in SKILLS:
        ks = []
        for seed in range(seeds):
            rng = np.random.default_rng(seed)
            lib = SkillLibrary(cfg)
            pool = []
            for name, (demos, ws) in subjects.items():
                lib.set_workspace(name, ws)
                mine = [d for label, d in demos if label == skill]
                pool += [mine[i] for i in rng.permutation(len(mine))[:4]]
            for i in rng.permutation(len(pool)):
                lib.learn(pool[int(i)])
            ks.append(lib.components)
        c = Counter(min(k, 6) for k in ks)
        hist[skill] = [c[i] / seeds for i in range(1, 7)]
    return hist


def plot(with_t, without_t, out: Path) -> None:  # type: ignore[no-untyped-def]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(SKILLS), figsize=(12, 2.8), sharey=True)
    x = np.arange(1, 7)
    for ax, skill in zip(axes, SKILLS, strict=True):
        ax.bar(x - 0.2, with_t[skill], 0.4, label="start-relative")
        ax.bar(x + 0.2, without_t[skill], 0.4, label="absolute")
        ax.set_title(skill)
        ax.set_xticks(x, ["1", "2", "3", "4", "5", ">=6"])
    axes[0].set_ylabel("fraction of seeds")
    axes[-1].legend(fontsize=7)
    fig.suptitle("components per skill across subjects (Table 2.3 form)", fontsize=9)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--subjects", type=int, default=None)
    parser.add_argument("--observe", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("runs/skills_salad_r3.png"))
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="LibraryConfig key=value"
    )
    args = parser.parse_args()
    n_subjects = args.subjects or (3 if args.quick else 6)
    trials, seeds = (5, 10) if args.quick else (30, 50)
    config = load_config(LibraryConfig, None, args.overrides)
    with threadpool_limits(1):
        subjects = generate(n_subjects, 5, args.seed)
        rows_full = r2(subjects, trials, 1.0, config)
        rows_part = r2(subjects, trials, args.observe, config)
        with_t = r3(subjects, seeds, config, True)
        without_t = r3(subjects, seeds, config, False)
    checks = _checks(rows_full, rows_part)
    if args.json:
        print(
            json.dumps(
                {
                    "full": {k: _row(v) for k, v in rows_full.items()},
                    "partial": {k: _row(v) for k, v in rows_part.items()},
                    "observe": args.observe,
                    "r3_start_relative": with_t,
                    "r3_absolute": without_t,
                    "checks": checks,
                    "pass": all(checks.values()),
                }
            )
        )
        plot(with_t, without_t, args.out)
        return 0 if all(checks.values()) else 1
    for title, rows in (("full motion", rows_full), (f"first {args.observe:.0%}", rows_part)):
        print(
            f"R2 Table 2.1 form, {trials} splits (4 train + 1 test per skill), {title}: "
            "correct (wrong unknown)"
        )
        print(
            f"{'subject':<10}"
            + "".join(f"{s:>18}" for s in SKILLS)
            + f"{'K':>6} {'rmse cond':>10} {'rmse prior':>10}"
        )
        for name, (cells, k, rc, ru) in rows.items():
            line = "".join(
                f"{c['correct']:>7.2f} ({c['wrong']:.2f} {c['unknown']:.2f})"
                for c in (cells[s] for s in SKILLS)
            )
            print(f"{name:<10}{line}{k:>6.1f} {rc:>10.4f} {ru:>10.4f}")
        print()
    print(
        f"R3 Table 2.3 form: components per skill across {n_subjects} subjects "
        f"(4 demos each), {seeds} seeds, with (without) start-relative transform"
    )
    print(f"{'skill':<10}" + "".join(f"{h:>14}" for h in ("1", "2", "3", "4", "5", ">=6")))
    for s in SKILLS:
        print(
            f"{s:<10}"
            + "".join(f"{a:>7.2f} ({b:.2f})" for a, b in zip(with_t[s], without_t[s], strict=True))
        )
    plot(with_t, without_t, args.out)
    print(f"plot: {args.out}")
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'} {name}")
    return 0 if all(checks.values()) else 1


def _row(row):  # type: ignore[no-untyped-def]
    cells, k, rc, ru = row
    return {"cells": cells, "components": k, "robot_rmse": rc, "robot_rmse_unconditioned": ru}


def _checks(rows_full, rows_part) -> dict[str, bool]:  # type: ignore[no-untyped-def]
    """Issue 9's targets per subject: recognition (correct >= 0.9, wrong <= 0.05, mean over
    skills) and conditioning never worse than the prior mean (both observed fractions)."""
    out = {}
    for title, rows in (("full", rows_full), ("partial", rows_part)):
        correct = min(
            np.mean([c["correct"] for c in cells.values()]) for cells, *_ in rows.values()
        )
        wrong = max(np.mean([c["wrong"] for c in cells.values()]) for cells, *_ in rows.values())
        worse = max(rc / ru for _, _, rc, ru in rows.values() if ru == ru and ru > 0)
        # plain bools: numpy's bool_ is not JSON
        out[f"{title}: recognition correct >= 0.9 (worst subject {correct:.2f})"] = bool(
            correct >= 0.9
        )
        out[f"{title}: recognition wrong <= 0.05 (worst subject {wrong:.2f})"] = bool(wrong <= 0.05)
        out[f"{title}: conditioned / prior <= 1 (worst subject {worse:.2f})"] = bool(worse <= 1.0)
    return out


if __name__ == "__main__":
    sys.exit(main())
