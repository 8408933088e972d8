"""Speed of the skill library (thesis ch. 2), side by side with baselines measured in the same run.

1. Run-time decision for a 10-component library of 80-D Interaction ProMPs (Dh = 3,
   Dr = 7, N = 8) and a 30-step human observation: gating over the components with
   phase-speed estimation (3 candidate phase ends per component from the path length, or
   a 7-candidate grid; a parabola for the leading component) + conditioning of
   the chosen expert (eq. 2.13-2.14). The first row is the whole run-time path
   (``SkillLibrary.decide``, what the skills service calls at every decision and every
   re-conditioned revision) on a library learned from the coupled generator; the others
   time its parts on a random library. Baselines: the same decision with dense M x M
   inverses and determinants (naive), and dfki-ric movement_primitives'
   ``ProMP.condition_position`` (30 sequential point conditionings with the robot
   dimensions left unobserved) for the conditioning alone, when that package is installed.
   Target: <= 1 ms p50 for the run-time path.
2. Update cost per demonstration vs N (generated salad weights) against a batch EM refit
   on all N demonstrations with the true K (``kobo.services.skills.baselines.batch_em``:
   scikit-learn, 5 k-means restarts) (target: >= 100x cheaper at N = 200).

Usage: ``.venv/bin/python benchmarks/skills_speed.py [--quick]``. BLAS is pinned to one thread.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from kobo.common.formats import Demonstration
from kobo.common.gaussian import Gaussian
from kobo.common.promp import InteractionProMP, ProMP, RBFBasis, stack_observation
from kobo.services.skills.config import LibraryConfig
from kobo.services.skills.decision import ExpertCache, GateCache, condition_response, decide
from kobo.services.skills.library import SkillLibrary
from kobo.services.skills.mixture import IncrementalMixture

N_BASIS, DH, DR, K, T_OBS = 8, 3, 7, 10, 30


def random_library(rng: np.random.Generator) -> list[Gaussian]:
    q = (DH + DR) * N_BASIS
    out = []
    for k in range(K):
        a = rng.standard_normal((q, q)) * 0.3
        out.append(Gaussian.from_cov(rng.normal(2.0 * k, 1.0, q), a @ a.T / q + 0.05 * np.eye(q)))
    return out


def percentiles(samples_s: list[float]) -> tuple[float, float]:
    a = np.array(samples_s) * 1e3
    return float(np.percentile(a, 50)), float(np.percentile(a, 90))


Row = tuple[str, float, float, float]  # method, wall p50 / p90 ms, CPU p50 ms


def naive_decision(
    experts: list[Gaussian],
    basis: RBFBasis,
    u: np.ndarray,
    y: np.ndarray,
    noise: float,
    grid: np.ndarray,
) -> int:
    """The same decision with dense inverses and determinants of S (M x M)."""
    o = stack_observation(y)
    best_k, best = -1, -math.inf
    p = DH * N_BASIS
    for k, g in enumerate(experts):
        mu, cov = g.mean[:p], g.cov[:p, :p]
        for z_end in grid:
            phi = basis(z_end * u)
            H = np.kron(np.eye(DH), phi)
            S = H @ cov @ H.T + noise * np.eye(H.shape[0])
            r = o - H @ mu
            ll = -0.5 * (r @ np.linalg.inv(S) @ r + np.log(np.linalg.det(2 * np.pi * S)))
            if ll > best:
                best, best_k, best_z = ll, k, z_end
    g = experts[best_k]
    H = np.zeros((T_OBS * DH, (DH + DR) * N_BASIS))
    H[:, :p] = np.kron(np.eye(DH), basis(best_z * u))
    cov = g.cov
    gain = cov @ H.T @ np.linalg.inv(H @ cov @ H.T + noise * np.eye(H.shape[0]))
    _ = g.mean + gain @ (o - H @ g.mean)
    return best_k


def real_library(config: LibraryConfig | None = None) -> tuple[SkillLibrary, Demonstration]:
    """A library learned from the coupled generator's demonstrations of 10 skills (80-D) and
    one held-out motion of it (``benchmarks/skills_coupled.py``)."""
    import skills_coupled as sc  # type: ignore[import-not-found]

    train, test = sc.dataset(7, K, 8, 1, 1.5, 0.05)
    lib = SkillLibrary(config)
    lib.set_workspace("p", sc.workspace())
    for i in np.random.default_rng(7).permutation(len(train)):
        lib.learn(train[int(i)][1])
    return lib, test[3][1]


def bench_decision(repeats: int) -> list[Row]:
    rng = np.random.default_rng(0)
    basis = RBFBasis(N_BASIS)
    experts = random_library(rng)
    promps = {k: ProMP(basis, DH + DR, g) for k, g in enumerate(experts)}
    p = DH * N_BASIS
    ids = tuple(range(K))
    cache = GateCache.build(
        np.array([g.mean[:p] for g in experts]),
        np.array([g.chol[:p, :p] for g in experts]),
        np.log(np.full(K, 1.0 / K)),
        ids,
    )
    expert_cache = ExpertCache.build(
        np.array([g.mean for g in experts]), np.array([g.chol for g in experts]), DH, basis, 50, ids
    )
    u = np.linspace(0.0, 1.0, T_OBS)
    truth = InteractionProMP(promps[3], DH)
    y = truth.promp.mean_trajectory(0.5 * u)[:, :DH] + rng.normal(0, 0.05, (T_OBS, DH))
    grid = np.linspace(0.1, 1.0, 7)
    rows = []

    def timed(fn) -> tuple[float, float, float]:  # type: ignore[no-untyped-def]
        # Wall time (the latency) and this thread's CPU time (the cost, which other
        # processes on a shared machine inflate far less).
        fn()
        wall, cpu = [], []
        for _ in range(repeats):
            c0, t0 = time.thread_time(), time.perf_counter()
            fn()
            wall.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        return (*percentiles(wall), float(np.median(cpu)) * 1e3)

    # The run-time path: what the skills service calls at every decision, re-conditioning
    # included (normalisation, arc-length progress, sub-sampling, gate over the phase grid,
    # eq. 2.14 on the chosen expert, duration estimate), on a learned 10-skill library and
    # the first half (a 30-sample sub-sampled observation) of a held-out motion.
    lib, demo = real_library()
    half = demo.times_s.size // 2
    t_obs, h_obs = demo.times_s[:half], demo.human[:half]
    ours = timed(lambda: lib.decide(t_obs, h_obs, "p"))
    rows.append(("kobo SkillLibrary.decide (run-time path, re-conditioning)", *ours))
    # Baseline in the same run: the same path scoring every component on the whole phase
    # grid (7 candidates each, as before the path-length candidates).
    lib_grid, _ = real_library(LibraryConfig(phase_window=0.0))
    rows.append(
        (
            "baseline: the same, whole phase grid (10 x 7)",
            *timed(lambda: lib_grid.decide(t_obs, h_obs, "p")),
        )
    )
    rows.append(
        (
            "kobo decide (gate 10x7 + condition)",
            *timed(lambda: decide(cache, expert_cache, basis, DH, u, y, 0.05, grid, 1e-4)),
        )
    )
    known = timed(lambda: decide(cache, expert_cache, basis, DH, u, y, 0.05, grid[3:4], 1e-4))
    rows.append(("kobo decide, phase known (gate 10 + condition)", *known))
    cond = timed(lambda: truth.condition_on_human(0.5 * u, y, 0.05))
    rows.append(("kobo conditioning, full posterior (eq. 2.14)", *cond))
    fast = timed(lambda: condition_response(expert_cache, 3, basis, DH, 0.5 * u, y, 0.05))
    rows.append(("kobo conditioning, response only (decision path)", *fast))
    naive = timed(lambda: naive_decision(experts, basis, u, y, 0.05, grid))
    rows.append(("naive dense-inverse decision (same math)", *naive))
    try:
        from movement_primitives.promp import ProMP as MPProMP  # type: ignore[import-untyped]
    except ImportError:
        rows.append(
            ("movement_primitives conditioning: not installed", math.nan, math.nan, math.nan)
        )
    else:
        mp = MPProMP(DH + DR, N_BASIS)
        # movement_primitives orders weights per dimension like eq. 2.4.
        mp.from_weight_distribution(experts[3].mean, experts[3].cov)
        y_cov = np.diag([0.05] * DH + [1e8] * DR)

        def mp_condition() -> None:
            c = mp
            for t_i, y_i in zip(0.5 * u, y, strict=True):
                c = c.condition_position(np.concatenate([y_i, np.zeros(DR)]), y_cov, t=t_i)

        rows.append(("movement_primitives 30x condition_position", *timed(mp_condition)))
    return rows


def salad_weights(n: int) -> np.ndarray:
    """Stacked weights (n, 80) of generated salad demonstrations of one subject."""
    from kobo.common.formats import Demonstration
    from kobo.scenarios.salad import (
        SKILLS,
        calibration_stream,
        salad_demonstrations,
        salad_subjects,
    )
    from kobo.services.skills.normalize import Workspace

    profile_rng, data_rng = np.random.default_rng(3).spawn(2)
    profile = salad_subjects(1, profile_rng)[0]
    demo_rng, cal_rng = data_rng.spawn(2)
    lib = SkillLibrary()
    lib.set_workspace(
        "s", Workspace.from_recording(calibration_stream(profile, cal_rng).positions_m)
    )
    lib.human_columns, lib.robot_columns = ("x", "y", "z"), tuple(f"q{i}" for i in range(1, 8))
    labeled = salad_demonstrations(profile, -(-n // len(SKILLS)), demo_rng)
    order = np.random.default_rng(4).permutation(len(labeled))[:n]
    out = []
    for i in order:
        d = labeled[int(i)].demo
        demo = Demonstration(
            times_s=np.asarray(d.times_s),
            human=np.asarray(d.human),
            human_columns=("x", "y", "z"),
            robot=np.asarray(d.robot),
            robot_columns=lib.robot_columns,
            demo_id="x",
            subject="s",
        )
        out.append(lib.weights_of(demo))
    return np.array(out)


def bench_updates(sizes: list[int]) -> list[tuple[int, float, float, int]]:
    from kobo.services.skills.baselines import batch_em

    n_max = max(sizes)
    data = salad_weights(n_max)
    q = data.shape[1]
    mix = IncrementalMixture(LibraryConfig(), n_gate=DH * N_BASIS, n_total=q)
    per_demo: dict[int, float] = {}
    comps: dict[int, int] = {}
    done = 0
    for n in sorted(sizes):
        samples = []
        for i in range(done, n):
            t0 = time.perf_counter()
            mix.learn(data[i])
            samples.append(time.perf_counter() - t0)
        per_demo[n] = float(np.median(samples[-min(20, len(samples)) :]))
        comps[n] = len(mix.components)
        done = n
    out = []
    for n in sizes:
        t0 = time.perf_counter()
        batch_em(data[:n], 5, seed=0, floor=LibraryConfig().floor_var_nu2)
        out.append((n, per_demo[n] * 1e3, (time.perf_counter() - t0) * 1e3, comps[n]))
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    with threadpool_limits(1):
        rows = bench_decision(100 if args.quick else 1000)
        sizes = [10, 50, 100] if args.quick else [10, 50, 100, 200]
        updates = bench_updates(sizes)
    # Every re-conditioned revision at run time is one such decision (gate + eq. 2.14).
    decision_p50 = rows[0][1]
    n_max, inc_max, em_max, _ = updates[-1]
    checks = {
        "decision p50 <= 1 ms (re-conditioning included)": decision_p50 <= 1.0,
        f"update >= 100x cheaper than an EM refit at N = {n_max}": em_max / inc_max >= 100.0,
    }
    if args.json:
        print(
            json.dumps(
                {
                    "load_average_1min": load,
                    "decision": [
                        {"method": n, "p50_ms": a, "p90_ms": b, "cpu_p50_ms": c}
                        for n, a, b, c in rows
                    ],
                    "updates": [
                        {"n": n, "incremental_ms": i, "em_ms": e, "components": k}
                        for n, i, e, k in updates
                    ],
                    "checks": checks,
                    "pass": all(checks.values()),
                }
            )
        )
        return 0 if all(checks.values()) else 1
    print(
        f"decision: K={K} components, {(DH + DR) * N_BASIS}-D Interaction ProMPs, "
        f"{T_OBS}-step observation (target p50 <= 1 ms; each re-conditioned revision is one)"
    )
    print(f"load average (1 min) {load:.2f} on {os.cpu_count()} cores")
    print(f"{'method':<58} {'p50 ms':>8} {'p90 ms':>8} {'CPU p50':>8}")
    for name, p50, p90, cpu in rows:
        print(f"{name:<58} {p50:>8.3f} {p90:>8.3f} {cpu:>8.3f}")
    print(
        "\nupdate cost per demonstration vs N, generated salad weights (80-D), against a"
        " batch EM refit on all N (K = 5, 5 k-means restarts as in the evaluation);"
        " target >= 100x cheaper at the largest N"
    )
    print(f"{'N':>5} {'incremental ms':>15} {'K':>4} {'EM refit ms':>12} {'ratio':>8}")
    for n, inc, em, k in updates:
        print(f"{n:>5} {inc:>15.3f} {k:>4} {em:>12.1f} {em / inc:>8.0f}x")
    for name, ok in checks.items():
        print(f"{'PASS' if ok else 'FAIL'} {name}")
    return 0 if all(checks.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
