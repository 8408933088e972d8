"""Replan CPU time of the adapter, before and after two hot spots were made cheaper.

- ``TemporalScaler.schedule`` (the planned phases over the horizon, eq. 3.5 integrated
  forward) used to copy a ``TemporalState`` (``dataclasses.replace``) and call NumPy for
  one profile value per step: about a quarter of a replan's CPU time in a profile of the
  shared-space task. It now repeats :meth:`TemporalScaler.step`'s arithmetic on floats.
- ``supported_particles`` (the density filter) built an (S, P, P, 3) difference array
  reduced by einsum and replaced particles step by step; now per-axis planes and one
  gather.

Baseline in the same run: the same shared-space runs (``kobo bench sharedspace``, in
process, seeds other than the reported 0-4) with the old code paths patched in
(``TemporalScaler._schedule_by_steps``; the old filter, :func:`_old_supported_particles`
below). CPU time of the
replanning thread (``time.thread_time``), so the machine's load matters less than for wall
time. Behaviour must not change: the runs' figures (pieces, separations, contacts, idle
times) must be identical.

Target: p50 replan CPU time at least 10 % lower in every mode, identical figures.

    .venv/bin/python benchmarks/adaptation_replan_cpu.py [--quick] [--duration S] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np
import numpy.typing as npt

from kobo.bench.sharedspace import SharedSpaceConfig, run_sharedspace
from kobo.services.adaptation import adapter
from kobo.services.adaptation.temporal import TemporalScaler

BEHAVIOUR = (
    "robot_pieces", "min_separation_m", "contacts", "time_below_margin_s", "ssm_violation_s",
    "robot_idle_s", "human_idle_s", "min_distance_m", "collisions",
)  # fmt: skip
TARGET_SAVING = 0.10


def _old_supported_particles(
    obstacles_m: npt.NDArray[np.float64], radius_m: float, min_fraction: float
) -> npt.NDArray[np.float64]:
    """The density filter as it was (the baseline)."""
    if min_fraction <= 0.0 or obstacles_m.shape[1] == 0:
        return obstacles_m
    S, P, _ = obstacles_m.shape
    diff = obstacles_m[:, :, None, :] - obstacles_m[:, None, :, :]  # (S, P, P, 3)
    close = np.einsum("sijd,sijd->sij", diff, diff) <= radius_m**2
    keep = close.sum(axis=2) >= max(int(np.ceil(min_fraction * P)), 1)  # (S, P)
    if np.all(keep):
        return obstacles_m
    out = np.array(obstacles_m, dtype=np.float64)
    for step in range(S):
        kept = np.flatnonzero(keep[step])
        if kept.size == 0:
            out[step] = 1e3
        else:
            out[step, ~keep[step]] = out[step, kept[0]]
    return out


def _schedule_micro(repeats: int) -> dict[str, float]:
    """Per-call time of schedule() vs the reference, on a decelerating scaler (1 s, 50 steps)."""
    from kobo.services.adaptation.config import TemporalConfig

    scaler = TemporalScaler(TemporalConfig(duration_s=3.0), z0=0.2)
    scaler.update(60.0, 0.0)
    out = {}
    for name, fn in (("reference_us", scaler._schedule_by_steps), ("current_us", scaler.schedule)):
        started = time.perf_counter()
        for _ in range(repeats):
            fn(1.0, 0.02, 0.0)
        out[name] = (time.perf_counter() - started) / repeats * 1e6
    return out


def _run(mode: str, duration_s: float, seed: int, reference: bool) -> dict[str, Any]:
    current, current_filter = TemporalScaler.schedule, adapter.supported_particles
    if reference:
        TemporalScaler.schedule = TemporalScaler._schedule_by_steps  # type: ignore[method-assign]
        adapter.supported_particles = _old_supported_particles
    try:
        config = SharedSpaceConfig(mode=mode, duration_s=duration_s, seed=seed, warmup_s=30.0)  # type: ignore[arg-type]
        return run_sharedspace(config).as_dict()
    finally:
        TemporalScaler.schedule = current  # type: ignore[method-assign]
        adapter.supported_particles = current_filter


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=20.0, help="sim seconds per run")
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--modes", default="spatial,temporal,combined")
    parser.add_argument("--quick", action="store_true", help="8 s runs (noisier)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.duration = 8.0
    rows = []
    ok = True
    for mode in args.modes.split(","):
        before = _run(mode, args.duration, args.seed, reference=True)
        after = _run(mode, args.duration, args.seed, reference=False)
        same = all(before[k] == after[k] for k in BEHAVIOUR)
        saving = 1.0 - after["replan_cpu_ms_p50"] / max(before["replan_cpu_ms_p50"], 1e-9)
        passed = same and saving >= TARGET_SAVING
        ok &= passed
        rows.append({
            "mode": mode,
            "reference_cpu_ms_p50": before["replan_cpu_ms_p50"],
            "reference_cpu_ms_p95": before["replan_cpu_ms_p95"],
            "current_cpu_ms_p50": after["replan_cpu_ms_p50"],
            "current_cpu_ms_p95": after["replan_cpu_ms_p95"],
            "p50_saving": saving,
            "identical_figures": same,
            "verdict": "PASS" if passed else "FAIL",
        })  # fmt: skip
        print(f"{mode} done", file=sys.stderr)
    micro = _schedule_micro(2000)
    result = {
        "target": f"p50 CPU time >= {TARGET_SAVING:.0%} lower, identical figures",
        "rows": rows,
        "schedule_call": micro,
        "verdict": "PASS" if ok else "FAIL",
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"replan CPU time, {args.duration:.0f} s runs, seed {args.seed}")
    print(f"target: {result['target']}")
    print(f"{'mode':<9} {'before p50/p95 ms':>18} {'after p50/p95 ms':>17} saving same verdict")
    for r in rows:
        print(
            f"{r['mode']:<9} {r['reference_cpu_ms_p50']:>8.2f} / {r['reference_cpu_ms_p95']:<7.2f}"
            f" {r['current_cpu_ms_p50']:>7.2f} / {r['current_cpu_ms_p95']:<7.2f}"
            f" {r['p50_saving']:>6.0%} {r['identical_figures']!s:<5} {r['verdict']}"
        )
    print(
        f"schedule() per call (1 s at 20 ms): reference {micro['reference_us']:.0f} us, "
        f"now {micro['current_us']:.0f} us ({micro['reference_us'] / micro['current_us']:.1f}x)"
    )
    print(result["verdict"])


if __name__ == "__main__":
    main()
