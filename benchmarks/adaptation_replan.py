"""Spatial-deformation replan time (thesis eq. 3.1-3.3): analytic Jacobians vs finite differences.

Two sets of eq. 3.1 problems, each with M = 50 particles x S = 20 steps (0.1 s):

* ``online``: every problem the adapter solved during ``kobo bench sharedspace --mode
  spatial`` (fig. 3.5 task, the person's real predicted particles from the perception
  predictor, warm start from the previous replan as in the service);
* ``cold``: the F->E refill ProMP and a synthetic person reaching from B or D towards E
  through the robot's path, each replan from scratch (w_curr = mean) at a random phase --
  the worst case, where the ProMP mean collides and the solver starts from a demonstration.

Only problems where the ProMP mean violates eps_o (a real solve) are timed. The same
problems are solved by SLSQP with our analytic gradient and Jacobians and by SLSQP with
scipy's finite differences (the "generic solver without analytic gradients"), same
iteration limit, no time budget. BLAS is pinned to one thread, as in the service.

    .venv/bin/python benchmarks/adaptation_replan.py [--quick] [--replans N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from threadpoolctl import threadpool_limits

from kobo.bench.sharedspace import SharedSpaceConfig, run_sharedspace
from kobo.scenarios.pickplace import LAYOUT
from kobo.scenarios.refill import learn_refill_promps
from kobo.services.adaptation.spatial import DeformationProblem, deform, obstacle_constraint

M_PARTICLES = 50
S_STEPS = 20
STEP_S = 0.1
EPS_O_M = 0.20
EPS_W_M = 0.03


def _colliding(problem: DeformationProblem) -> bool:
    return bool(np.min(obstacle_constraint(problem, problem.mean_w, hard=True)[0]) < 0.0)


def online_problems(n: int, duration_s: float, seed: int) -> list[DeformationProblem]:
    """Problems of a spatial-mode shared-space run (real predictions, online warm starts)."""
    recorded: list[DeformationProblem] = []
    run_sharedspace(
        SharedSpaceConfig(mode="spatial", duration_s=duration_s, seed=seed, warmup_s=30.0),
        problem_sink=recorded.append,
    )
    real = [p for p in recorded if _colliding(p)]
    return real[:n]


def problems(n: int, rng: np.random.Generator) -> list[DeformationProblem]:
    promp = learn_refill_promps(LAYOUT, rng)["F->E"]
    basis = promp.basis
    target = LAYOUT.position("E")
    out: list[DeformationProblem] = []
    while len(out) < n:
        z_now = float(rng.uniform(0.0, 0.5))
        tau = STEP_S * np.arange(1, S_STEPS + 1)
        phases = np.minimum(z_now + np.concatenate([[0.0], tau]) / promp.duration_s, 1.0)
        start = LAYOUT.position(str(rng.choice(["B", "D"])))
        # The person is partway along a reach towards E, moving on at ~0.5 m/s.
        s0 = rng.uniform(0.2, 0.6)
        direction = (target - start) / np.linalg.norm(target - start)
        here = start + s0 * (target - start)
        speeds = 0.5 * np.exp(0.2 * rng.standard_normal(M_PARTICLES))
        travel = np.minimum(np.outer(speeds, tau), np.linalg.norm(target - here))
        particles = here + travel[:, :, None] * direction  # (M, S, 3)
        particles = particles + 0.02 * rng.standard_normal(particles.shape)
        problem = DeformationProblem(
            Phi_path=basis(phases),
            obstacles_m=np.transpose(particles, (1, 0, 2)).copy(),
            mean_w=promp.mean_w,
            var_w=promp.var_w,
            w_curr=promp.mean_w,
            phi_now=basis(np.array([z_now]))[0],
            eps_o_m=EPS_O_M,
            eps_w_m2=EPS_W_M**2,
            demo_weights=promp.demo_weights,
            Phi_grid=basis(np.linspace(z_now, 1.0, 30)),
            min_height_m=0.03,
            phi_goal=basis(np.array([1.0]))[0],
        )
        if _colliding(problem):
            out.append(problem)  # the mean collides: a real solve
    return out


def _time(batch: list[DeformationProblem], analytic: bool) -> tuple[float, ...]:
    deform(batch[0], analytic=analytic)  # warm-up (imports, caches)
    times, feasible, iterations = [], 0, []
    for problem in batch:
        t0 = time.perf_counter()
        result = deform(problem, analytic=analytic, max_iterations=60)
        times.append((time.perf_counter() - t0) * 1e3)
        feasible += int(result.feasible)
        iterations.append(result.iterations)
    t = np.asarray(times)
    return (
        float(np.percentile(t, 50)),
        float(np.percentile(t, 95)),
        float(t.max()),
        feasible / len(batch),
        float(np.mean(iterations)),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer replans, shorter run")
    parser.add_argument("--replans", type=int, default=None, help="problems per set")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    n = args.replans or (30 if args.quick else 200)
    sets = {
        "online": online_problems(n, 30.0 if args.quick else 120.0, args.seed),
        "cold": problems(n, np.random.default_rng(args.seed)),
    }
    print(
        f"spatial deformation replan, {M_PARTICLES} particles x {S_STEPS} steps "
        "(target p95 <= 10 ms); only replans whose ProMP mean collides"
    )
    header = ("set", "solver", "replans", "p50 ms", "p95 ms", "max ms", "feasible", "iters")
    print(f"{header[0]:<8}{header[1]:<22}" + "".join(f"{h:>10}" for h in header[2:]))
    with threadpool_limits(1):
        for name, batch in sets.items():
            if not batch:
                print(f"{name:<8}(no colliding replans recorded)")
                continue
            rows = {}
            for label, analytic in (("analytic Jacobians", True), ("finite differences", False)):
                rows[label] = _time(batch, analytic)
                p50, p95, worst, ok, its = rows[label]
                print(
                    f"{name:<8}{label:<22}{len(batch):>10}{p50:>10.2f}{p95:>10.2f}"
                    f"{worst:>10.2f}{ok:>10.0%}{its:>10.1f}"
                )
            ratio = rows["finite differences"][1] / rows["analytic Jacobians"][1]
            print(f"{name:<8}speed-up at p95: {ratio:.1f}x")


if __name__ == "__main__":
    main()
