"""``kobo perception``: run the service, or learn goals from a recorded wrist stream."""

from __future__ import annotations

import json
from pathlib import Path

import click

from kobo.common.flags import ServiceOptions, service_options

__all__ = ["perception"]


@click.group()
def perception() -> None:
    """Human-motion perception: goals, goal belief and predicted particles (thesis ch. 3)."""


@perception.command()
@service_options
def serve(options: ServiceOptions) -> None:
    """Run the perception service on the bus."""
    from kobo.common.service import run_service
    from kobo.services.perception.config import PerceptionServiceConfig
    from kobo.services.perception.service import PerceptionService

    config = options.load(PerceptionServiceConfig, section="perception")
    raise SystemExit(run_service(PerceptionService(config), options.bus))


@perception.command()
@click.option(
    "--stream",
    "stream_path",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Wrist CSV: t,x,y,z (optionally qw,qx,qy,qz).",
)
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
@click.option("--set", "overrides", multiple=True, help="Override a tracker field: key=value.")
def goals(stream_path: Path, as_json: bool, overrides: tuple[str, ...]) -> None:
    """Learn motion goals from a recorded wrist stream and print them."""
    from kobo.common.config import ConfigError, load_config
    from kobo.common.formats import FormatError, read_stream
    from kobo.services.perception.config import TrackerConfig
    from kobo.services.perception.tracker import Perception

    try:
        config = load_config(TrackerConfig, None, overrides)
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from exc
    if not stream_path.exists():
        raise click.UsageError(f"--stream {stream_path}: no such file")
    try:
        stream = read_stream(stream_path)
    except FormatError as exc:
        raise click.ClickException(str(exc)) from exc
    tracker = Perception(config)
    for t, x in zip(stream.times_s.tolist(), stream.positions_m, strict=True):
        tracker.update(t, x)
    snapshot = tracker.goals
    established = snapshot.supports >= config.goals.min_support
    kept = [i for i in range(len(snapshot)) if established[i]]
    means = [[round(float(v), 4) for v in snapshot.means_m[i]] for i in kept]
    supports = [round(float(snapshot.supports[i])) for i in kept]
    rows = [{"mean": mean, "support": n} for mean, n in zip(means, supports, strict=True)]
    stats = tracker.stats
    if as_json:
        click.echo(
            json.dumps(
                {
                    "goals": rows,
                    "tentative": int((~established).sum()),
                    "samples": len(stream),
                    "zero_velocity_points": stats.zero_velocity_points,
                    "rejected": stats.rejected,
                }
            )
        )
        return
    click.echo(f"{stream_path}: {len(stream)} samples, {stats.zero_velocity_points} stops")
    click.echo(f"{'goal':>4}  {'x':>8} {'y':>8} {'z':>8}  support")
    for i, ((x, y, z), n) in enumerate(zip(means, supports, strict=True)):
        click.echo(f"{i:>4}  {x:8.3f} {y:8.3f} {z:8.3f}  {n:>7}")
    if (~established).any():
        click.echo(f"({int((~established).sum())} tentative goal(s) below min support)")
