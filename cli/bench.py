"""``kobo bench``: task benchmarks that run several layers together (:mod:`kobo.bench`).

The harnesses import the sim, perception and adaptation; they load only when a benchmark
runs, so ``kobo --help`` stays light.
"""

from __future__ import annotations

import json

import click

from kobo.common.messages import ADAPTATION_MODES, AdaptationMode

__all__ = ["bench"]

_FIGURES = (
    "min_distance_m",
    "time_below_margin_s",
    "collisions",
    "robot_pieces",
    "robot_idle_s",
    "human_idle_s",
    "replan_ms_p50",
    "replan_ms_p95",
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
@click.option("--seed", type=int, multiple=True, help="Seed (repeatable) [default: 0].")
@click.option("--warmup", "warmup_s", type=click.FloatRange(min=0.0), default=60.0,
              show_default=True, help="Seconds of the person alone to learn goals.")  # fmt: skip
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object per run.")
def sharedspace(
    mode: tuple[AdaptationMode, ...],
    duration_s: float,
    seed: tuple[int, ...],
    warmup_s: float,
    as_json: bool,
) -> None:
    """Run the shared-workspace task of thesis fig. 3.5 in the sim and print its figures."""
    from kobo.bench.sharedspace import SharedSpaceConfig, run_sharedspace

    modes = mode or ADAPTATION_MODES
    seeds = seed or (0,)
    results = []
    for s in seeds:
        for mo in modes:
            config = SharedSpaceConfig(
                mode=mo,
                duration_s=duration_s,
                seed=s,
                warmup_s=warmup_s,
            )
            result = run_sharedspace(config)
            results.append(result)
            if as_json:
                click.echo(json.dumps(result.as_dict()))
    if as_json:
        return
    header = f"{'mode':<9} {'seed':>4} " + " ".join(f"{name:>19}" for name in _FIGURES)
    click.echo(header)
    for r in results:
        row = r.as_dict()
        cells = []
        for name in _FIGURES:
            value = row[name]
            cells.append(f"{value:>19.3f}" if isinstance(value, float) else f"{value:>19}")
        click.echo(f"{r.mode:<9} {r.seed:>4} " + " ".join(cells))
