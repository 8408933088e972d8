"""``kobo bench``: task-level benchmarks that run the system (lazy subcommands)."""

from __future__ import annotations

import click

from kobo.cli.main import LazyGroup

BENCHES: dict[str, tuple[str, str]] = {
    "sharedspace": (
        "kobo.services.adaptation.cli:bench_sharedspace",
        "Shared-workspace pick-and-place in the sim (thesis fig. 3.5).",
    ),
}


@click.group(cls=LazyGroup, lazy=BENCHES)
def bench() -> None:
    """Run a task benchmark and print its figures."""
