"""``kobo bench``: task benchmarks that run several layers together (:mod:`kobo.bench`).

The harnesses import the sim, perception and adaptation; they load only when a benchmark
runs, so ``kobo --help`` stays light.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import click

from kobo.common.messages import ADAPTATION_MODES, AdaptationMode

__all__ = ["bench"]

# Printed per run, in this order (body to body unless the name says point).
_FIGURES = (
    "min_separation_m",
    "contacts",
    "time_below_margin_s",
    "ssm_violation_s",
    "robot_pieces",
    "human_idle_s",
    "robot_idle_s",
    "replan_ms_p50",
    "replan_ms_p95",
    "replan_cpu_ms_p95",
    "min_distance_m",
    "collisions",
)


@click.group()
def bench() -> None:
    """Run a task benchmark and print its figures."""


@bench.command()
@click.option(
    "--mode",
    type=click.Choice(ADAPTATION_MODES),
    multiple=True,
    help="Adaptation mode (repeatable; default: all four side by side).",
)
@click.option("--duration", "duration_s", type=click.FloatRange(min=1.0), default=60.0,
              show_default=True, help="Sim seconds of the robot working.")  # fmt: skip
@click.option("--seeds", type=click.IntRange(min=1), default=1, show_default=True,
              help="Number of seeds: K, K+1, ..., K+N-1.")  # fmt: skip
@click.option("--seed", type=int, default=0, show_default=True, help="First seed K.")
@click.option("--warmup", "warmup_s", type=click.FloatRange(min=0.0), default=60.0,
              show_default=True, help="Seconds of the person alone to learn goals.")  # fmt: skip
@click.option("--human", type=click.Choice(["oblivious", "reactive"]), default="oblivious",
              show_default=True,
              help="oblivious: never waits (the thesis' simulated evaluation); "
              "reactive: waits while the robot blocks the next reach.")  # fmt: skip
@click.option("--particle-filter", "particle_filter", type=click.Choice(["on", "off"]),
              default="on", show_default=True,
              help="off: constrain every particle (the thesis' setting).")  # fmt: skip
@click.option("--budget-ms", "budget_ms", type=click.FloatRange(min=0.1), default=None,
              help="Solver wall-time budget per replan, as the live service has "
              "(default: none: the figures must not depend on the machine's load).")  # fmt: skip
@click.option("--plot", "plot_dir", type=click.Path(file_okay=False, path_type=Path),
              default=None, help="Write fig. 3.8-style plots (PNG) into DIR.")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print {runs, summary} as JSON.")
def sharedspace(
    mode: tuple[AdaptationMode, ...],
    duration_s: float,
    seeds: int,
    seed: int,
    warmup_s: float,
    human: str,
    particle_filter: str,
    budget_ms: float | None,
    plot_dir: Path | None,
    as_json: bool,
) -> None:
    """Run the shared-workspace task of thesis fig. 3.5 in the sim and print its figures.

    Progress goes to stderr; the figures (one row per run, then the summary over seeds:
    medians and worst cases) to stdout.
    """
    import msgspec

    from kobo.bench.sharedspace import SharedSpaceConfig, Trace, run_sharedspace, summarise

    modes = mode or ADAPTATION_MODES
    seed_list = [seed + i for i in range(seeds)]
    results = []
    traces: dict[str, Trace] = {}
    total = len(modes) * len(seed_list)
    done = 0
    for s in seed_list:
        for mo in modes:
            config = SharedSpaceConfig(
                mode=mo,
                duration_s=duration_s,
                seed=s,
                warmup_s=warmup_s,
                human="reactive" if human == "reactive" else "oblivious",
                particle_filter=particle_filter == "on",
            )
            if budget_ms is not None:
                config = _with_budget(config, budget_ms, msgspec)
            trace = Trace() if plot_dir is not None and s == seed_list[0] else None
            started = time.monotonic()
            done += 1

            def progress(fraction: float, mo: str = mo, s: int = s, n: int = done) -> None:
                click.echo(f"\r[{n}/{total}] {mo} seed {s}: {fraction:4.0%}", err=True, nl=False)

            result = run_sharedspace(config, trace=trace, progress=progress)
            click.echo(
                f"\r[{done}/{total}] {mo} seed {s}: done in {time.monotonic() - started:.0f} s",
                err=True,
            )
            results.append(result)
            if trace is not None:
                traces[mo] = trace
    summary = summarise(results)
    if plot_dir is not None:
        from kobo.bench.plots import plot_sharedspace

        for path in plot_sharedspace(plot_dir, results, traces):
            click.echo(f"wrote {path}", err=True)
    if as_json:
        payload: dict[str, Any] = {"runs": [r.as_dict() for r in results], "summary": summary}
        click.echo(json.dumps(payload))
        return
    header = f"{'mode':<9} {'seed':>4} " + " ".join(f"{name:>19}" for name in _FIGURES)
    click.echo(header)
    for r in results:
        row = r.as_dict()
        click.echo(f"{r.mode:<9} {r.seed:>4} " + " ".join(_cell(row[name]) for name in _FIGURES))
    click.echo("summary over seeds (median; worst):")
    for name, figures in summary.items():
        cells = ", ".join(
            f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in figures.items()
        )
        click.echo(f"  {name}: {cells}")


def _cell(value: object) -> str:
    return f"{value:>19.3f}" if isinstance(value, float) else f"{value!s:>19}"


def _with_budget(config: Any, budget_ms: float, msgspec: Any) -> Any:
    import dataclasses

    adapter = msgspec.structs.replace(config.adapter, max_solve_ms=budget_ms)
    return dataclasses.replace(config, adapter=adapter)
