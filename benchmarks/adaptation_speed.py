"""Spatial replan time with link geometry: the solvers of eq. 3.1 side by side (issues 10, 12).

Three solvers (``AdapterConfig.solver``): ``convex``, the default (sequential convex
programming on the hard pair constraints, a quadprog QP per iteration); ``vectorised``
(SLSQP on the soft minimum with precomputed pair geometry, the solver before it); and
``reference`` (the generic per-pair formulation, one SLSQP constraint per part, the code
before both), the same-run baselines. Two measurements:

* ``solve``: every eq. 3.1 problem of a ``kobo bench sharedspace --mode spatial`` run with
  the default solver (recorded through the adapter's problem sink, the run's own particles
  and warm starts) is solved by :func:`~kobo.services.adaptation.spatial.deform` each way,
  without a time budget; per-problem CPU time (``time.thread_time``, which the machine's
  load disturbs less than wall time) and wall time, and whether each agrees with the reference on
  feasibility;
* ``replan``: the shared-space run itself in each configuration, its ``replan_ms_p50`` /
  ``replan_ms_p95`` (wall, the figure of ``kobo bench sharedspace``) and CPU percentiles.

Seeds: 10 by default (parameters were chosen on seeds 10-14; the figures of issue 10 are
reported on 0-4 with ``kobo bench sharedspace``). Target (issue 10): spatial
``replan_ms_p95 <= 10 ms``; the verdict also requires the default (convex) replan to be
faster than both baselines in the same run. Timing on a shared machine is noisy: run it several
times and read the medians, with the load (printed) in mind.

    .venv/bin/python benchmarks/adaptation_speed.py [--quick] [--duration S] [--seed K] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

import msgspec
import numpy as np

from kobo.bench.sharedspace import SharedSpaceConfig, run_sharedspace
from kobo.common.blas import one_blas_thread
from kobo.services.adaptation.spatial import DeformationProblem, deform

TARGET_P95_MS = 10.0
SOLVERS = ("reference", "vectorised", "convex")


def _config(duration_s: float, seed: int, solver: str) -> SharedSpaceConfig:
    base = SharedSpaceConfig(mode="spatial", duration_s=duration_s, seed=seed)
    adapter = msgspec.structs.replace(base.adapter, solver=solver)
    return SharedSpaceConfig(mode="spatial", duration_s=duration_s, seed=seed, adapter=adapter)


def _percentiles(values: list[float]) -> dict[str, float]:
    a = np.asarray(values if values else [0.0])
    return {"p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95))}


def _solve_all(problems: list[DeformationProblem], solver: str) -> dict[str, Any]:
    cpu, wall, feasible, iterations = [], [], [], []
    with one_blas_thread():
        for problem in problems:
            started, cpu_started = time.perf_counter(), time.thread_time()
            result = deform(
                problem,
                prefilter=48,
                reference=solver == "reference",
                solver="convex" if solver == "convex" else "slsqp",
            )
            wall.append((time.perf_counter() - started) * 1e3)
            cpu.append((time.thread_time() - cpu_started) * 1e3)
            feasible.append(result.feasible)
            iterations.append(result.iterations)
    return {
        "cpu_ms": _percentiles(cpu),
        "wall_ms": _percentiles(wall),
        "feasible": feasible,
        "iterations_p50": float(np.median(iterations)) if iterations else 0.0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="sim seconds per run")
    parser.add_argument("--seed", type=int, default=10)
    parser.add_argument("--quick", action="store_true", help="10 s runs (noisier)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.duration = 10.0
    load = os.getloadavg()[0]

    replan: dict[str, dict[str, float]] = {}
    problems: list[DeformationProblem] = []
    for solver in SOLVERS:
        sink = problems.append if solver == "convex" else None
        result = run_sharedspace(_config(args.duration, args.seed, solver), problem_sink=sink)
        replan[solver] = {
            "replan_ms_p50": result.replan_ms_p50,
            "replan_ms_p95": result.replan_ms_p95,
            "replan_cpu_ms_p50": result.replan_cpu_ms_p50,
            "replan_cpu_ms_p95": result.replan_cpu_ms_p95,
            "min_separation_m": result.min_separation_m,
            "contacts": result.contacts,
        }
        print(f"{solver} run done", file=sys.stderr)
    solved = {solver: _solve_all(problems, solver) for solver in SOLVERS}
    want = solved["reference"]["feasible"]
    agree = {
        solver: float(np.mean(np.equal(want, row["feasible"]))) if want else 1.0
        for solver, row in solved.items()
    }
    for row in solved.values():
        row.pop("feasible")
    p95 = replan["convex"]["replan_ms_p95"]
    faster = all(p95 < replan[s]["replan_ms_p95"] for s in SOLVERS if s != "convex")
    out = {
        "target": f"spatial replan_ms_p95 <= {TARGET_P95_MS:g} ms and faster than the baselines",
        "seed": args.seed,
        "duration_s": args.duration,
        "load_1min": load,
        "problems": len(problems),
        "solve": {**solved, "feasibility_agreement_with_reference": agree},
        "replan": replan,
        "verdict": "PASS" if p95 <= TARGET_P95_MS and faster else "FAIL",
    }
    if args.json:
        print(json.dumps(out))
        return
    print(f"spatial replan, seed {args.seed}, {args.duration:g} s, load {load:.1f}")
    print(f"target: {out['target']}")
    print(f"{len(problems)} eq. 3.1 problems, each solved each way (no time budget):")
    for name, row in solved.items():
        print(
            f"  {name:<10} cpu p50 {row['cpu_ms']['p50']:6.2f} p95 {row['cpu_ms']['p95']:6.2f} ms"
            f"   wall p50 {row['wall_ms']['p50']:6.2f} p95 {row['wall_ms']['p95']:6.2f} ms"
            f"   iterations p50 {row['iterations_p50']:.0f}"
            f"   feasibility as the reference on {agree[name]:.0%}"
        )
    print("whole replans of the run (kobo bench sharedspace's figures):")
    for name, r in replan.items():
        print(
            f"  {name:<10} wall p50 {r['replan_ms_p50']:6.2f} p95 {r['replan_ms_p95']:6.2f} ms"
            f"   cpu p50 {r['replan_cpu_ms_p50']:6.2f} p95 {r['replan_cpu_ms_p95']:6.2f} ms"
            f"   min separation {r['min_separation_m']:.3f} m, contacts {r['contacts']}"
        )
    print(out["verdict"])


if __name__ == "__main__":
    main()
