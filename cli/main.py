"""The ``kobo`` command: one group whose subcommands load lazily from their services.

Lazy loading keeps ``kobo --help`` and light commands fast: importing mujoco, rerun or
scipy happens only for the command that needs it.
"""

from __future__ import annotations

import importlib
from typing import Any

import click

from kobo.services.graph import GRAPH

# command name -> ("module:attribute" of a click.Command, one-line help shown by --help).
# The services' commands come from the service graph, the one list of services.
TOOLS: dict[str, tuple[str, str]] = {
    "up": ("kobo.cli.supervise:up", "Start router and services under supervisord."),
    "down": ("kobo.cli.supervise:down", "Stop everything `kobo up` started."),
    "status": ("kobo.cli.supervise:status", "List live services (liveliness tokens)."),
    "demo": ("kobo.cli.demo:demo", "Run the main job on the embedded default."),
    "inject": ("kobo.services.mocap.cli:inject", "Inject a wrist stream (CSV or scenario)."),
    "generate": ("kobo.services.mocap.cli:generate", "Write scenario demonstrations and streams."),
    "view": ("kobo.services.bridge.cli:view", "Open a recording or the live stream in Rerun."),
    "compact": ("kobo.services.bridge.cli:compact_command", "Compact a Rerun recording in place."),
    "rl": ("kobo.services.learner.cli:rl", "Interactive RL benchmarks."),
    "bench": ("kobo.cli.bench:bench", "Run a task benchmark and print its figures."),
    "record": ("kobo.cli.record:record", "Record the whole bus into an MCAP file."),
    "replay": ("kobo.cli.record:replay", "Republish an MCAP recording with its timing."),
    "secure": ("kobo.cli.secure:secure", "Write the secure profile (TLS, users, ACL)."),
    "colocate": ("kobo.cli.colocate:colocate", "Run several services in one process."),
}
COMMANDS: dict[str, tuple[str, str]] = {
    **{node.args[0]: (node.command, node.summary) for node in GRAPH},
    **TOOLS,
}

__all__ = ["COMMANDS", "TOOLS", "LazyGroup", "cli", "main"]


class LazyGroup(click.Group):
    """A click group that imports a subcommand's module only when it is invoked."""

    def __init__(self, *args: Any, lazy: dict[str, tuple[str, str]], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._lazy = lazy

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self._lazy))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self._lazy:
            target = self._lazy[cmd_name][0]
            module_name, _, attribute = target.partition(":")
            try:
                module = importlib.import_module(module_name)
            except ModuleNotFoundError as exc:
                if exc.name is not None and module_name.startswith(exc.name):
                    raise click.ClickException(
                        f"command {cmd_name!r} is not available ({module_name} missing)"
                    ) from exc
                raise
            command = getattr(module, attribute)
            if not isinstance(command, click.Command):
                raise TypeError(f"{target} is not a click command")
            return command
        return super().get_command(ctx, cmd_name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # Help comes from the table, so listing commands imports nothing.
        rows = [(name, self._lazy[name][1]) for name in sorted(self._lazy)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, lazy=COMMANDS, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="kobo")
def cli() -> None:
    """Kobo: learn collaborative skills, adapt to people, sequence tasks from advice."""


def main() -> None:
    cli()
